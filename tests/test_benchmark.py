"""Smoke tests of the benchmarks: benchmarks/accuracy.py (every part on a tiny duration) and
benchmarks/run.py (the whole-process targets, short); the NumPy baselines' right-hand sides
equal the project's."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_benchmark_runs_every_part_and_reports_matched_accuracy(tmp_path):
    pytest.importorskip("scipy")
    pytest.importorskip("torchdiffeq")
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "accuracy.py"), "--duration", "0.5", "--members", "2",
                        "--baseline-runs", "1", "--no-compile", "--json", str(out)],
                       capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    for part in ("(a) mwmr-torch train", "(b) NumPy + SciPy RK45", "(c) torchdiffeq dopri5", "(d) batch of 2",
                 "matched accuracy: yes", "arithmetic floor"):
        assert part in r.stdout, part
    res = json.loads(out.read_text())
    assert res["matched"]
    for key in ("a", "b", "c"):  # every solution follows the rtol-1e-10 one to ~tolerance
        assert res["agreement"][key]["max_dev"] < 1e-5
        assert res["results"][key]["nfev"] > 0
    assert res["results"]["d"]["members"] == 2


def test_numpy_baseline_right_hand_side_equals_the_projects():
    pytest.importorskip("scipy")
    import numpy as np
    import torch

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from numpy_baseline import PaperProblem

    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build

    cfg = load(ROOT / "configs" / "paper_rho_pos.yaml")
    L, y = build(cfg).learner, build(cfg).y0.clone()
    g = torch.Generator().manual_seed(2)
    y[0, :12] += 0.3 * torch.randn(12, dtype=torch.float64, generator=g)
    y[0, 12:114] += torch.randn(102, dtype=torch.float64, generator=g)
    prob = PaperProblem(cfg)
    for t in (0.3, 60.0):  # probing on, and off
        a, b = L(t, y)[0].numpy(), prob(t, y[0].numpy())
        assert np.abs(a - b).max() <= 1e-12 * np.abs(a).max()


@pytest.mark.parametrize("config", ["optimal_q1.yaml", "optimal_q1_deep.yaml"])
def test_numpy_research_right_hand_side_equals_the_projects(config, tmp_path):
    """benchmarks/numpy_research.py (the research rows' baseline) computes what the learner
    computes, at a state away from the start and with the points of a later logging interval."""
    pytest.importorskip("scipy")
    import numpy as np
    import torch

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from numpy_research import ResearchProblem
    from run import research_data

    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build

    cfg = load(ROOT / "configs" / config, ["duration=1"])
    p = build(cfg)
    L, y = p.learner, p.y0.clone()
    N = L.basis.size
    g = torch.Generator().manual_seed(3)
    y[0, :12] += 0.1 * torch.randn(12, dtype=torch.float64, generator=g)
    y[0, 12:12 + 2 * N] += torch.randn(2 * N, dtype=torch.float64, generator=g)
    G = torch.randn(N, N, dtype=torch.float64, generator=g)
    y[0, L.slices["Gamma"]] += (G @ G.T).flatten()  # Γ symmetric, as it stays
    research_data(cfg, tmp_path / "d.npz")
    prob = ResearchProblem(dict(cfg, _data=str(tmp_path / "d.npz")))
    for index in (0, 7):
        if index:
            L.extrapolation.at_log_time(index)  # the points of logging interval 7
        prob.draw(index)
        a, b = L(0.0, y)[0].numpy(), prob(0.0, y[0].numpy())
        assert np.abs(a - b).max() <= 1e-11 * np.abs(a).max()


@pytest.mark.slow  # the whole harness against SciPy; test_benchmark_runs_every_part... stays in the default suite
def test_targets_benchmark_prints_each_ratio_with_its_evaluations(tmp_path):
    pytest.importorskip("scipy")
    out = tmp_path / "targets.json"
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run.py"), "--quick", "--only", "b,e",
                        "--json", str(out)], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "| (b) | VL2010 nonlinear, 10 s (quick)" in r.stdout and "(e) " in r.stdout
    rows = json.loads(out.read_text())["rows"]
    assert [row["run"].split(",")[0] for row in rows] == ["VL2010 nonlinear", "F-16 (VL2010 linear)"]
    for row in rows:  # both sides ran the same equations: they agree over the whole run, at tolerance
        assert row["nfev"] > 0 and row["scipy_nfev"] > 0 and row["whole_ratio"] == pytest.approx(row["ours"] / row["scipy"])
        assert 0 < row["in_run"] < row["ours"] and 0 < row["scipy_in_run"] < row["scipy"]
        assert row["ratio"] == pytest.approx(row["in_run"] / row["scipy_in_run"])  # (b) is judged inside the run
        assert row["agree_until"] == pytest.approx(10.0) and row["max_dev_until"] < 1e-5
    assert "issue 37's targets" in r.stdout
    verdicts = json.loads(out.read_text())["issue37"]  # the regulation examples: inside the run ≤ 0.5× the solve
    assert [v["run"] for v in verdicts] == [row["run"] for row in rows]
    for v, row in zip(verdicts, rows):
        assert v["goal"] == 0.5 and v["ratio"] == pytest.approx(row["in_run"] / row["scipy_in_run"])
        assert v["met"] == (v["ratio"] <= 0.5)


def test_targets_benchmark_judges_issue_37s_targets_against_their_floors_and_scripts():
    """benchmarks/run.py's second table: which row is judged by what, with the ratio and the
    goal of issue 37 (numbers made up here, the arithmetic checked)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from run import issue37, issue37_row

    main_job = {"target": "a", "config": "repro_rho_pos.yaml", "in_run": 1.0, "scipy_in_run": 4.2}
    rows = [dict(main_job, run="repro_rho_pos, 150 s", overrides=[]),
            dict(main_job, run="repro_rho_pos, 150 s, solver.loop=step", overrides=["solver.loop=step"]),
            {"target": "a", "run": "paper ρ = +0.1, 150 s", "config": "paper_rho_pos.yaml", "overrides": [],
             "in_run": 5.0, "scipy_in_run": 50.0},
            {"target": "b", "run": "F-16 (VL2010 linear), 100 s", "in_run": 0.9, "scipy_in_run": 1.5},
            {"target": "r", "run": "optimal_q1", "per_eval": 250e-6, "method_floor": 170e-6, "method_ratio": 250 / 170},
            {"target": "d", "run": "sweep of 64", "members": 64, "ours": 40.0, "ours_one_core": 60.0, "scipy": 750.0,
             "scipy_per_member": 750.0 / 64}]
    got = issue37(rows)
    assert [(v["target"], v["run"]) for v in got] == [("a", "repro_rho_pos, 150 s"), ("b", "F-16 (VL2010 linear), 100 s"),
                                                      ("r", "optimal_q1"), ("d", "sweep of 64"), ("d", "sweep of 64")]
    main, small, research, cores, one = got
    assert main["ratio"] == pytest.approx(1 / 4.2) and main["goal"] == 0.25 and main["met"]
    assert small["ratio"] == pytest.approx(0.6) and small["goal"] == 0.5 and not small["met"]
    assert research["ours"] == pytest.approx(0.25) and research["against"] == pytest.approx(0.17)
    assert research["goal"] == 1.5 and research["met"]  # 1.47×
    assert cores["ratio"] == pytest.approx(40 / 750) and cores["met"]  # 18.75× cheaper
    assert one["ratio"] == pytest.approx(60 / 750) and not one["met"]  # 12.5× cheaper
    assert "| 18.8× cheaper | ≥ 15× cheaper | yes |" in issue37_row(cores)
    assert "| 12.5× cheaper | ≥ 15× cheaper | NO |" in issue37_row(one)
    assert "| 0.24× | ≤ 0.25× | yes |" in issue37_row(main)


def test_numpy_regulation_right_hand_side_equals_the_projects():
    pytest.importorskip("scipy")
    import numpy as np
    import torch

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from numpy_regulation import RegulationProblem

    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build

    for name in ("vl2010_nonlinear.yaml", "vl2010_linear_f16.yaml"):
        cfg = load(ROOT / "configs" / name)
        p, prob = build(cfg), RegulationProblem(cfg)
        y = p.y0[0].numpy() + 0.1 * np.random.default_rng(0).standard_normal(p.y0.shape[1])
        for t in (0.3, 90.0):  # probing on, and off
            a, b = p.learner(t, torch.tensor(y)[None])[0].numpy(), prob(t, y)
            assert np.abs(a - b).max() <= 1e-12 * np.abs(a).max()


@pytest.mark.slow  # a benchmark script's own harness; the default suite keeps the floor and eager ones
def test_ab_benchmark_alternates_two_revisions_in_one_process(tmp_path):
    """benchmarks/ab.py, the working tree against itself (no git needed): each copy steps as
    the installed package does (the same evaluations per advance as simulate here), both sides
    are timed and paired; a revision git cannot read is one line and a non-zero exit."""
    import re

    import torch

    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build
    from mwmr_torch.engine.simulation import simulate

    config = ROOT / "configs" / "vl2010_nonlinear.yaml"
    sets = ["solver.compile=false"]
    p = build(load(config, sets))
    with torch.no_grad():
        st = p.solver.init(p.learner, 0.0, p.y0)
        before = st.stats.nfev
        out = simulate(p.learner, p.solver, st, [0.5], lambda *a: False, lead=p.learner.slices["xr"].stop, blowup=1e6)
    nfev = out.state.stats.nfev - before

    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "ab.py"), ".", ".", str(config), "--set", sets[0],
                        "--pairs", "2", "--seconds", "0.5"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    for side in ("a", "b"):
        assert f"# mwmr_{side} = .: eager, {nfev} evaluations per advance" in r.stdout, r.stdout
        assert re.search(rf"mwmr_{side} \(\.\): median [\d.]+ ms", r.stdout), r.stdout
    assert float(re.search(r"paired median B/A over 2 pairs: ([\d.]+)", r.stdout).group(1)) > 0

    bad = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "ab.py"), "no-such-revision", ".", str(config)],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert bad.returncode != 0 and "cannot read revision 'no-such-revision'" in bad.stderr
    assert "Traceback" not in bad.stderr


@pytest.mark.slow  # whole runs in fresh processes
def test_ab_runs_each_revision_from_its_own_package_and_pairs_their_times(tmp_path, monkeypatch):
    """benchmarks/ab.py --runs: a run of a revision's folder is that revision's (its own
    ``_version.py`` in the summary, though the working directory holds the installed package),
    and the two sides' times inside the run are paired."""
    import re
    import shutil

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import ab

    pkg = tmp_path / "pkg"
    shutil.copytree(ROOT / "mwmr_torch", pkg / "mwmr_torch", ignore=shutil.ignore_patterns("__pycache__"))
    (pkg / "mwmr_torch" / "_version.py").write_text('__version__ = "9.9.9-ab"\n')
    config = str(ROOT / "configs" / "vl2010_nonlinear.yaml")
    sets = ["duration=0.5", "solver.compile=false"]
    monkeypatch.chdir(ROOT)
    summary = ab.one_run(pkg, config, sets, tmp_path / "out")
    assert summary["versions"]["mwmr_torch"] == "9.9.9-ab" and summary["status"] == "completed"

    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "ab.py"), ".", ".", config, "--runs", "--pairs", "2",
                        *[a for o in sets for a in ("--set", o)]], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.count(f"s inside the run, {summary['nfev']} evaluations, loop eager") == 4, r.stdout
    assert float(re.search(r"paired median B/A over 2 pairs of runs: ([\d.]+)", r.stdout).group(1)) > 0


@pytest.mark.slow  # whole runs and the SciPy script in fresh processes
def test_inside_benchmark_pairs_the_runs_time_with_the_scripts_solve(tmp_path):
    """benchmarks/inside.py: each round's time inside the run beside SciPy's solve, with both
    MKL branches, and the median ratios; bad input is one line and a non-zero exit."""
    import re

    pytest.importorskip("scipy")
    config = ROOT / "configs" / "vl2010_nonlinear.yaml"
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "inside.py"), str(config), "--rounds", "2", "--mkl-both",
                        "--set", "duration=1", "--set", "solver.compile=false"],
                       capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    rounds = [line for line in r.stdout.splitlines() if line.startswith("SciPy's solve")]
    assert len(rounds) == 2 and all("ours " in x and "ours, MKL's own branch " in x and "(eager, None" in x
                                    for x in rounds), r.stdout
    for name in ("ours", "ours, MKL's own branch"):
        assert float(re.search(rf"^{re.escape(name)} / SciPy's solve: median ([\d.]+)", r.stdout, re.M).group(1)) > 0
    bad = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "inside.py"), str(tmp_path / "missing.yaml")],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert bad.returncode != 0 and bad.stderr.startswith("inside.py:") and "Traceback" not in bad.stderr


@pytest.mark.slow  # compiles a loop (~20-40 s here) to replay
def test_replay_benchmark_replays_a_runs_calls_through_its_package(tmp_path):
    """benchmarks/replay.py: a run's compiled calls (vrabie2009, its loop compiled first) replayed
    through its package twice over, the states equal and a ratio printed; without a cached loop
    it says so in one line and exits 2."""
    import os
    import re

    config, env = ROOT / "configs" / "vrabie2009.yaml", dict(os.environ, MWMR_TORCH_CACHE=str(tmp_path / "cache"),
                                                                   MWMR_TORCH_UPGRADE="0")
    replay = [sys.executable, str(ROOT / "benchmarks" / "replay.py"), str(config)]
    none = subprocess.run([*replay, str(tmp_path / "x.pt2")], capture_output=True, text=True, timeout=300, env=env)
    assert none.returncode == 2 and "made no compiled call" in none.stderr and "Traceback" not in none.stderr
    first = subprocess.run([sys.executable, "-m", "mwmr_torch.cli", "train", str(config), "--out", str(tmp_path / "runs"),
                            "--set", "solver.compile=true"], capture_output=True, text=True, timeout=600, env=env)
    assert first.returncode == 0, first.stderr[-3000:]
    (package,) = [p for p in (tmp_path / "cache" / "loops").glob("*.pt2") if "evaluate" not in p.name]
    r = subprocess.run([*replay, str(package), str(package), "--rounds", "2"], capture_output=True, text=True,
                       timeout=300, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    calls = int(re.search(r"^(\d+) calls", r.stdout, re.M).group(1))
    assert calls >= 1 and len(re.findall(r"ratios [\d.]+", r.stdout)) == 2
    assert float(re.search(r"median ratio ([\d.]+)", r.stdout).group(1)) > 0


def test_floor_benchmark_alternates_ours_with_the_numpy_floors(tmp_path):
    """benchmarks/floor.py on optimal_q1's sizes (eager and short here): every side timed in
    every block, each with its median and (NumPy's) paired ratio. Which side is faster is the
    benchmark's finding, not asserted here: with 0.02-s blocks on a busy machine the method floor
    (a Dopri5 step around the GEMM floor's arithmetic) once timed below the GEMM floor."""
    import re

    pytest.importorskip("scipy")
    config = ROOT / "configs" / "optimal_q1.yaml"
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "floor.py"), str(config), "--set", "solver.compile=false",
                        "--blocks", "3", "--seconds", "0.02"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "# optimal_q1.yaml: N = 147, P = 31; ours: eager" in r.stdout, r.stdout
    medians = {m[0]: float(m[1]) for m in re.findall(r"^(\w+)\s+median\s+([\d.]+) us", r.stdout, re.M)}
    assert set(medians) == {"ours", "gemm", "torch_gemm", "method", "numpy_eval"}, r.stdout
    assert all(v > 0 for v in medians.values()), medians
    assert len(re.findall(r"paired ours/\w+ [\d.]+", r.stdout)) == 4
    bad = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "floor.py"), str(config), "--blocks", "0"],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert bad.returncode != 0 and "--blocks and --threads must be at least 1" in bad.stderr
    assert "Traceback" not in bad.stderr


@pytest.mark.slow  # five whole runs
def test_floor_benchmark_all_in_times_whole_runs_by_their_own_wall_seconds(tmp_path):
    """benchmarks/floor.py --all-in: ours is a whole run's wall_seconds / nfev, a fresh process
    a block, beside the floors timed in the benchmark's process (eager, 1 s runs here)."""
    import re

    pytest.importorskip("scipy")
    config = ROOT / "configs" / "optimal_q1.yaml"
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "floor.py"), str(config), "--all-in", "--blocks", "2",
                        "--set", "solver.compile=false", "--set", "duration=1"],
                       capture_output=True, text=True, timeout=600, cwd=tmp_path, env=dict(os.environ, TMPDIR=str(scratch)))
    assert r.returncode == 0, r.stderr[-3000:]
    assert re.search(r"ours: whole warm runs \(eager loop, [^;]+; \d+ evaluations a run\), wall_seconds / nfev", r.stdout), \
        r.stdout
    ours = float(re.search(r"^ours\s+median\s+([\d.]+) us", r.stdout, re.M).group(1))
    method = float(re.search(r"^method\s+median\s+([\d.]+) us", r.stdout, re.M).group(1))
    assert ours > 0 and method > 0 and re.search(r"paired ours/method [\d.]+", r.stdout)
    assert not list(scratch.iterdir())  # the runs' folder removed at exit


@pytest.mark.parametrize("config", ["vl2010_nonlinear.yaml", "vl2010_linear_f16.yaml"])
def test_eager_benchmark_times_our_evaluation_beside_the_scripts_on_equal_right_hand_sides(tmp_path, config):
    """benchmarks/eager.py: both evaluations timed, their ratio, the aten operations of ours, and
    the two right-hand sides equal (else the ratio compares different work)."""
    import re

    pytest.importorskip("scipy")
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "eager.py"), str(ROOT / "configs" / config),
                        "--blocks", "2", "--calls", "5"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    gap = float(re.search(r"right-hand sides equal to (\S+)", r.stdout).group(1))
    assert gap < 1e-12, r.stdout
    ours = re.search(r"ours \(eager\)\s+([\d.]+) µs per evaluation \((\d+) aten operations\)", r.stdout)
    numpy_ = re.search(r"NumPy script\s+([\d.]+) µs", r.stdout)
    ratio = re.search(r"ratio\s+([\d.]+)×", r.stdout)
    assert ours and numpy_ and ratio, r.stdout
    assert int(ours.group(2)) > 10 and float(numpy_.group(1)) > 0 and float(ratio.group(1)) > 0


def test_eager_benchmark_runs_the_traced_graph_through_torchs_interpreters_checked_equal(tmp_path):
    """benchmarks/eager.py --interpreters: the traced right-hand side through torch.fx and
    TorchScript, each timed against the script and ours (the script checks each equal to our
    right-hand side at another time and state first, and stops where one is not)."""
    import re

    pytest.importorskip("scipy")
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "eager.py"), "--interpreters",
                        "--blocks", "2", "--calls", "5"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    for name in ("torch.fx", "TorchScript"):
        row = re.search(rf"{re.escape(name)}\s+([\d.]+) µs per evaluation: ([\d.]+)× the script, ([\d.]+)× ours", r.stdout)
        assert row and all(float(v) > 0 for v in row.groups()), r.stdout


def test_the_research_rows_floors_the_method_above_its_gemms(tmp_path):
    """benchmarks/run.py's two floors of the research rows at optimal_q1's sizes: the method
    floor (a Dopri5 step around the GEMM floor's products, per evaluation) and those products
    alone, both positive and under a millisecond here (their order is the benchmark's finding:
    timed in a test on a shared machine it is noise's)."""
    import os

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from run import gemm_floor, method_floor

    env = dict(os.environ)
    gemm, method = gemm_floor(147, 31, env, tmp_path), method_floor(147, 31, env, tmp_path)
    assert 0 < gemm < 1e-3 and 0 < method < 1e-3, (gemm, method)


@pytest.mark.parametrize("cmd,part", [
    (["g++", "/tmp/c/ab/cel.wrapper.cpp", "-D", "TORCH_INDUCTOR_CPP_WRAPPER", "-O1", "-c", "-o", "/tmp/c/ab/cel.wrapper.o"],
     "wrapper"),
    (["g++", "/tmp/c/ab/cqz.kernel.cpp", "-O3", "-c", "-o", "/tmp/c/ab/cqz.kernel.o"], "kernels"),
    (["g++", "/tmp/t/header.hpp", "-D", "TORCH_INDUCTOR_PRECOMPILE_HEADERS", "-E", "-o", "/tmp/t/header.i"], "headers"),
    (["g++", "-x", "c++-header", "/tmp/torchinductor_root/precompiled_headers/caf.h", "-o", "caf.h.gch"], "headers"),
    (("openssl", "sha512", "/tmp/t/header.i"), "headers"),
    (["g++", "/tmp/c/ab/cel.wrapper.o", "/tmp/c/ab/cqz.kernel.o", "-shared", "-o", "/tmp/c/ab/cel.so"], "link"),
    (["g++", "/tmp/c/th/cthd.cpp", "-O3", "-shared", "-o", "/tmp/c/th/cthd.so"], "probe"),
    (["g++", "--version"], "probe"),
])
def test_compile_parts_names_each_compiler_call_by_what_it_builds(cmd, part):
    """benchmarks/compile_parts.py's split of AOTInductor's compiler calls (command lines as
    torch 2.13 writes them, shortened)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from compile_parts import part_of

    assert part_of(cmd) == part
