"""``mwmr-torch sweep SWEEP.yaml``: many configurations, batched where they can be.

A sweep file::

    name: slip_gain            # folder name of the sweep
    base: paper_rho_pos.yaml   # the base config (relative to the sweep file)
    set: {duration: 20.0}      # overrides for every member (optional)
    grid:                      # cartesian product over these keys (optional)
      plant.slip: [-0.1, 0.0, 0.1]
      critic.eta_c: [2.0, 6.37]
    zip:                       # lists walked together, crossed with the grid (optional)
      actor.eta_a1: [1.2, 7.8]
      critic.nu: [0.002, 1.0]
    seeds: [0, 1]              # crossed with the rest (optional)
    plot: {x: plant.slip, metric: error_band_abs_max}   # the figure (optional)

Members that differ only in per-member keys (:func:`mwmr_torch.engine.problem.per_member_keys`:
initial state and weights, discount, and what the components declare: slip, gains, probing scale) and share a seed
run as one batched simulation (the seed draws what a batch shares: random centres and features, extrapolation
points); the others run one group after another. Every member takes its own steps
(``solver.step_size: per_member``, the default), so a batch gives each member what it gives
alone. A member that diverges is frozen at its last good state while the rest of its batch
goes on; with ``solver.step_size: shared``, a batch whose shared step underflows is rerun
member by member, so every member gets its own status. Each member gets a run folder under ``OUT/<name>-<time>/`` (config, summary,
trajectory, TensorBoard), and the sweep writes ``sweep.csv``, ``sweep.md`` and, with
``plot``, ``sweep.png``.
"""
from __future__ import annotations

import copy
import csv
import itertools
import re
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ..core.atomic import atomic_write
from ..core.config import ConfigError, dump, load, parse_yaml
from ..engine.problem import IGNORED_FOR_BATCH, build, per_member_keys
from ..engine.simulation import log_times
from ..engine.simulation import simulate as simulate_batch
from ..io.recorder import Recorder, summarize
from ..io.rundir import new_run_dir, write_json
from ..io.tblog import RunLogger, close_run, final_metrics, histogram_every, log_sample, open_run
from ..solvers import Status
from .train import resample_points

SWEEP_KEYS = {"name", "base", "set", "grid", "zip", "seeds", "plot"}
METRICS = ("status", "error_band_abs_max", "weight_gap_relative", "critic_drift", "cost", "nfev", "wall_seconds")


def load_sweep(path: str | Path) -> tuple[dict, list[tuple[dict, dict]]]:
    """Read a sweep file and expand it into members.

    Args:
        path: the sweep YAML file.

    Returns:
        (the sweep spec, ``[(swept values, resolved config), ...]``).

    Raises:
        ConfigError: a malformed sweep file or an invalid member config (naming the key).
    """
    path = Path(path)
    spec = read_spec(path, "sweep file", "sweep", "sweep", SWEEP_KEYS)
    if "base" not in spec:
        raise ConfigError("sweep.base", "the base config is required")
    base = (path.parent / str(spec["base"])).resolve()
    if not base.is_file():
        raise ConfigError("sweep.base", f"base config not found: {base}")
    fixed = spec.get("set") or {}
    grid = spec.get("grid") or {}
    zipped = spec.get("zip") or {}
    for key, val in (("set", fixed), ("grid", grid), ("zip", zipped)):
        if not isinstance(val, dict):
            raise ConfigError(f"sweep.{key}", "must be a mapping of config keys")
    for key, values in {**grid, **zipped}.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"sweep.{key}", "must be a non-empty list of values")
    lengths = {len(v) for v in zipped.values()}
    if len(lengths) > 1:
        raise ConfigError("sweep.zip", f"zipped lists must have equal lengths, got {sorted(lengths)}")
    seeds = spec.get("seeds")
    if seeds is not None and (not isinstance(seeds, list) or not all(isinstance(s, int) for s in seeds)):
        raise ConfigError("sweep.seeds", "must be a list of integers")
    grid_items = list(itertools.product(*grid.values())) if grid else [()]
    zip_items = list(zip(*zipped.values())) if zipped else [()]
    members = []
    for g in grid_items:
        for z in zip_items:
            for seed in (seeds or [None]):
                swept = dict(zip(grid, g)) | dict(zip(zipped, z))
                if seed is not None:
                    swept["seed"] = seed
                sets = [f"{k}={_yaml(v)}" for k, v in {**fixed, **swept}.items()]
                try:
                    cfg = load(base, sets)
                except ConfigError as exc:
                    raise ConfigError(exc.key, f"{exc} (sweep member {swept})") from None
                members.append((swept, cfg))
    spec = dict(spec, name=str(spec.get("name") or path.stem))
    return spec, members


def read_spec(path: Path, what: str, prefix: str, noun: str, keys: set) -> dict:
    """A sweep file's or a bench suite's mapping, each problem one line: missing, not YAML,
    not a mapping, or an unknown top-level key (``prefix.key``).

    Args:
        path: the YAML file.
        what: what it is, for messages (``sweep file``, ``bench suite``).
        prefix: the key prefix of messages (``sweep``, ``bench``).
        noun: the key's noun in messages (``sweep``, ``suite``).
        keys: the known top-level keys.
    """
    if not path.is_file():
        raise ConfigError("", f"{what} not found: {path}")
    try:
        spec = parse_yaml(path.read_text()) or {}
    except Exception as exc:  # yaml errors
        raise ConfigError("", f"{path} is not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(spec, dict):
        raise ConfigError("", f"{path} must hold a mapping")
    unknown = set(spec) - keys
    if unknown:
        raise ConfigError(f"{prefix}.{sorted(unknown)[0]}", f"unknown {noun} key; known: {', '.join(sorted(keys))}")
    return spec


def safe_name(text: str) -> str:
    """A folder name of shell-safe characters only (letters, digits, ``.``, ``_``, ``-``):
    ``x0[1.0, 1.0]`` becomes ``x0_1.0_1.0``, ``kind"polynomial"`` becomes ``kindpolynomial``.

    Args:
        text: any label.
    """
    text = re.sub(r"[\"']", "", text)
    text = re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_")
    return text[:120] or "member"


def _yaml(v) -> str:
    import json

    return json.dumps(v)


def _structure_key(cfg: dict) -> str:
    c = copy.deepcopy(cfg)
    for path in per_member_keys(cfg) + IGNORED_FOR_BATCH:
        node = c
        for p in path[:-1]:
            node = node[p]
        node[path[-1]] = None
    return dump(c)


def simulate(cfgs: list[dict]) -> tuple:
    """Integrate a batch of compatible configs together, through the engine
    (:func:`mwmr_torch.engine.simulation.simulate`): a member that diverges is frozen at its last good
    sample while the rest of its batch goes on. With per-member step sizes
    (``solver.step_size``, the default) every member runs through the logging times without
    waiting for the others and a member whose step underflows stops alone; with a shared
    step an underflow ends every member still running (``run_group`` then reruns them one by
    one).

    Args:
        cfgs: configs that differ only in per-member keys.

    Returns:
        (problem, recorder arrays, per-member ``[(status, reason, n_samples, t_diverged)]``
        with a :class:`~mwmr_torch.solvers.Status`, solver stats (with ``member_nfev``, each
        member's evaluations, when stepped per member), wall seconds).
    """
    problem = build(cfgs)
    L, solver, cfg = problem.learner, problem.solver, cfgs[0]
    times = list(log_times(cfg["duration"], cfg["logging"]["every"], [cfg["probing"]["until"]]))
    recorder = Recorder(optimum=problem.optimum)
    t0 = time.perf_counter()

    def on_sample(i, t, y, alive):
        recorder.add(t, L, y)
        return resample_points(L, i + 1)

    with torch.no_grad():
        state = solver.init(L, 0.0, problem.y0)
        recorder.add(0.0, L, state.y)
        out = simulate_batch(L, solver, state, times, on_sample, lead=L.slices["xr"].stop,
                             blowup=cfg["solver"]["blowup"],
                             changes_rhs=L.extrapolation is not None and L.extrapolation.resample)
    fate = [(st, why, 1 + n, td) for st, why, n, td in zip(out.status, out.reason, out.samples, out.t_diverged)]
    stats = out.state.stats.as_dict()
    if out.state.member_nfev is not None:
        stats["member_nfev"] = out.state.member_nfev.tolist()
    return problem, recorder.arrays(), fate, stats, time.perf_counter() - t0


def _write_member(parent: Path, index: int, swept: dict, cfg: dict, problem, arrays, fate, stats, wall,
                  member: int, batch: int, score=None, label: str | None = None) -> dict:
    status, reason, n, t_diverged = fate
    status = status.label
    if label is None:
        label = safe_name("-".join(f"{k.split('.')[-1]}{_yaml(v)}" for k, v in swept.items()))
    run_dir = new_run_dir(parent, f"{index:03d}-{label}" if label else f"{index:03d}")
    (run_dir / "config.yaml").write_text(dump(cfg))
    arrays = {k: v[:n] for k, v in arrays.items()}
    summary = summarize(problem, arrays, status, reason, stats, wall, member=member)
    summary.update({"t_diverged": t_diverged, "batch_size": batch, "swept": swept})
    member_arrays = {k: (v if k == "t" else v[:, member:member + 1]) for k, v in arrays.items()}
    atomic_write(run_dir / "trajectory.npz", lambda fh: np.savez_compressed(fh, **member_arrays))
    logger = RunLogger(run_dir)
    tracking = problem.learner.task.reference_dim > 0
    open_run(logger, cfg, problem.learner.task.error_dim, tracking, problem.optimum is not None)
    every = histogram_every(len(arrays["t"]))
    for k, t in enumerate(arrays["t"]):
        log_sample(logger, t, {key: v[k] for key, v in member_arrays.items()}, tracking, histograms=k % every == 0)
    # score(run_dir, summary, arrays) → extra final metrics (the bench's scores)
    extra = score(run_dir, summary, member_arrays) if score is not None else {}
    # one row per member in the HPARAMS tab of `tensorboard --logdir SWEEP_DIR`
    logger.hparams(cfg, final_metrics(summary) | {k: v for k, v in extra.items() if isinstance(v, (int, float))})
    close_run(logger, summary, int(round(summary["t_final"] * 1000)))
    logger.close()
    write_json(run_dir / "summary.json", summary)
    band = summary.get("error_band") or {}
    return {**swept, "status": status, "error_band_abs_max": band.get("abs_max"),
            "weight_gap_relative": summary["weight_gap_relative"],
            "critic_drift": (summary.get("weight_drift") or {}).get("critic"), "cost": summary["cost"],
            "nfev": stats["nfev"], "wall_seconds": wall, "batch_size": batch, "run": run_dir.name, **extra}


def run_group(cfgs: list[dict]) -> tuple[list[tuple], bool]:
    """One job: simulate a group of compatible members (as one batch); when its shared step
    underflows (``solver.step_size: shared``), rerun its members one by one. Returns plain data only, so the job can run
    in another process or on another machine.

    Args:
        cfgs: the group's configs.

    Returns:
        (per member ``(arrays, fate, stats, wall, index in arrays, batch size)``, whether the
        members were rerun one by one).
    """
    _, arrays, fate, stats, wall = simulate(cfgs)
    shared = cfgs[0]["solver"].get("step_size") == "shared"  # per member, an underflow stops one member only
    underflow = shared and any(f[0] == Status.STEP_UNDERFLOW for f in fate)
    if underflow and len(cfgs) > 1:
        out = []
        for c in cfgs:
            _, a1, f1, s1, w1 = simulate([c])
            out.append((a1, f1[0], s1, w1, 0, 1))
        return out, True
    return [(arrays, fate[b], _member_stats(stats, b), wall, b, len(cfgs)) for b in range(len(cfgs))], False


def _member_stats(stats: dict, b: int) -> dict:
    """Member b's counters: its own evaluations when it stepped alone, the batch's besides."""
    per = stats.get("member_nfev")
    out = {k: v for k, v in stats.items() if k != "member_nfev"}
    if per is not None:
        out["batch_nfev"], out["nfev"] = out["nfev"], per[b]
    return out


def _local_jobs(groups: list[list[dict]], log):
    for g, cfgs in enumerate(groups):
        log(f"group {g + 1}/{len(groups)}: {len(cfgs)} member(s)")
        yield g, run_group(cfgs)


def _ray_jobs(groups: list[list[dict]], log, address: str | None):
    try:
        import ray
    except ImportError:
        raise ConfigError("", "--backend ray needs Ray: pip install 'mwmr-torch[ray]'") from None
    _check_reachable(address)
    started = not ray.is_initialized()
    if started:
        try:
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ConfigError("", f"cannot reach the Ray cluster at {address!r}: {exc}") from None
    try:
        job = ray.remote(run_group)
        pending = {job.remote(cfgs): g for g, cfgs in enumerate(groups)}
        log(f"{len(groups)} job(s) sent to Ray ({ray.cluster_resources().get('CPU', 0):g} CPUs)")
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            g = pending.pop(done[0])
            try:
                result = ray.get(done[0])
            except ray.exceptions.RayTaskError as exc:  # report the job's own error, not Ray's wrapper
                cause = getattr(exc, "cause", None)
                raise (cause if isinstance(cause, Exception) else exc) from None
            log(f"group {g + 1}/{len(groups)} done: {len(groups[g])} member(s)")
            yield g, result
    finally:
        if started:
            ray.shutdown()


def _check_reachable(address: str | None, timeout: float = 5.0) -> None:
    """Fail fast on a ``host:port`` nobody listens on (Ray itself retries for minutes)."""
    if not address or address == "auto" or "://" in address:
        return
    import socket

    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout):
            pass
    except (OSError, ValueError) as exc:
        raise ConfigError("", f"cannot reach the Ray cluster at {address!r}: {exc}") from None


BACKENDS = ("local", "ray")


def sweep(path: str | Path, out_dir: str | Path = "runs", batch: bool = True, log=print,
          backend: str = "local", address: str | None = None, progress: bool | None = None) -> Path:
    """Run a sweep file; returns the sweep folder.

    Each group of compatible members is one job: run here one after another (``local``) or
    sent to a Ray cluster (``ray``; a local Ray instance unless ``address`` is given). Run
    folders and tables are written here, from the jobs' results.

    Args:
        path: the sweep YAML file.
        out_dir: parent of the sweep folder.
        batch: run compatible members as one batch (False: one by one, for comparison).
        log: where progress lines go.
        backend: ``"local"`` or ``"ray"``.
        address: Ray cluster address (``ray`` backend; None starts a local instance).
        progress: a progress bar over the members as they are written (None: only on a terminal).
    """
    if backend not in BACKENDS:
        raise ConfigError("", f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    spec, members = load_sweep(path)
    groups: dict = {}
    for i, (_, cfg) in enumerate(members):
        # the seed draws what a batch shares (random centres and features, extrapolation points): one seed a batch
        groups.setdefault((_structure_key(cfg), cfg["seed"]) if batch else str(i), []).append(i)
    index = list(groups.values())
    group_cfgs = [[members[i][1] for i in idx] for idx in index]
    problems = [build(cfgs) for cfgs in group_cfgs]  # any config error surfaces here, before a job starts
    if any(p.trainer is not None for p in problems):
        raise ConfigError("basis.train.lr", "sweeps keep the hidden layers fixed; train such members with mwmr-torch train")
    jobs = _local_jobs(group_cfgs, log) if backend == "local" else _ray_jobs(group_cfgs, log, address)
    sweep_dir = None
    rows = [None] * len(members)
    bar = tqdm(total=len(members), unit="member", desc=spec["name"], disable=progress is False if progress is not None else None)
    for g, (results, reran) in jobs:
        sweep_dir = sweep_dir or new_run_dir(out_dir, spec["name"])  # after the jobs could start
        if reran:
            log(f"  group {g + 1}: the batch's shared step underflowed; its members were rerun one by one")
        for (arrays, fate, stats, wall, b, size), i in zip(results, index[g]):
            p = problems[g] if not reran else build([members[i][1]])  # the layout and basis of the summaries
            rows[i] = _write_member(sweep_dir, i, members[i][0], members[i][1], p, arrays, fate, stats, wall, b, size)
            bar.update(1)
            bar.set_postfix_str(f"{rows[i]['status']} {rows[i]['run']}", refresh=False)
    bar.close()
    _tables(sweep_dir, rows)
    if spec.get("plot"):
        _plot(sweep_dir, rows, spec["plot"])
    return sweep_dir


def _fmt(v):
    return "–" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))


def _tables(sweep_dir: Path, rows: list[dict]) -> None:
    keys = list(rows[0])
    with open(sweep_dir / "sweep.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(_fmt(r[k]) for k in keys) + " |" for r in rows]
    (sweep_dir / "sweep.md").write_text("\n".join(lines) + "\n")


def _plot(sweep_dir: Path, rows: list[dict], plot: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x, metric = plot.get("x"), plot.get("metric", "error_band_abs_max")
    if x not in rows[0] or metric not in rows[0]:
        raise ConfigError("sweep.plot", f"x must be a swept key and metric one of {', '.join(METRICS)}")
    others = [k for k in rows[0] if k not in (x, *METRICS, "batch_size", "run")]
    series: dict[tuple, list] = {}
    for r in rows:
        series.setdefault(tuple(r[k] for k in others), []).append((r[x], r[metric]))
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    for label, pts in series.items():
        pts = sorted((a, b if b is not None else np.nan) for a, b in pts)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=", ".join(f"{k}={v}" for k, v in zip(others, label)) or None)
    ax.set(xlabel=x, ylabel=metric, yscale="log" if metric != "status" else "linear")
    if others:
        ax.legend(fontsize=7)
    fig.savefig(sweep_dir / "sweep.png", dpi=110)
    plt.close(fig)
