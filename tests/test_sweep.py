"""mwmr-torch sweep: batched members equal the same members run one by one."""
import csv
import json

import pytest
from conftest import CONFIGS, cli

SWEEP = """name: small
base: {base}
set: {{duration: {duration}}}
grid:
  plant.slip: [0.0, 0.1]
  critic.eta_c: [2.0, 6.37]
zip:
  actor.eta_a1: [7.8]
plot: {{x: plant.slip, metric: cost}}
"""


def rows(folder):
    with open(folder / "sweep.csv") as fh:
        return list(csv.DictReader(fh))


def run_sweep(tmp_path, text, *extra, process=False):
    f = tmp_path / "sweep.yaml"
    f.write_text(text)
    out = tmp_path / ("out" + "".join(extra).replace("-", ""))
    r = cli("sweep", str(f), "--out", str(out), *extra, process=process)
    return r, out


def check_batch_equals_one_by_one(tmp_path, text, n, rel=1e-9, statuses=None):
    r, out = run_sweep(tmp_path, text)
    assert r.returncode == 0, r.stderr
    r2, out2 = run_sweep(tmp_path, text, "--no-batch")
    assert r2.returncode == 0, r2.stderr
    (a,), (b,) = list(out.iterdir()), list(out2.iterdir())
    ra, rb = rows(a), rows(b)
    assert len(ra) == len(rb) == n
    assert {x["batch_size"] for x in ra} == {str(n)} and {x["batch_size"] for x in rb} == {"1"}
    assert [x["status"] for x in ra] == [x["status"] for x in rb] == (statuses or ["completed"] * n)
    for x, y in zip(ra, rb):
        assert x["nfev"] == y["nfev"]  # per-member steps: each member takes the steps it takes alone
        for key in ("error_band_abs_max", "cost", "weight_gap_relative"):
            if x[key] == "" or y[key] == "":  # a diverged member has no band: both must lack it
                assert x[key] == y[key] == "", (key, x[key], y[key])
            else:
                assert float(x[key]) == pytest.approx(float(y[key]), rel=rel), key
    members = [p for p in a.iterdir() if p.is_dir()]
    assert len(members) == n and all((m / "summary.json").exists() for m in members)
    assert (a / "sweep.md").exists() and (a / "sweep.png").stat().st_size > 10_000


@pytest.mark.parametrize("samples", ["landed", "dense"])
def test_small_sweep_batch_matches_one_by_one(tmp_path, samples):
    text = SWEEP.format(base=CONFIGS / "repro_rho_pos.yaml", duration=2.0 if samples == "dense" else 1.0)
    if samples == "dense":  # samples from dense output, a checkpoint grid of 0.5 s landed on
        text = text.replace("{duration: 2.0}", "{duration: 2.0, solver.dense_output: true, checkpoint.every: 0.5}")
    check_batch_equals_one_by_one(tmp_path, text, 4)


def test_a_sweep_over_the_extrapolation_gain_is_one_batch_and_matches_one_by_one(tmp_path):
    """η_c2 is per member (one value per batch member, an input of the compiled loop): a grid over
    it and the critic gain runs as one batch and each member equals its run alone."""
    text = f"""name: eta_c2
base: {CONFIGS / 'vl2010_nonlinear_extrapolation.yaml'}
set: {{duration: 1.0}}
grid:
  critic.extrapolation.eta_c2: [0.5, 20.0]
  critic.eta_c: [1.0, 5.0]
plot: {{x: critic.extrapolation.eta_c2, metric: cost}}
"""
    check_batch_equals_one_by_one(tmp_path, text, 4)
    from mwmr_torch import build, load

    cfgs = [load(CONFIGS / "vl2010_nonlinear_extrapolation.yaml", [f"critic.extrapolation.eta_c2={v}"]) for v in (0.5, 20.0)]
    L = build(cfgs).learner
    assert L.extrapolation.eta_c2.tolist() == [0.5, 20.0] and "extrapolation.eta_c2" in L.member_tensors()


@pytest.mark.slow
def test_32_member_paper_sweep_is_one_batch_and_matches(tmp_path):
    """The 32 members as one batch against members run one by one: the grid's ends (the 4 of
    ρ = −0.2, whose three larger gains run away at 9.4, 9.5 and 26.8 s, and ρ = +0.2 with its
    smallest and largest gain), as two `--no-batch` sweeps beside the batch, all three at once
    (the machine's two cores). A batch member takes its own steps whatever the other members
    are, so the ends stand for the grid. Stepped eagerly
    (`solver.compile: false`): the 32-row compiled loop took 181 s to compile against this
    sweep's 64 s eagerly (2026-12-23), and a per-member batch through the compiled loop is
    tests/test_loop.py's claim (each member's eager steps, to the solver's last bit)."""
    import os
    import subprocess
    import sys

    import yaml

    spec = yaml.safe_load((CONFIGS / "sweeps" / "slip_gain.yaml").read_text())
    spec["base"] = str(CONFIGS / "repro_rho_pos.yaml")
    spec["set"] = {**spec["set"], "solver.compile": False}
    slips = spec["grid"]["plant.slip"]
    files = []
    gains = spec["grid"]["critic.eta_c"]
    ends = (("batch", slips, gains, []), ("low", slips[:1], gains, ["--no-batch"]),
            ("high", slips[-1:], [gains[0], gains[-1]], ["--no-batch"]))  # ρ = +0.2: its smallest and largest gain
    for name, part, g, extra in ends:
        f = tmp_path / f"{name}.yaml"
        f.write_text(yaml.safe_dump(dict(spec, grid={**spec["grid"], "plant.slip": part, "critic.eta_c": g}), sort_keys=False))
        files.append((f, tmp_path / name, extra))
    one_thread = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")  # three processes on two cores
    procs = [subprocess.Popen([sys.executable, "-m", "mwmr_torch.cli", "sweep", str(f), "--out", str(out), *extra],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=one_thread)
             for f, out, extra in files]
    for p in procs:
        _, err = p.communicate(timeout=1800)
        assert p.returncode == 0, err
    ra = rows(next((tmp_path / "batch").iterdir()))
    # slip_gain freezes runaway members at |x| > 1000: ρ = −0.2, −0.1, −0.05 with ηc ≥ 4 run away
    diverged = {1, 2, 3, 5, 6, 7, 9, 10, 11}
    assert len(ra) == 32 and {x["batch_size"] for x in ra} == {"32"}
    assert [x["status"] for x in ra] == ["diverged" if i in diverged else "completed" for i in range(32)]
    rb = rows(next((tmp_path / "low").iterdir())) + rows(next((tmp_path / "high").iterdir()))
    assert len(rb) == 6 and {x["batch_size"] for x in rb} == {"1"}
    for x, y in zip(ra[:4] + [ra[-4], ra[-1]], rb):
        assert (x["plant.slip"], x["critic.eta_c"]) == (y["plant.slip"], y["critic.eta_c"])
        assert x["status"] == y["status"]
        assert x["nfev"] == y["nfev"]  # per-member steps: each member takes the steps it takes alone
        for key in ("error_band_abs_max", "cost", "weight_gap_relative"):
            if x[key] == "" or y[key] == "":  # a diverged member has no band: both must lack it
                assert x[key] == y[key] == "", (key, x[key], y[key])
            else:
                assert float(x[key]) == pytest.approx(float(y[key]), rel=1e-9), key


@pytest.mark.parametrize("text,message", [
    ("base: nope.yaml\n", "base config not found"),
    ("grid: {{plant.slip: [0.1]}}\n", "sweep.base"),
    ("base: {base}\ngrid: {{plant.slip: 0.1}}\n", "non-empty list"),
    ("base: {base}\nzip: {{plant.slip: [0.1, 0.2], critic.eta_c: [1.0]}}\n", "equal lengths"),
    ("base: {base}\ngrid: {{critic.eta_cc: [1.0]}}\n", "did you mean 'critic.eta_c'"),
    ("base: {base}\ngrid: {{critic.eta_c: [-1.0]}}\n", "non-negative"),
    ("base: {base}\nbogus: 1\n", "unknown sweep key"),
    ("base: {base}\nseeds: [a]\n", "integers"),
    ("- 1\n", "mapping"),
])
def test_bad_sweep_files(tmp_path, text, message):
    r, out = run_sweep(tmp_path, text.format(base=CONFIGS / "repro_rho_pos.yaml"))
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("step_size", ["per_member", pytest.param("shared", marks=pytest.mark.slow)])
def test_a_diverging_member_is_frozen_and_the_rest_of_the_batch_goes_on(tmp_path, step_size):
    text = f"""name: div
base: {CONFIGS / "repro_rho_pos.yaml"}
set: {{duration: 10.0, solver.blowup: 1000.0, solver.step_size: {step_size}, solver.compile: false}}
grid:
  plant.slip: [-0.1, 0.1]
"""
    r, out = run_sweep(tmp_path, text)
    assert r.returncode == 0, r.stderr
    r2, out2 = run_sweep(tmp_path, text, "--no-batch")
    (a,), (b,) = list(out.iterdir()), list(out2.iterdir())
    ra, rb = rows(a), rows(b)
    assert [x["status"] for x in ra] == [x["status"] for x in rb] == ["diverged", "completed"]
    assert ra[0]["batch_size"] == "2"
    # per member: each member takes the steps it takes alone (README: to 1e-9); a shared step
    # is the batch's worst member's, so there the numbers agree to the solver tolerance only
    rel = 1e-9 if step_size == "per_member" else 1e-3
    assert float(ra[1]["error_band_abs_max"]) == pytest.approx(float(rb[1]["error_band_abs_max"]), rel=rel)
    assert float(ra[0]["cost"]) == pytest.approx(float(rb[0]["cost"]), rel=rel)
    sa, sb = (json.loads((d / r["run"] / "summary.json").read_text()) for d, r in ((a, ra[0]), (b, rb[0])))
    assert sa["t_diverged"] is not None and "exceeded solver.blowup" in sa["reason"]
    if step_size == "per_member":
        assert sa["t_diverged"] == pytest.approx(sb["t_diverged"], rel=1e-9)


RAY_SWEEP = """name: on_ray
base: {base}
set: {{duration: 0.5}}
grid:
  critic.eta_c: [5.0, 10.0]
  basis.degrees: [[2], [2, 4]]
"""


@pytest.mark.slow  # Ray's start-up (~8 s): with the slow suite's other Ray tests (test_long_work, test_bench)
def test_ray_backend_runs_each_batch_as_a_job_and_matches_local(tmp_path, ray_alone):
    pytest.importorskip("ray")
    text = RAY_SWEEP.format(base=CONFIGS / "vl2010_nonlinear.yaml")
    r, out = run_sweep(tmp_path, text, "--backend", "ray", process=True)
    assert r.returncode == 0, r.stderr
    assert "2 job(s) sent to Ray" in r.stderr  # two bases: two batches, two jobs
    r2, out2 = run_sweep(tmp_path, text)
    assert r2.returncode == 0, r2.stderr
    (a,), (b,) = list(out.iterdir()), list(out2.iterdir())
    ra, rb = rows(a), rows(b)
    assert len(ra) == 4 and [x["batch_size"] for x in ra] == ["2"] * 4
    for x, y in zip(ra, rb):
        assert x["status"] == y["status"] == "completed"
        assert float(x["cost"]) == pytest.approx(float(y["cost"]), rel=1e-12)
        assert float(x["weight_gap_relative"]) == pytest.approx(float(y["weight_gap_relative"]), rel=1e-9, abs=1e-15)


def here_and_on_two_workers(tmp_path, monkeypatch, text):
    """The sweep ``text`` run in this process, then on two worker processes in two batches:
    the two sweep folders."""
    for d in ("one", "pool"):
        (tmp_path / d).mkdir()
    r, out = run_sweep(tmp_path / "one", text)
    assert r.returncode == 0, r.stderr
    monkeypatch.setenv("MWMR_TORCH_WORKERS", "2")
    r2, out2 = run_sweep(tmp_path / "pool", text)
    assert r2.returncode == 0, r2.stderr
    assert "2 group(s) on 2 worker processes" in r2.stderr
    (a,), (b,) = list(out.iterdir()), list(out2.iterdir())
    return a, b


def test_batches_on_a_pool_of_worker_processes_give_the_rows_of_one_after_another(tmp_path, monkeypatch):
    """Two batches (two bases) on two worker processes, against the same sweep in this process:
    the same rows; a bad MWMR_TORCH_WORKERS is one line."""
    text = RAY_SWEEP.format(base=CONFIGS / "vl2010_nonlinear.yaml")
    a, b = here_and_on_two_workers(tmp_path, monkeypatch, text)
    ra, rb = rows(a), rows(b)
    assert len(ra) == len(rb) == 4
    for x, y in zip(ra, rb):
        assert x["status"] == y["status"] == "completed"
        assert float(x["cost"]) == float(y["cost"]) and x["nfev"] == y["nfev"]
        assert float(x["weight_gap_relative"]) == float(y["weight_gap_relative"])
    monkeypatch.setenv("MWMR_TORCH_WORKERS", "two")
    (tmp_path / "bad").mkdir()
    r3, out3 = run_sweep(tmp_path / "bad", text)
    assert r3.returncode == 2 and "MWMR_TORCH_WORKERS must be a positive integer" in r3.stderr, r3.stderr
    assert len(r3.stderr.strip().splitlines()) == 1


def test_spread_splits_a_batch_interleaved_until_every_worker_has_one():
    from mwmr_torch.apps.sweep import spread

    ten = [list(range(10))]
    assert spread(ten, 1) == ten
    assert spread(ten, 2) == [[0, 2, 4, 6, 8], [1, 3, 5, 7, 9]]
    assert spread(ten, 4) == [[0, 4, 8], [2, 6], [1, 5, 9], [3, 7]]
    assert spread([[0, 1, 2]], 2) == [[0, 1, 2]]  # halves of fewer than 2 members: kept whole
    assert spread([[0, 1], [2, 3, 4, 5]], 2) == [[0, 1], [2, 3, 4, 5]]  # a batch per worker already
    assert sorted(i for g in spread(ten, 64) for i in g) == list(range(10))
    assert min(len(g) for g in spread(ten, 64)) >= 2


def _starts_a_child() -> int:
    import multiprocessing

    p = multiprocessing.get_context("spawn").Process(target=print)
    p.start()
    p.join()
    return p.exitcode


def test_a_pooled_batch_may_start_a_process_of_its_own():
    """A batch's loop compiles in a child process (within its budget, or beside the run): a
    pool's daemonic workers may not start one ("daemonic processes are not allowed to have
    children"), the pool of sweeps' and benches' workers may."""
    import multiprocessing.pool

    from mwmr_torch.apps.jobs import _Parents

    with multiprocessing.pool.Pool(1, context=_Parents()) as pool:
        assert pool.apply(_starts_a_child) == 0


def test_a_lone_batch_on_two_workers_is_split_and_gives_the_rows_of_one_batch(tmp_path, monkeypatch):
    """One structure's 4 members: one batch in this process, two interleaved batches of 2 on
    two worker processes (the plan says so); every member's row the same."""
    text = """name: split
base: {base}
set: {{duration: 0.5}}
grid:
  critic.eta_c: [5.0, 7.5, 10.0, 12.5]
""".format(base=CONFIGS / "vl2010_nonlinear.yaml")
    a, b = here_and_on_two_workers(tmp_path, monkeypatch, text)
    assert json.loads((a / "plan.json").read_text())["groups"] == [[0, 1, 2, 3]]
    assert json.loads((b / "plan.json").read_text())["groups"] == [[0, 2], [1, 3]]
    ra, rb = rows(a), rows(b)
    assert [x["batch_size"] for x in ra] == ["4"] * 4 and [x["batch_size"] for x in rb] == ["2"] * 4
    for x, y in zip(ra, rb):
        assert x["status"] == y["status"] == "completed" and x["nfev"] == y["nfev"]
        assert float(x["cost"]) == pytest.approx(float(y["cost"]), rel=1e-12)
        assert float(x["weight_gap_relative"]) == pytest.approx(float(y["weight_gap_relative"]), rel=1e-9)


def test_unreachable_ray_cluster_is_one_clear_error(tmp_path):
    pytest.importorskip("ray")
    text = RAY_SWEEP.format(base=CONFIGS / "vl2010_nonlinear.yaml")
    r, out = run_sweep(tmp_path, text, "--backend", "ray", "--address", "127.0.0.1:1")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "Ray" in r.stderr.strip().splitlines()[-1]
    assert not out.exists() or not any(out.iterdir())


def test_member_folder_names_are_shell_safe():
    import re

    from mwmr_torch.apps.sweep import safe_name
    from mwmr_torch.core.config import override_text

    swept = {"critic.eta_c": 5.0, "basis.kind": "polynomial", "plant.x0": [1.0, -1.0], "name": "a b/c"}
    label = safe_name("-".join(f"{k.split('.')[-1]}{override_text(v)}" for k, v in swept.items()))
    assert label == "eta_c5.0-kindpolynomial-x0_1.0_-1.0_-namea_b_c"
    assert re.fullmatch(r"[A-Za-z0-9._-]+", label)
    assert safe_name("[]") == "member"
