"""``mwmr-torch bench SUITE.yaml``: which basis learns the optimal controller on which problem.

A suite names problems and bases; every cell (problem × basis × seed) is that problem's config
with the basis entry's overrides applied, run through the sweep machinery (cells that differ
only in per-member keys run as one batch; ``--backend ray`` sends the batches to Ray) and
scored against the problem's known optimum (:mod:`mwmr_torch.optimal.known`) or, where it
has none, its computed one (J*_T(x0) over the run's duration, :mod:`mwmr_torch.apps.optimum`)::

    name: bases
    problems:            # name: a config file (relative to the suite) or {config, set, region}
      vl2010: ../vl2010_nonlinear_extrapolation.yaml
      oscillator: {config: ../oscillator.yaml, set: {duration: 20.0}, region: 1.0}
    bases:               # name: overrides for every problem (the basis section replaced whole)
      quad: {basis: {kind: polynomial, degrees: [2]}}
      rbf9: {basis: {kind: rbf, centres: {grid: 3, box: 1.0}}, critic: {W0: {P: 1.0}}}
      mlp8: {basis: {kind: mlp, size: 8}, seeds: [0, 1, 2, 3, 4]}   # a basis' own seeds
    seeds: [0]           # optional
    set: {}              # optional, applied to every cell last
    budget: 300          # optional: wall seconds a batch of cells may take (local backend)

Overrides are applied in the order problem ``set``, basis entry, suite ``set``, seed; a
basis entry's ``basis`` replaces the problem's whole basis section, its other keys merge.

Scores of a cell (``bench.csv``, ``bench.md``, ``bench.json``, one row per cell; the HPARAMS
tab of ``tensorboard --logdir BENCH_DIR`` one row per cell, as ``bench/…``):

* ``cost_ratio``: the frozen final actor's cost from x0 / V*(x0) (``evaluate``'s rule for
  the horizon), or, with no known V*, its cost over the run's duration T / the computed J*_T(x0)
  (a Mecanum tracking cell's evaluation.json also holds the LQR's, ``lqr_ratio``);
* ``value_error`` (known V* only): rms |V̂ − V*| / rms V* over the problem's region (``region``: half-widths
  of a box, default ‖x0‖∞; a 41×41 grid in two dimensions, 4,096 seeded uniform points
  otherwise) with the final Ŵc — or, for a basis whose approximation is local (StaF,
  ``local = True``), along the learning trajectory with Ŵc(t) at x(t) after the first tenth
  of the run (the start's weights are not the basis' doing; ``value_error_on`` says which);
* ``online_cost_ratio``: the learning run's own ∫U dt (probing included) / V*(x0) (or J*_T(x0));
* ``bellman_error``: rms δ over the last third of the run;
* ``start_cost_ratio``: the frozen *initial* actor's cost by the same rule (inf where it
  diverges): a basis whose start already diverges failed at its start, not at learning —
  ``W0: {fit: lqr}`` gives every basis the LQR's start (:func:`~mwmr_torch.engine.starts.fitted_start`);
* ``terms``, ``wall_seconds`` (the batch's, for a batched cell), ``nfev``, ``status``, ``run_dir``.

Every cell is built before any runs (:func:`check_cells`): a cell whose basis does not fit its
problem's dimension is a row (``invalid``) saying why; a cell wrong in any other way (a key the
schema refuses, a bad value, a basis entry that builds on no problem) refuses the suite, one
line naming the cell and the key, exit 2, nothing made. Over several seeds,
``bench_summary.csv`` has one row per (problem, basis) — ``seeds, completed,
cost_ratio_median, cost_ratio_min, cost_ratio_max, value_error_median,
start_cost_ratio_median`` — and bench.md ranks each problem's bases by the median, marking a
**tie** where a basis' [min, max] overlaps the one above it. bench.png labels every cell: its
mean ratio, or what its seeds did (diverged, timeout; n/a where the basis does not fit).

A cell that diverges is a row with its status. With ``budget``, each batch runs in a process of
its own (local backend) and one that is still running after ``budget`` wall seconds is stopped:
its cells are rows with status ``timeout`` (an adaptive step that crawls towards a blow-up
never reaches ``solver.blowup``; this is what ends it); one that after a quarter of its budget
would need more than four budgets at its rate so far is stopped then, its row saying so. Ray
jobs are not budgeted. A completed cell with cost_ratio < 0.999 would mean a wrong evaluator or
a wrong V*; ``bench.md`` flags any.
"""
from __future__ import annotations

import csv
import math
import time
from functools import partial
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ..core.config import DEFAULTS, ConfigError, load, override_text
from ..core.values import DTYPE, vector
from ..engine.problem import batch_key, build
from ..io.rundir import versions, write_json
from ..optimal.known import region_points
from .budgeted import Stopped, budgeted_jobs
from .evaluate import computed_scores_of, lqr_scores, optimal_scores_of
from .jobs import Backend, ClusterLost, check_backend, done, jobs_of, local_jobs, make_folder, record, reopen
from .precompile import compile_beside
from .sweep import read_spec, safe_name
from .train import Interrupted

SUITE_KEYS = {"name", "problems", "bases", "seeds", "set", "budget"}
PROBLEM_KEYS = {"config", "set", "region"}
COLUMNS = ("problem", "basis", "seed", "status", "reason", "terms", "cost_ratio", "start_cost_ratio", "value_error",
           "value_error_on", "online_cost_ratio", "bellman_error", "wall_seconds", "loop", "nfev", "batch_size", "run_dir")
#: a completed cell below this ratio means the evaluator (or V*) is wrong
FLOOR = 0.999


def _mapping(value, key: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(key, "must be a mapping")
    return value


def _sets(overrides: dict, defaults=DEFAULTS, prefix: str = "") -> list[str]:
    """``key=value`` strings from a nested mapping: nested mappings merge key by key where
    the schema has a section there; anything else (a whole ``basis`` section, W0: {P: …}) is one
    value."""
    out = []
    for k, v in overrides.items():
        key = f"{prefix}{k}"
        sub = defaults.get(k) if isinstance(defaults, dict) else None
        if isinstance(v, dict) and isinstance(sub, dict) and key != "basis":
            out += _sets(v, sub, key + ".")
        else:
            out.append(f"{key}={override_text(v)}")
    return out


def _seeds(seeds, key: str) -> list:
    if not isinstance(seeds, list) or not seeds or not all(
            s is None or (isinstance(s, int) and not isinstance(s, bool)) for s in seeds):
        raise ConfigError(key, "must be a non-empty list of integers")
    return seeds


def load_suite(path: str | Path) -> tuple[dict, list[dict]]:
    """Read a bench suite and expand it into cells.

    Args:
        path: the suite YAML file.

    Returns:
        (the suite spec, ``[{problem, basis, seed, cfg, region, error}, ...]`` in problem, basis,
        seed order; a cell whose config is invalid — a basis that does not fit a problem's
        dimension, say — has ``cfg`` None and the message in ``error``).

    Raises:
        ConfigError: a malformed suite.
    """
    path = Path(path)
    spec = read_spec(path, "bench suite", "bench", "suite", SUITE_KEYS)
    problems, bases = _mapping(spec.get("problems"), "bench.problems"), _mapping(spec.get("bases"), "bench.bases")
    if not problems or not bases:
        raise ConfigError("bench.problems" if not problems else "bench.bases", "needs at least one entry")
    seeds = _seeds(spec.get("seeds") or [None], "bench.seeds")
    every = _sets(_mapping(spec.get("set"), "bench.set"))
    cells = []
    for pname, entry in problems.items():
        entry = {"config": entry} if isinstance(entry, str) else entry
        if not isinstance(entry, dict) or "config" not in entry or set(entry) - PROBLEM_KEYS:
            raise ConfigError(f"bench.problems.{pname}", "must be a config file or {config: FILE, set: {…}, region: b}")
        file = (path.parent / str(entry["config"])).resolve()
        if not file.is_file():
            raise ConfigError(f"bench.problems.{pname}", f"config not found: {file}")
        pset = _sets(_mapping(entry.get("set"), f"bench.problems.{pname}.set"))
        for bname, over in bases.items():
            if not isinstance(over, dict) or "basis" not in over or not isinstance(over["basis"], dict):
                raise ConfigError(f"bench.bases.{bname}", "must be a mapping with at least a basis section")
            over = dict(over)
            mine = _seeds(over.pop("seeds", seeds), f"bench.bases.{bname}.seeds")
            for seed in mine:
                sets = pset + _sets(over) + every + ([f"seed={seed}"] if seed is not None else [])
                cell = {"problem": pname, "basis": bname, "seed": seed, "cfg": None, "region": None, "error": None}
                try:
                    cfg = load(file, sets)
                except ConfigError as exc:
                    cells.append(dict(cell, error=str(exc)))
                    continue
                cfg["plugin_path"] = list(dict.fromkeys(cfg["plugin_path"] + [str(path.parent.resolve())]))
                cfg["name"] = safe_name(f"{pname}-{bname}")
                region = entry.get("region")
                if region is None:
                    x0 = cfg["plant"]["x0"]
                    region = max(abs(float(v)) for v in x0) if x0 else 1.0
                cells.append(dict(cell, seed=cfg["seed"], cfg=cfg, region=region))
    return dict(spec, name=str(spec.get("name") or path.stem)), cells


def evaluation_points(n: int, region, seed: int = 0) -> torch.Tensor:
    """The fixed evaluation set of a problem's region (:func:`~mwmr_torch.optimal.known.region_points`:
    a 41×41 grid for n = 2, 61 points for n = 1, else 4,096 seeded uniform points), ``(M, n)``.

    Args:
        n: the state dimension.
        region: the box half-widths (a number or n of them).
        seed: the draw's seed (n > 2).
    """
    b = vector(region, n, "bench.problems.region")
    if not bool((b > 0).all()):
        raise ConfigError("bench.problems.region", "half-widths must be positive")
    return region_points(n, b, seed)


def _rms(v) -> float:
    v = np.asarray(v, dtype=np.float64)
    return float(np.sqrt(np.mean(v * v))) if v.size else float("nan")


def policy_evaluations(problem, Was: list, duration: float) -> list[dict]:
    """Each frozen actor's evaluation against the optimum (the known V*, else the computed
    J*_T), their rollouts as one batch (:func:`~mwmr_torch.apps.evaluate.optimal_scores_of`).

    Args:
        problem: the cell's built problem.
        Was: actor weights, each ``(N,)``.
        duration: the cell's duration (s).
    """
    scores = optimal_scores_of if problem.optimum is not None else computed_scores_of
    return scores(problem, Was, duration)


def start_ratio(ev: dict) -> float:
    """The start's cost / the optimum by the rule ``cost_ratio`` uses, from its evaluation (inf
    where that start's own rollout diverges): a failed start told from a failed basis.

    Args:
        ev: the start actor's evaluation (:func:`policy_evaluations`).
    """
    return ev["ratio"] if ev["learned"]["status"] == "completed" else math.inf


def score_cell(cell: dict, run_dir: Path, summary: dict, arrays: dict) -> dict:
    """Score one finished cell (see the module) and write its ``evaluation.json``. The start
    Ŵa(0) and the learned Ŵa are rolled out together (one batch, each row its own steps).

    Args:
        cell: the cell (its config and region).
        run_dir: its run folder.
        summary: its summary.
        arrays: its recorded samples (time first, one member).
    """
    cfg = cell["cfg"]
    problem = build([cfg])
    L = problem.learner
    t, delta = arrays["t"], arrays["delta"][:, 0]
    late = t >= t[-1] * 2 / 3 - 1e-9
    duration = float(cfg["duration"])
    Was = [L.actor.W[0].detach()]
    if summary["status"] == "completed":
        Was.append(torch.as_tensor(summary["actor_weights"], dtype=problem.y0.dtype))
    start, *learned = policy_evaluations(problem, Was, duration)
    out = {"terms": L.basis.size, "cost_ratio": None, "value_error": None, "value_error_on": None,
           "online_cost_ratio": None, "bellman_error": _rms(delta[late]), "start_cost_ratio": start_ratio(start)}
    if not learned:
        return out
    ev = learned[0]
    Wc = torch.as_tensor(summary["critic_weights"], dtype=problem.y0.dtype)
    if problem.optimum is not None:
        V0 = ev["optimal"]["cost"]
        out["cost_ratio"] = ev["ratio"]
        out["online_cost_ratio"] = summary["cost"] / V0 if V0 > 0 else None
        with torch.no_grad():
            if getattr(L.basis, "local", False):  # after the first tenth: the start's weights are not the basis' fault
                after = t >= t[-1] / 10 - 1e-9
                x = torch.as_tensor(arrays["x"][after, 0], dtype=DTYPE)
                out["value_error"] = _rms(arrays["value_error"][after, 0]) / _rms(problem.optimum.value(x).numpy())
                out["value_error_on"] = "trajectory"
            else:
                xs = evaluation_points(L.plant.state_dim, cell["region"], cfg["seed"]).to(problem.y0)
                V_hat = L.basis(L.task.z(xs, xs[:, :0])) @ Wc
                V = problem.optimum.value(xs)
                out["value_error"] = _rms((V_hat - V).cpu().numpy()) / _rms(V.cpu().numpy())
                out["value_error_on"] = "region"
    else:  # no known V*: the computed optimum over the run's duration
        J = ev["optimal"]["cost"]
        out["cost_ratio"] = ev["ratio"]
        out["online_cost_ratio"] = summary["cost"] / J if J > 0 else None
        if cfg["plant"]["kind"] == "mecanum3" and cfg["task"]["kind"] == "tracking":
            ev["lqr"] = lqr_scores(problem, duration)
            ev["lqr_ratio"] = ev["learned"]["cost"] / ev["lqr"]["cost"]
    write_json(run_dir / "evaluation.json", {"run": run_dir.name, **ev})
    return out


def check_cells(cells: list[dict]) -> None:
    """Build every cell before any runs. A cell whose basis does not fit its problem (the basis
    entry builds on another problem, and the problem with another basis) becomes a row saying
    why (``error``); any other wrong cell refuses the whole suite.

    Args:
        cells: :func:`load_suite`'s cells (their ``error`` is set here).

    Raises:
        ConfigError: a cell whose config is wrong in itself (a key the schema refuses, a
            trained hidden layer), or a basis entry that fits no problem, or a problem that
            builds with no basis; one line naming the cell and the key.
    """
    for c in cells:
        where = f"bench cell {c['problem']} × {c['basis']}"
        if c["cfg"] is None:  # the schema refused it: sizes play no part there
            raise ConfigError("", f"{where}: {c['error']}")
        try:
            if build([c["cfg"]]).trainer is not None:
                raise ConfigError("basis.train.lr", "benches keep the hidden layers fixed")
        except ConfigError as exc:
            if exc.key == "basis.train.lr":
                raise ConfigError("", f"{where}: {exc}") from None
            c["error"] = str(exc)
    for axis in ("basis", "problem"):
        for name in dict.fromkeys(c[axis] for c in cells):
            mine = [c for c in cells if c[axis] == name]
            if all(c["error"] is not None for c in mine):
                what = (f"the basis entry {name!r} builds on no problem" if axis == "basis"
                        else f"the problem {name!r} builds with no basis")
                raise ConfigError("", f"{what}: {mine[0]['error']}")


def bench(path: str | Path, out_dir: str | Path = "runs", log=print, backend: str = "local",
          address: str | None = None, progress: bool | None = None) -> Path:
    """Run a bench suite; returns its folder ``OUT/<name>-<time>/``.

    The folder, its ``plan.json`` and every valid cell's run folder are made before the first
    batch runs; batches checkpoint and log live as a sweep's do (:mod:`mwmr_torch.apps.jobs`),
    and :func:`resume` finishes an interrupted bench.

    Args:
        path: the suite YAML file.
        out_dir: parent of the bench folder.
        log: where progress lines go.
        backend: ``"local"`` or ``"ray"``.
        address: Ray cluster address (``ray`` backend; None starts a local instance).
        progress: a progress bar over the cells (None: only on a terminal).

    Raises:
        ConfigError: a malformed suite, before anything runs.
    """
    check_backend(backend)
    spec, cells = load_suite(path)
    check_cells(cells)
    for c in cells:
        if c["error"] is not None:
            log(f"cell {c['problem']} × {c['basis']}: invalid: {c['error']}")
    valid = [c for c in cells if c["error"] is None]
    _check_budget(spec.get("budget"))
    beside = set()  # cells that said auto: their structures compile beside the bench (_run)
    if backend == "local":  # no compile per cell; a cell that said cached compiles nothing anywhere
        for i, c in enumerate(valid):
            if c["cfg"]["solver"]["compile"] == "auto":
                c["cfg"]["solver"]["compile"] = "cached"
                beside.add(i)
    groups: dict = {}
    for i, c in enumerate(valid):
        # one seed a batch: the seed draws what a batch shares (random centres, features, points)
        groups.setdefault((batch_key(c["cfg"]), c["seed"]), []).append(i)
    members = [{"label": safe_name(f"{c['problem']}-{c['basis']}-seed{c['seed']}"), "cfg": c["cfg"], "swept": {},
                "cell": {k: c[k] for k in ("problem", "basis", "seed", "region")}, "beside": i in beside}
               for i, c in enumerate(valid)]
    invalid = [{k: c[k] for k in ("problem", "basis", "seed", "error")} for c in cells if c["error"] is not None]
    log(f"{len(valid)} cell(s) in {len(groups)} batch(es)" + (f", {len(invalid)} invalid" if invalid else ""))
    with Backend(backend, address) as run:  # Ray reached before the folder is made
        folder, plan = make_folder(out_dir, spec["name"], "bench", path, members, list(groups.values()),
                                   dict(spec, invalid=invalid))
        return _run(folder, plan, [c["cfg"] for c in valid], run, log, progress)


def resume(bench_dir: str | Path, log=print, backend: str = "local", address: str | None = None,
           progress: bool | None = None) -> Path:
    """Finish an interrupted (or killed) bench in its folder: finished batches are kept, an
    interrupted one continues from its checkpoint, the rest run.

    Args:
        bench_dir: the bench folder.
        log: where progress lines go.
        backend: ``"local"`` or ``"ray"``.
        address: Ray cluster address.
        progress: a progress bar over the cells (None: only on a terminal).

    Raises:
        ResumeError: not a bench folder, complete, or damaged (one line; nothing changed).
    """
    folder, plan, cfgs = reopen(bench_dir, "bench")
    with Backend(backend, address) as run:
        return _run(folder, plan, cfgs, run, log, progress)


def _check_budget(budget) -> None:
    if budget is not None and not (isinstance(budget, (int, float)) and not isinstance(budget, bool) and budget > 0):
        raise ConfigError("bench.budget", f"must be a positive number of seconds, got {budget!r}")


def _scores(cells: list[dict], b: int, run_dir, summary: dict, arrays: dict) -> dict:
    """A batch's scorer (picklable: it runs where the batch runs): member b's scores, as ``bench/…``."""
    return {f"bench/{k}": v for k, v in score_cell(cells[b], Path(run_dir), summary, arrays).items()}


def _run(folder: Path, plan: dict, cfgs: list[dict], run, log, progress) -> Path:
    """Run the folder's unfinished batches, then its tables (after an interruption: the cells
    finished so far)."""
    spec, groups, members = plan["spec"], plan["groups"], plan["members"]
    if run is local_jobs:  # the last cells' structures first: those this bench reaches last may find theirs compiled
        compile_beside([c for m, c in reversed(list(zip(members, cfgs))) if m.get("beside")], log, scoring=True)
    budget = spec.get("budget")
    if budget is not None and run is local_jobs:
        def run(jobs, log):
            return budgeted_jobs(jobs, log, float(budget))
    cells = [dict(m["cell"], cfg=cfg) for m, cfg in zip(members, cfgs)]
    jobs = jobs_of(folder, plan, cfgs, lambda g: partial(_scores, [cells[i] for i in groups[g]]))
    timed, keys = _timings(), [_timing_key(job) for job in jobs]
    for job, key in zip(jobs, keys):
        job["expected_seconds"] = timed.get(key)
    rows = [None] * len(members)
    seconds: dict = {}
    t0 = time.perf_counter()
    bar = tqdm(total=len(members), unit="cell", desc=spec["name"], disable=progress is False if progress is not None else None)
    try:
        for g, job in run(jobs, log):
            if isinstance(job, (str, Stopped)):  # stopped (its budget), or the batch's process failed: final rows
                stopped = isinstance(job, Stopped)
                results = [{"status": "timeout" if stopped else "error", "reason": f"its batch {job.why}" if stopped else job,
                            "wall_seconds": job.seconds if stopped else None, "batch_size": len(groups[g])}
                           for _ in groups[g]]
                record(jobs[g], results)
            else:
                results, _ = job
            seconds[g] = max((r.get("wall_seconds") or 0.0 for r in results), default=0.0)
            for row, i in zip(results, groups[g]):
                c = members[i]["cell"]
                scores = {k[len("bench/"):]: v for k, v in row.items() if k.startswith("bench/")}
                rows[i] = {"problem": c["problem"], "basis": c["basis"], "seed": c["seed"], "status": row["status"],
                           "reason": row.get("reason"), **scores, "wall_seconds": row.get("wall_seconds"),
                           "loop": row.get("loop"), "nfev": row.get("nfev"), "batch_size": row.get("batch_size"),
                           "run_dir": row.get("run")}
                bar.update(1)
                ratio = rows[i].get("cost_ratio")
                bar.set_postfix_str(f"{c['problem']}×{c['basis']} {row['status']}"
                                    + (f" ratio {ratio:.4f}" if isinstance(ratio, float) else ""), refresh=False)
    except (KeyboardInterrupt, Interrupted, ClusterLost) as exc:
        exc.folder = folder  # what to resume
        raise
    finally:
        bar.close()
        _keep_timings({keys[g]: v for g, v in seconds.items()})
        invalid = [dict(r, status="invalid", reason=r["error"]) for r in spec.get("invalid", [])]
        got = [r for r in rows if r is not None]
        if got:
            write_tables(folder, {k: v for k, v in spec.items() if k != "invalid"}, _ordered(got + invalid, spec),
                         time.perf_counter() - t0)
    done(folder, plan)
    return folder


#: the cells' wall seconds of the benches run here, by cell (``$MWMR_TORCH_CACHE``): the next
#: bench takes its longest cells first
TIMINGS = "bench_timings.json"


def _timing_key(job: dict) -> str:
    """A cell's key in :data:`TIMINGS`: its batch key and seed (its values, not its folder)."""
    import hashlib
    import json

    cfg = job["cfgs"][0]
    return hashlib.sha256(json.dumps([batch_key(cfg), cfg.get("seed"), len(job["cfgs"])], sort_keys=True,
                                     default=str).encode()).hexdigest()[:20]


def _timings() -> dict:
    """The cells' wall seconds that earlier benches here kept (none where unreadable)."""
    import json

    from ..solvers.compiled.cache import cache_root

    try:
        got = json.loads((cache_root() / TIMINGS).read_text())
        return {k: float(v) for k, v in got.items()} if isinstance(got, dict) else {}
    except (OSError, ValueError, TypeError):
        return {}


def _keep_timings(new: dict) -> None:
    """Add this bench's cells' wall seconds to :data:`TIMINGS` (the newest 10,000 kept)."""
    from ..core.errors import WriteError
    from ..solvers.compiled.cache import cache_root

    if not new:
        return
    kept = {k: v for k, v in _timings().items() if k not in new}
    kept.update(new)
    try:
        cache_root().mkdir(parents=True, exist_ok=True)
        write_json(cache_root() / TIMINGS, dict(list(kept.items())[-10_000:]))
    except (OSError, WriteError):  # no cache to write: the next bench takes its cells in their order
        pass


def _ordered(rows: list[dict], spec: dict) -> list[dict]:
    """Rows in the suite's problem, basis, seed order (invalid cells among the others)."""
    p, b = list(spec.get("problems") or {}), list(spec.get("bases") or {})
    return sorted(rows, key=lambda r: (p.index(r["problem"]) if r["problem"] in p else len(p),
                                       b.index(r["basis"]) if r["basis"] in b else len(b), str(r["seed"])))


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return "inf" if math.isinf(v) else f"{v:.6g}"
    return str(v)


def _mean(values) -> float | None:
    vals = [v for v in values if isinstance(v, (int, float)) and v is not None]
    return float(np.mean(vals)) if vals else None


def write_tables(bench_dir: Path, spec: dict, rows: list[dict], wall: float) -> None:
    """``bench.csv``, ``bench.json``, ``bench.md`` and ``bench.png`` (heat map of cost_ratio).

    Args:
        bench_dir: the bench folder.
        spec: the suite.
        rows: one row per cell.
        wall: the bench's wall seconds.
    """
    with open(bench_dir / "bench.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(COLUMNS), extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    write_json(bench_dir / "bench.json", {"suite": spec, "rows": rows, "wall_seconds": wall, "versions": versions()})
    problems = list(dict.fromkeys(r["problem"] for r in rows))
    bases = list(dict.fromkeys(r["basis"] for r in rows))
    grid = {(r["problem"], r["basis"]): [] for r in rows}
    terms = {}
    for r in rows:
        grid[(r["problem"], r["basis"])].append(r.get("cost_ratio") if r["status"] == "completed" else None)
        terms[(r["problem"], r["basis"])] = r.get("terms")
    lines = [f"# bench {spec['name']}", "", f"{len(rows)} cell(s), {wall:.0f} s wall.", "",
             "cost_ratio (mean over seeds; – where no seed completed), terms in brackets:", "",
             "| problem | " + " | ".join(bases) + " |", "|---|" + "---|" * len(bases)]
    for p in problems:
        cells = [(_fmt(_mean(grid.get((p, b), []))) + f" ({terms.get((p, b))})") if (p, b) in grid else "" for b in bases]
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    low = [r for r in rows if r["status"] == "completed" and isinstance(r.get("cost_ratio"), float)
           and r["cost_ratio"] < FLOOR]
    if low:
        lines += ["", f"**Warning**: {len(low)} completed cell(s) have cost_ratio < {FLOOR} — a policy cannot beat V*: "
                      "check the problem's optimum and its cost: " + ", ".join(f"{r['problem']}×{r['basis']}" for r in low)]
    summary = spread(rows)
    with open(bench_dir / "bench_summary.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(SUMMARY_COLUMNS))
        w.writeheader()
        w.writerows(summary)
    lines += ["", "## Ranking", "",
              "Per problem, the bases by their median cost_ratio over seeds, [min, max] beside it; a basis whose range "
              "overlaps the one above it is marked **tie** (the seeds cannot tell them apart).", ""]
    lines += ranking(summary)
    lines += ["", "## Cells", "", "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_fmt(r.get(k)) for k in COLUMNS) + " |" for r in rows]
    (bench_dir / "bench.md").write_text("\n".join(lines) + "\n")
    status = {}
    for r in rows:
        status.setdefault((r["problem"], r["basis"]), []).append(r["status"])
    _heat_map(bench_dir, problems, bases, grid, status)


SUMMARY_COLUMNS = ("problem", "basis", "terms", "seeds", "completed", "cost_ratio_median", "cost_ratio_min",
                   "cost_ratio_max", "value_error_median", "start_cost_ratio_median")


def spread(rows: list[dict]) -> list[dict]:
    """One row per (problem, basis) over its seeds: ``seeds``, ``completed``, the median, min
    and max of cost_ratio over the completed seeds, the medians of value_error and
    start_cost_ratio (None where there is nothing to take them of).

    Args:
        rows: the bench's cell rows.
    """
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["problem"], r["basis"]), []).append(r)

    def med(values):
        values = [v for v in values if isinstance(v, (int, float)) and not math.isnan(v)]
        return float(np.median(values)) if values else None

    out = []
    for (p, b), rs in groups.items():
        done = [r for r in rs if r["status"] == "completed" and isinstance(r.get("cost_ratio"), float)]
        ratios = [r["cost_ratio"] for r in done]
        out.append({"problem": p, "basis": b, "terms": rs[0].get("terms"), "seeds": len(rs), "completed": len(done),
                    "cost_ratio_median": med(ratios), "cost_ratio_min": min(ratios) if ratios else None,
                    "cost_ratio_max": max(ratios) if ratios else None,
                    "value_error_median": med([r.get("value_error") for r in done]),
                    "start_cost_ratio_median": med([r.get("start_cost_ratio") for r in rs])})
    return out


#: ranges closer than this (relative) overlap: below the rollouts' own tolerance (rtol 1e-8 for
#: the known optima's problems, the computed optimum's 1e-3 refinement aside)
TIE_RTOL = 1e-6


def ranking(summary: list[dict]) -> list[str]:
    """bench.md's ranking lines: per problem, the bases with a completed seed by median
    cost_ratio, ties (overlapping [min, max], to ``TIE_RTOL``) marked; then those with none.

    Args:
        summary: :func:`spread`'s rows.
    """
    lines = []
    for p in dict.fromkeys(r["problem"] for r in summary):
        mine = [r for r in summary if r["problem"] == p]
        ranked = sorted((r for r in mine if r["cost_ratio_median"] is not None), key=lambda r: r["cost_ratio_median"])
        lines.append(f"**{p}**: " + (" · ".join(
            f"{i + 1}. {r['basis']} {r['cost_ratio_median']:.6g} [{r['cost_ratio_min']:.6g}, {r['cost_ratio_max']:.6g}] "
            f"({r['completed']}/{r['seeds']} seeds)"
            + (" **tie**" if i and r["cost_ratio_min"] <= ranked[i - 1]["cost_ratio_max"] * (1 + TIE_RTOL) else "")
            for i, r in enumerate(ranked)) or "no basis completed")
            + "".join(f" · {r['basis']}: none of {r['seeds']} completed" for r in mine if r["cost_ratio_median"] is None))
        lines.append("")
    return lines


def _label(statuses: list) -> str:
    """A heat-map cell with no completed seed: what its seeds did."""
    kinds = sorted(set(statuses) - {"completed"})
    return "n/a" if kinds == ["invalid"] else "/".join(kinds) or "–"


def _heat_map(bench_dir: Path, problems: list, bases: list, grid: dict, status: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    M = np.full((len(problems), len(bases)), np.nan)
    for i, p in enumerate(problems):
        for j, b in enumerate(bases):
            m = _mean(grid.get((p, b), []))
            M[i, j] = m if m is not None and math.isfinite(m) else np.nan
    excess = np.log10(np.clip(M - 1, 1e-6, None))  # how far above V*: 1e-6 … 1e+1
    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(bases), 1.2 + 0.6 * len(problems)), constrained_layout=True)
    im = ax.imshow(excess, cmap="viridis_r", vmin=-6, vmax=1, aspect="auto")
    for i in range(len(problems)):
        for j in range(len(bases)):
            text = f"{M[i, j]:.4g}" if not np.isnan(M[i, j]) else _label(status.get((problems[i], bases[j]), ["invalid"]))
            ax.text(j, i, text, ha="center", va="center", fontsize=8,
                    color="white" if np.isnan(excess[i, j]) or excess[i, j] > -2.5 else "black")
    ax.set_xticks(range(len(bases)), bases, rotation=30, ha="right")
    ax.set_yticks(range(len(problems)), problems)
    fig.colorbar(im, ax=ax, label="log10(cost_ratio − 1)")
    ax.set_title("cost ratio: frozen learned actor / optimum")
    fig.savefig(bench_dir / "bench.png", dpi=110)
    plt.close(fig)


__all__ = ["bench", "check_cells", "evaluation_points", "load_suite", "policy_evaluations", "ranking", "resume",
           "score_cell", "spread", "start_ratio", "write_tables"]
