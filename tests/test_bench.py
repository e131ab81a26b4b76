"""``mwmr-torch bench`` end to end on a tiny suite: a built-in problem and a plugin problem
(plugin plant with optimal_value and plugin λ_M²), polynomial, StaF and a short basis."""
import csv
import json
import os

import pytest
from conftest import CONFIGS, cli
from test_known_optima import PLUGIN, PLUGIN_CONFIG

SUITE = f"""
name: tiny
problems:
  vl2010: {{config: {CONFIGS / 'vl2010_nonlinear_extrapolation.yaml'}, set: {{duration: 8.0}}}}
  cubic: cubic.yaml
bases:
  poly2: {{basis: {{kind: polynomial, degrees: [2]}}}}
  short: {{basis: {{kind: polynomial, exponents: [[2, 0], [1, 1]]}}}}
  staf3:
    basis: {{kind: staf, offsets: [[0.0, 0.7], [0.6062, -0.35], [-0.6062, -0.35]]}}
    critic: {{extrapolation: {{sampler: state, box: 2.1, spread: {{dbar: 1.0e-5, v2: 1.0}}, resample: true}}}}
seeds: [0]
set: {{solver.compile: false, solver.blowup: 100.0, logging.every: 0.2}}
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("bench")
    (d / "cubic.py").write_text(PLUGIN)
    (d / "cubic.yaml").write_text(PLUGIN_CONFIG)
    (d / "tiny.yaml").write_text(SUITE)
    r = cli("bench", str(d / "tiny.yaml"), "--out", str(d / "out"), "--no-progress")
    assert r.returncode == 0, r.stderr
    (bench_dir,) = (d / "out").iterdir()
    return bench_dir, r


def test_bench_writes_its_tables_and_one_row_per_cell(tiny):
    bench_dir, r = tiny
    for f in ("bench.csv", "bench.md", "bench.json", "bench.png", "bench_summary.csv"):
        assert (bench_dir / f).is_file(), f
    rows = {(x["problem"], x["basis"]): x for x in json.loads((bench_dir / "bench.json").read_text())["rows"]}
    assert len(rows) == 6
    with open(bench_dir / "bench.csv") as fh:
        head = next(csv.reader(fh))
    for col in ("problem", "basis", "seed", "status", "terms", "cost_ratio", "start_cost_ratio", "value_error",
                "online_cost_ratio",
                "bellman_error", "wall_seconds", "nfev", "run_dir"):
        assert col in head
    assert "| vl2010 |" in (bench_dir / "bench.md").read_text() and str(bench_dir) in r.stdout


def _rows(bench_dir):
    return {(x["problem"], x["basis"]): x for x in json.loads((bench_dir / "bench.json").read_text())["rows"]}


def test_exact_bases_reach_the_optimum_and_nothing_beats_it(tiny):
    rows = _rows(tiny[0])
    for problem in ("vl2010", "cubic"):
        row = rows[(problem, "poly2")]
        assert row["status"] == "completed"
        assert 0.999 <= row["cost_ratio"] <= 1.005, row
        assert row["value_error"] < 1e-3 and row["value_error_on"] == "region"
        assert row["online_cost_ratio"] > 1.0  # learning from a wrong start costs more than V*
    assert rows[("cubic", "poly2")]["terms"] == 1 and rows[("vl2010", "poly2")]["terms"] == 3
    # the start (Ŵa(0) = 3: u = −3x where u* = −x) scored by the same rule, and learning improves on it
    start = rows[("cubic", "poly2")]["start_cost_ratio"]
    assert start > 1.05 and start > rows[("cubic", "poly2")]["cost_ratio"], start
    for row in rows.values():
        if row["status"] == "completed" and row.get("cost_ratio") is not None:
            assert row["cost_ratio"] >= 0.999, row


def test_a_diverging_cell_and_a_cell_that_does_not_fit_are_rows(tiny):
    rows = _rows(tiny[0])
    short = rows[("vl2010", "short")]
    assert short["status"] == "diverged" and short["cost_ratio"] is None and "blowup" in short["reason"]
    bad = rows[("cubic", "staf3")]  # 2-D offsets on a 1-D plant
    assert bad["status"] == "invalid" and "basis.offsets" in bad["reason"]
    assert "invalid" in tiny[1].stderr


def test_staf_is_scored_along_its_trajectory_and_every_cell_has_an_hparams_row(tiny):
    bench_dir = tiny[0]
    rows = _rows(bench_dir)
    staf = rows[("vl2010", "staf3")]
    assert staf["status"] == "completed" and staf["value_error_on"] == "trajectory" and staf["terms"] == 3
    for row in rows.values():
        if row["status"] == "invalid":
            continue
        run = bench_dir / row["run_dir"]
        events = b"".join(p.read_bytes() for p in run.glob("events.out.tfevents.*"))
        assert b"_hparams_/session_start_info" in events and b"bench/bellman_error" in events, row["run_dir"]
        if row["status"] == "completed":
            assert b"bench/cost_ratio" in events
            assert json.loads((run / "evaluation.json").read_text())["ratio"] == pytest.approx(row["cost_ratio"])


@pytest.mark.slow  # Ray's start-up: ~30 s (the sweep's Ray tests already cover the backend by default)
def test_ray_backend_gives_the_local_cells(tmp_path, ray_alone):
    """The one-cell suite on Ray and here (its own local run, not the module's whole suite:
    the slow session would compute that fixture again only for this cell)."""
    pytest.importorskip("ray")
    suite = SUITE.replace("  cubic: cubic.yaml\n", "").split("  short:")[0] + "seeds: [0]\n" + SUITE.split("seeds: [0]\n")[1]
    (tmp_path / "ray.yaml").write_text(suite)
    got = {}
    for backend in ("ray", "local"):
        out = tmp_path / f"out-{backend}"
        r = cli("bench", str(tmp_path / "ray.yaml"), "--out", str(out), "--backend", backend, "--no-progress",
                process=backend == "ray")
        assert r.returncode == 0, r.stderr
        (bench_dir,) = out.iterdir()
        (got[backend],) = _rows(bench_dir).values()
    row, local = got["ray"], got["local"]
    assert (row["problem"], row["basis"]) == ("vl2010", "poly2")
    assert row["cost_ratio"] == pytest.approx(local["cost_ratio"], rel=1e-12) and row["nfev"] == local["nfev"]


@pytest.mark.slow  # a pool of worker processes (torch started twice); the budget itself is tested in-process above
def test_budgeted_cells_on_two_processes_at_once_give_the_cells_of_one_after_another(tiny, tmp_path, monkeypatch):
    """Three of the tiny suite's cells with a budget on two worker processes (two at once, and
    one worker taking a second cell): the module's cells."""
    monkeypatch.setenv("MWMR_TORCH_WORKERS", "2")
    suite = SUITE.replace("  cubic: cubic.yaml\n", "") + "budget: 600\n"
    (tmp_path / "two.yaml").write_text(suite)
    r = cli("bench", str(tmp_path / "two.yaml"), "--out", str(tmp_path / "out"), "--no-progress")
    assert r.returncode == 0, r.stderr
    (bench_dir,) = (tmp_path / "out").iterdir()
    got, want = _rows(bench_dir), _rows(tiny[0])
    assert set(got) == {("vl2010", "poly2"), ("vl2010", "short"), ("vl2010", "staf3")}
    for key, row in got.items():
        for col in ("status", "reason", "cost_ratio", "nfev", "value_error", "start_cost_ratio"):
            a, b = row.get(col), want[key].get(col)
            assert a == b or (a != a and b != b), (key, col, a, b)  # NaN: the same NaN


#: one cell of 1,000 simulated seconds, eagerly (minutes), under a budget
LONG_CELL = """
name: budget
problems:
  vl2010: {config}
bases:
  poly2: {{basis: {{kind: polynomial, degrees: [2]}}}}
set: {{solver.compile: false, duration: 1000.0}}
budget: {budget}
"""


def _long_cell_row(tmp_path, budget):
    """The bench row of :data:`LONG_CELL` under ``budget`` seconds."""
    (tmp_path / "b.yaml").write_text(LONG_CELL.format(config=CONFIGS / "vl2010_nonlinear_extrapolation.yaml", budget=budget))
    r = cli("bench", str(tmp_path / "b.yaml"), "--out", str(tmp_path / "out"), "--no-progress")
    assert r.returncode == 0, r.stderr
    (bench_dir,) = (tmp_path / "out").iterdir()
    (row,) = _rows(bench_dir).values()
    return row


def test_a_batch_that_would_run_far_past_its_budget_is_stopped_early_and_says_so(tmp_path):
    """1,000 simulated seconds of VL2010 eagerly need minutes; with a budget of 20 s the batch is
    stopped once a quarter of it has passed and its projection is over four budgets: its row says
    when, where and how long it would have taken."""
    row = _long_cell_row(tmp_path, 20)
    assert row["status"] == "timeout" and "would take ~" in row["reason"], row["reason"]
    stopped_after = float(row["reason"].split("stopped after ")[1].split(" s")[0])
    would_take = float(row["reason"].split("would take ~")[1].split(" s")[0])
    t = float(row["reason"].split("at t = ")[1].split(" s")[0])
    assert 5 <= stopped_after < 20  # past a quarter of 20 s, before 20 s
    assert float(row["wall_seconds"]) == pytest.approx(stopped_after, abs=1)
    assert would_take > 80 and 0 < t < 1000
    # at the run's own rate (its stepping since its first sample, not the worker's start-up before it):
    # below the job's seconds stretched to the whole 1,000 s
    assert would_take <= stopped_after / t * 1000 + 1


def test_a_batch_past_the_budget_is_stopped_and_is_a_timeout_row(tmp_path):
    row = _long_cell_row(tmp_path, 2)
    assert row["status"] == "timeout" and "budget of 2 s" in row["reason"]
    (tmp_path / "c.yaml").write_text(LONG_CELL.format(config=CONFIGS / "vl2010_nonlinear_extrapolation.yaml", budget=-1))
    r = cli("bench", str(tmp_path / "c.yaml"), "--out", str(tmp_path / "out2"))
    assert r.returncode == 2 and "bench.budget" in r.stderr and not (tmp_path / "out2").exists()


def test_a_stopped_bench_resumed_gives_the_uninterrupted_cells(tiny, tmp_path):
    import signal
    import subprocess
    import sys
    import time

    suite = tiny[0].parents[1] / "tiny.yaml"
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "mwmr_torch.cli", "bench", str(suite), "--out", str(out), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not list(out.glob("*/.batches/000/rows.json")):  # the first batch is done, the rest is not
        assert proc.poll() is None and time.time() - t0 < 300, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    (bench_dir,) = out.iterdir()
    assert (bench_dir / "bench.csv").exists() and f"bench --resume {bench_dir}" in err
    r = cli("bench", "--resume", str(bench_dir), "--no-progress")
    assert r.returncode == 0, r.stderr
    want, got = _rows(tiny[0]), _rows(bench_dir)
    assert got.keys() == want.keys()
    for key, row in want.items():
        for col in ("status", "reason", "cost_ratio", "value_error", "nfev", "terms", "bellman_error"):
            assert got[key].get(col) == row.get(col), (key, col)
    r = cli("sweep", "--resume", str(bench_dir))
    assert r.returncode == 2 and "is a bench folder" in r.stderr


@pytest.mark.parametrize("bases, words", [
    ("  poly2: {basis: {kind: polynomial, degrees: [2]}, critic: {eta_cc: 1.0}}\n", "critic.eta_cc"),
    ("  poly2: {basis: {kind: polynomial, degrees: [2]}, critic: {eta_c: -1.0}}\n", "critic.eta_c"),
    ("  staf3: {basis: {kind: staf, offsets: [[0.0, 0.7, 0.1]]}}\n", "builds on no problem"),
    ("  mlp: {basis: {kind: mlp, size: 4, widths: [4], train: {lr: 0.01}}}\n", "basis.train.lr"),
], ids=["unknown-key", "bad-value", "fits-no-problem", "trained-layers"])
def test_a_suite_with_a_wrong_cell_is_refused_before_any_cell_runs(bases, words, tmp_path):
    suite = f"""
name: wrong
problems:
  vl2010: {CONFIGS / 'vl2010_nonlinear_extrapolation.yaml'}
  vrabie: {CONFIGS / 'vrabie2009.yaml'}
bases:
  quad: {{basis: {{kind: polynomial, degrees: [2]}}}}
{bases}set: {{solver.compile: false, duration: 0.5}}
"""
    (tmp_path / "w.yaml").write_text(suite)
    r = cli("bench", str(tmp_path / "w.yaml"), "--out", str(tmp_path / "out"))
    assert r.returncode == 2 and words in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "out").exists()


def test_seeds_are_summarized_with_their_spread_and_overlapping_ranges_are_ties():
    from mwmr_torch.apps.bench import ranking, spread

    def row(basis, seed, ratio, status="completed"):
        return {"problem": "p", "basis": basis, "seed": seed, "status": status, "terms": 3,
                "cost_ratio": ratio if status == "completed" else None, "value_error": 0.1 * seed,
                "start_cost_ratio": 2.0}

    rows = ([row("a", s, r) for s, r in enumerate([1.02, 1.01, 1.03])]
            + [row("b", s, r) for s, r in enumerate([1.025, 1.04])] + [row("b", 2, None, "diverged")]
            + [row("c", s, r) for s, r in enumerate([1.001, 1.002])] + [row("d", 0, None, "timeout")])
    summary = {r["basis"]: r for r in spread(rows)}
    a = summary["a"]
    got = (a["seeds"], a["completed"], a["cost_ratio_median"], a["cost_ratio_min"], a["cost_ratio_max"])
    assert got == (3, 3, 1.02, 1.01, 1.03)
    assert a["value_error_median"] == pytest.approx(0.1) and a["start_cost_ratio_median"] == 2.0
    assert (summary["b"]["completed"], summary["b"]["cost_ratio_median"]) == (2, pytest.approx(1.0325))
    assert summary["d"]["completed"] == 0 and summary["d"]["cost_ratio_median"] is None
    (line, _) = ranking(list(summary.values()))
    # c [1.001, 1.002] < a [1.01, 1.03] < b [1.025, 1.04]: b's range overlaps a's, a's does not overlap c's
    assert line.index("1. c") < line.index("2. a") < line.index("3. b")
    assert "3. b 1.0325 [1.025, 1.04] (2/3 seeds) **tie**" in line and "2. a 1.02 [1.01, 1.03] (3/3 seeds) ·" in line
    assert "d: none of 1 completed" in line
    # equal to rounding (two exact bases at 1 − 3e-9) are a tie, not a rank
    exact = spread([row("e", 0, 0.9999999971322261), row("f", 0, 0.9999999971322269)])
    assert "2. f 1 [1, 1] (1/1 seeds) **tie**" in ranking(exact)[0]


def test_the_heat_map_labels_cells_without_a_completed_seed():
    from mwmr_torch.apps.bench import _label

    assert _label(["diverged", "diverged"]) == "diverged" and _label(["timeout", "diverged"]) == "diverged/timeout"
    assert _label(["invalid"]) == "n/a"


def test_a_basis_entry_may_carry_its_own_seeds(tmp_path):
    from mwmr_torch.apps.bench import load_suite
    from mwmr_torch.core.config import ConfigError

    suite = f"""
name: seeds
problems:
  vl2010: {CONFIGS / 'vl2010_nonlinear_extrapolation.yaml'}
bases:
  quad: {{basis: {{kind: polynomial, degrees: [2]}}}}
  mlp: {{basis: {{kind: mlp, size: 4, widths: [4]}}, seeds: [3, 4, 5]}}
seeds: [0]
"""
    (tmp_path / "s.yaml").write_text(suite)
    _, cells = load_suite(tmp_path / "s.yaml")
    assert [(c["basis"], c["seed"]) for c in cells] == [("quad", 0), ("mlp", 3), ("mlp", 4), ("mlp", 5)]
    assert all(c["cfg"]["seed"] == c["seed"] for c in cells)
    (tmp_path / "t.yaml").write_text(suite.replace("seeds: [3, 4, 5]", "seeds: [1.5]"))
    with pytest.raises(ConfigError, match=r"bench\.bases\.mlp\.seeds"):
        load_suite(tmp_path / "t.yaml")


def test_the_robot_suite_builds_and_its_rbf_variant_vanishes_with_the_error():
    """configs/bench/robot.yaml: every cell builds (paper51, product bases, the RBF plugin beside
    it, the deep basis); the plugin's φ(0, x_r) = 0 and ∂φ/∂e(0, x_r) = 0, as a tracking value needs."""
    import sys

    import torch

    from mwmr_torch.apps.bench import check_cells, load_suite

    _, cells = load_suite(CONFIGS / "bench" / "robot.yaml")
    check_cells(cells)
    assert [c["basis"] for c in cells] == ["paper51", "product21", "product147", "qrbf147", "deep273"]
    assert all(c["error"] is None for c in cells)
    sys.path.insert(0, str(CONFIGS / "bench"))
    from quadratic_rbf import QuadraticRBF

    basis = QuadraticRBF(12, 6, seed=0)
    assert basis.size == 147
    z = torch.cat((torch.zeros(5, 6, dtype=torch.float64), torch.randn(5, 6, dtype=torch.float64)), -1).requires_grad_()
    phi = basis(z)
    (grad,) = torch.autograd.grad(phi.sum(), z)
    assert phi.abs().max() == 0 and grad[:, :6].abs().max() == 0


AUTO_SUITE = f"""
name: auto
problems:
  vl2010: {{config: {CONFIGS / 'vl2010_nonlinear.yaml'}, set: {{duration: 4.0}}}}
bases:
  poly2: {{basis: {{kind: polynomial, degrees: [2]}}}}
  short: {{basis: {{kind: polynomial, exponents: [[2, 0], [1, 1]]}}, critic: {{W0: 1.0}}, actor: {{W0: 1.0}}}}
seeds: [0, 1]
set: {{solver.blowup: 100.0, logging.every: 0.2}}
"""


def test_a_bench_of_auto_cells_steps_them_through_cached_loops_and_compiles_its_structures_beside(tmp_path, monkeypatch):
    """solver.compile: auto cells run as ``cached`` (no compile per cell: eager here, nothing is
    cached) and one process beside is handed one config per structure (2 bases × 2 seeds: 2),
    the last cells' first, under the queue's lock, within both structures' budgets."""
    from mwmr_torch.apps import precompile
    from mwmr_torch.solvers.compiled import background

    started = []
    monkeypatch.setenv("MWMR_TORCH_UPGRADE", "1")
    monkeypatch.setattr(background, "compile_alone",
                        lambda build, budget, folder, lock: started.append((build, budget, lock)) or True)
    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path / "cache"))
    (tmp_path / "auto.yaml").write_text(AUTO_SUITE)
    r = cli("bench", str(tmp_path / "auto.yaml"), "--out", str(tmp_path / "out"), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "compiling the 2 structure(s) beside, one after another at the lowest priority" in r.stderr
    ((build, budget, lock),) = started
    assert lock == precompile.QUEUE_LOCK and budget == 2 * 2 * 240.0  # each structure's run and scoring rollouts
    (bench_dir,) = (tmp_path / "out").iterdir()
    rows = json.loads((bench_dir / "bench.json").read_text())["rows"]
    assert len(rows) == 4 and {x["loop"] for x in rows} == {"eager"} and "| loop |" in (bench_dir / "bench.md").read_text()
    for x in rows:
        summary = json.loads((bench_dir / x["run_dir"] / "summary.json").read_text())
        assert summary["loop_reason"] == "solver.compile is cached and no compiled loop of this structure is cached"
    cfgs = _member_configs(bench_dir)
    assert {c["solver"]["compile"] for c in cfgs} == {"cached"}
    todo = precompile.structures(list(reversed(cfgs)))
    assert [c["basis"].get("exponents") for c in todo] == [[[2, 0], [1, 1]], None]  # the last cells' first
    short = precompile.short_run(todo[0])
    assert short["duration"] == pytest.approx(0.4) and short["solver"]["compile"] is True and todo[0]["duration"] == 4.0
    monkeypatch.setenv("MWMR_TORCH_UPGRADE", "0")  # as the test suites run: nothing beside
    assert not precompile.compile_beside(cfgs) and len(started) == 1
    # the cells' wall seconds kept for the next bench's order (longest first)
    timings = json.loads((tmp_path / "cache" / "bench_timings.json").read_text())
    assert sorted(timings.values()) == sorted(x["wall_seconds"] for x in rows)
    monkeypatch.setenv("MWMR_TORCH_UPGRADE", "1")
    # a suite whose cells say cached themselves: stepped as they are, nothing handed beside
    (tmp_path / "cached.yaml").write_text(AUTO_SUITE.replace("name: auto", "name: cached").replace(
        "seeds: [0, 1]", "seeds: [0]").replace("logging.every: 0.2", "logging.every: 0.2, solver.compile: cached"))
    r = cli("bench", str(tmp_path / "cached.yaml"), "--out", str(tmp_path / "out2"), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert len(started) == 1 and "beside" not in r.stderr
    (bench_dir,) = (tmp_path / "out2").iterdir()
    assert {c["solver"]["compile"] for c in _member_configs(bench_dir)} == {"cached"}


def test_workers_take_untimed_jobs_first_then_the_longest():
    from mwmr_torch.apps.jobs import run_order

    jobs = [{"expected_seconds": 3.0}, {}, {"expected_seconds": 60.0}, {"expected_seconds": None}, {"expected_seconds": 0.5}]
    assert run_order(jobs, [0, 1, 2, 3, 4]) == [1, 3, 2, 0, 4]
    assert run_order(jobs, [4, 0]) == [0, 4]


def _member_configs(bench_dir):
    import yaml

    rows = json.loads((bench_dir / "bench.json").read_text())["rows"]
    return [yaml.safe_load((bench_dir / x["run_dir"] / "config.yaml").read_text()) for x in rows]


@pytest.mark.slow  # a real compile beside the bench (~20-40 s): the slow suite's
def test_the_bench_after_one_whose_structures_compiled_beside_steps_its_cells_compiled(tmp_path, monkeypatch):
    """The suite run twice: the first steps its cells eagerly while their structure compiles
    beside it; once that process has ended the second steps them compiled, with the same
    evaluations and scores."""
    import time

    from mwmr_torch.apps.precompile import QUEUE_LOCK
    from mwmr_torch.solvers.compiled.background import Busy, take_lock

    monkeypatch.setenv("MWMR_TORCH_UPGRADE", "1")
    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path / "cache"))
    one = AUTO_SUITE.replace("seeds: [0, 1]", "seeds: [0]")
    (tmp_path / "one.yaml").write_text("\n".join(line for line in one.splitlines() if not line.startswith("  short:")))
    got = []
    for run in ("first", "second"):
        r = cli("bench", str(tmp_path / "one.yaml"), "--out", str(tmp_path / run), "--no-progress")
        assert r.returncode == 0, r.stderr
        (bench_dir,) = (tmp_path / run).iterdir()
        (row,) = json.loads((bench_dir / "bench.json").read_text())["rows"]
        got.append(row)
        deadline = time.monotonic() + 400
        while True:  # the process beside holds its lock until it has compiled
            try:
                os.close(take_lock(tmp_path / "cache" / "loops" / QUEUE_LOCK))
                break
            except Busy:
                assert time.monotonic() < deadline, "the compile beside the bench did not end"
                time.sleep(1.0)
    first, second = got
    assert (first["loop"], second["loop"]) == ("eager", "compiled")
    assert first["nfev"] == second["nfev"] and first["status"] == second["status"] == "completed"
    assert second["cost_ratio"] == pytest.approx(first["cost_ratio"], rel=1e-9)
    assert second["value_error"] == pytest.approx(first["value_error"], rel=1e-6, abs=1e-12)


def test_scoring_rollouts_are_a_module_whose_rows_are_the_frozen_actors():
    """A cell's scoring rolls its actors out as one module (the compiled loop can step it): the
    rows' own tensor is Ŵa, and with ``auto`` in the config the rollout only looks for a cached
    loop (``cached``), never compiling one itself."""
    import torch

    from mwmr_torch.apps.evaluate import _policies
    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build

    problem = build([load(CONFIGS / "vl2010_nonlinear.yaml", ["duration=1.0", "solver.compile=auto"])])
    W0 = problem.learner.actor.W[0]
    rolled = _policies(problem, [W0, 0.5 * W0], None, None)
    assert isinstance(rolled.f, torch.nn.Module) and rolled.solver.compile == "cached"
    assert problem.solver.compile == "auto"  # the run's own solver is left as it is
    (name, Wa), = rolled.f.member_tensors().items()
    assert name == "control.Wa" and torch.equal(Wa, torch.stack([W0, 0.5 * W0]))
    rolled.to(0.4)
    assert rolled.loop() == "eager"


@pytest.mark.slow  # two compiles (~45 s): the cell's loop and its scoring rollouts'
def test_the_queue_compiles_a_cells_scoring_rollouts_which_then_score_as_eagerly(tmp_path, monkeypatch):
    """What the bench's queue compiles for a structure (:func:`precompile.compile_each` with
    ``scoring``) includes the loop of its scoring rollouts: the next scoring steps it, with the
    eager scores (the same horizons; ratios to 1e-12 relative)."""
    from mwmr_torch.apps.evaluate import optimal_scores_of
    from mwmr_torch.apps.precompile import compile_each
    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build

    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path / "cache"))
    cfg = load(CONFIGS / "vl2010_nonlinear.yaml", ["duration=2.0", "solver.compile=cached", "logging.every=0.2"])

    def scores():
        problem = build([cfg])
        W0 = problem.learner.actor.W[0]
        return optimal_scores_of(problem, [W0, 0.9 * W0], 2.0)

    eager = scores()
    assert [s["learned"]["loop"] for s in eager] == ["eager", "eager"]
    assert compile_each([cfg], scoring=True) == 1
    compiled = scores()
    assert [s["learned"]["loop"] for s in compiled] == ["compiled", "compiled"]
    for a, b in zip(eager, compiled):
        assert a["horizon"] == b["horizon"] == 8.0 and a["learned"]["status"] == b["learned"]["status"]
        assert b["ratio"] == pytest.approx(a["ratio"], rel=1e-12)
        assert b["learned"]["ise"] == pytest.approx(a["learned"]["ise"], rel=1e-12)


def test_a_rollout_of_a_function_law_is_never_compiled():
    """A law given as a function (the LQR's feedback in ``evaluate``) is no structure: its
    rollout steps eagerly even where compiling is asked for."""
    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build
    from mwmr_torch.engine.rollout import Rollouts

    problem = build([load(CONFIGS / "vl2010_nonlinear.yaml", ["duration=1.0"])])
    n = problem.learner.plant.state_dim
    rolled = Rollouts(problem, lambda t, x, xr: (-x[:, :1], x[:, :0].new_zeros(x.shape[0], 1)), 1, compile=True)
    got = rolled.to(0.4)[0]
    assert rolled.loop() == "eager" and not got["status"].diverged and got["e"].shape[-1] == n
