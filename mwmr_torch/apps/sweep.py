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
points); the others run one group after another (with fewer groups than the local worker
processes, the largest split in two, interleaved, until each worker has one: :func:`spread`).
Every member takes its own steps
(``solver.step_size: per_member``, the default), so a batch gives each member what it gives
alone. A member that diverges is frozen at its last good state while the rest of its batch
goes on; with ``solver.step_size: shared``, a batch whose shared step underflows is rerun
member by member, so every member gets its own status. Each member gets a run folder under
``OUT/<name>-<time>/`` (config from the start, TensorBoard events as its batch runs, trajectory
and summary when it ends), and the sweep writes ``sweep.csv``, ``sweep.md`` and, with ``plot``,
``sweep.png``.

Long sweeps survive: each batch checkpoints every ``checkpoint.every`` simulated seconds;
SIGTERM or Ctrl-C stops the sweep with the running batch checkpointed and the tables of the
members finished so far written (exit 143 / 130), and ``mwmr-torch sweep --resume SWEEP_DIR``
runs only what is unfinished, to the summaries the uninterrupted sweep writes (see
:mod:`mwmr_torch.apps.jobs` for the folder).
"""
from __future__ import annotations

import csv
import itertools
import re
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..core.config import ConfigError, load, override_text, parse_yaml
from ..core.threads import local_workers
from ..engine.problem import batch_key, build
from .jobs import Backend, ClusterLost, check_backend, done, jobs_of, make_folder, reopen
from .train import Interrupted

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
                sets = [f"{k}={override_text(v)}" for k, v in {**fixed, **swept}.items()]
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


def _groups(members: list[tuple[dict, dict]], batch: bool, workers: int = 1) -> list[list[int]]:
    """The batches: members that differ only in per-member keys and share a seed (the seed
    draws what a batch shares: random centres and features, extrapolation points), spread over
    ``workers`` processes (:func:`spread`)."""
    groups: dict = {}
    for i, (_, cfg) in enumerate(members):
        groups.setdefault((batch_key(cfg), cfg["seed"]) if batch else str(i), []).append(i)
    return spread(list(groups.values()), workers)


#: the fewest members a batch split by :func:`spread` keeps (a batch of one steps through
#: another compiled loop than the batch's, whose row count is dynamic from 2 on)
LEAST_SPLIT = 2


def spread(groups: list[list[int]], workers: int) -> list[list[int]]:
    """Fewer batches than worker processes: the largest split in two, interleaved (members 0, 2,
    4, … and 1, 3, 5, …), until there are as many as workers or each would fall below
    :data:`LEAST_SPLIT`. A batch is as slow as its stiffest member's chain of steps, and
    neighbours in a grid tend to be alike: interleaved halves put a sweep's stiffest neighbours
    on different cores (the 64-member sweep's two longest chains, 549,698 and 486,038 of its
    2,027,426 evaluations, are neighbours). Each half reuses the batch's compiled loop.

    Args:
        groups: the batches, as lists of member indices.
        workers: the processes that run batches at once.
    """
    groups = [list(g) for g in groups]
    while groups and len(groups) < workers:
        big = max(range(len(groups)), key=lambda i: len(groups[i]))
        if len(groups[big]) < 2 * LEAST_SPLIT:
            break
        g = groups[big]
        groups[big:big + 1] = [g[0::2], g[1::2]]
    return groups


def sweep(path: str | Path, out_dir: str | Path = "runs", batch: bool = True, log=print,
          backend: str = "local", address: str | None = None, progress: bool | None = None) -> Path:
    """Run a sweep file; returns the sweep folder.

    Each group of compatible members is one job (:func:`mwmr_torch.apps.batch.run_group`; with
    fewer groups than local worker processes, the largest split: :func:`spread`): run
    here one after another (``local``) or sent to a Ray cluster (``ray``; a local Ray instance
    unless ``address`` is given). The folder, its ``plan.json`` and every member's run folder
    are made before the first job starts; batches checkpoint every ``checkpoint.every``
    simulated seconds and log their members' events as they run (see
    :mod:`mwmr_torch.apps.jobs`).

    Args:
        path: the sweep YAML file.
        out_dir: parent of the sweep folder.
        batch: run compatible members as one batch (False: one by one, for comparison).
        log: where progress lines go.
        backend: ``"local"`` or ``"ray"``.
        address: Ray cluster address (``ray`` backend; None starts a local instance).
        progress: a progress bar over the members as they finish (None: only on a terminal).

    Raises:
        ConfigError: a bad sweep file or member config, before anything is written.
        Interrupted, KeyboardInterrupt: after the running batch's checkpoint and the tables
            of the members finished so far are written (``resume`` continues).
    """
    check_backend(backend)
    spec, members = load_sweep(path)
    groups = _groups(members, batch, local_workers() if backend == "local" else 1)
    problems = [build([members[i][1] for i in idx]) for idx in groups]  # any config error surfaces here
    if any(p.trainer is not None for p in problems):
        raise ConfigError("basis.train.lr", "sweeps keep the hidden layers fixed; train such members with mwmr-torch train")
    planned = [{"label": safe_name("-".join(f"{k.split('.')[-1]}{override_text(v)}" for k, v in swept.items())),
                "swept": swept, "cfg": cfg} for swept, cfg in members]
    with Backend(backend, address) as run:  # Ray reached before the folder is made
        folder, plan = make_folder(out_dir, spec["name"], "sweep", path, planned, groups, spec)
        return _run(folder, plan, [cfg for _, cfg in members], run, log, progress)


def resume(sweep_dir: str | Path, log=print, backend: str = "local", address: str | None = None,
           progress: bool | None = None) -> Path:
    """Finish an interrupted (or killed) sweep in its folder: finished batches are kept as they
    are, an interrupted one continues from its checkpoint, the rest run; every member's summary
    is then the uninterrupted sweep's (apart from wall times).

    Args:
        sweep_dir: the sweep folder.
        log: where progress lines go.
        backend: ``"local"`` or ``"ray"``.
        address: Ray cluster address.
        progress: a progress bar over the members (None: only on a terminal).

    Raises:
        ResumeError: not a sweep folder, complete, or damaged (one line; nothing changed).
    """
    folder, plan, cfgs = reopen(sweep_dir, "sweep")
    with Backend(backend, address) as run:
        return _run(folder, plan, cfgs, run, log, progress)


def _run(folder: Path, plan: dict, cfgs: list[dict], run, log, progress) -> Path:
    """Run the folder's unfinished jobs, then its tables (after an interruption: the members
    finished so far)."""
    spec, groups = plan["spec"], plan["groups"]
    jobs = jobs_of(folder, plan, cfgs)
    rows = [None] * len(plan["members"])
    bar = tqdm(total=len(rows), unit="member", desc=spec["name"], disable=progress is False if progress is not None else None)
    try:
        for g, (results, reran) in run(jobs, log):
            if reran:
                log(f"  group {g + 1}: the batch's shared step underflowed; its members were rerun one by one")
            for row, i in zip(results, groups[g]):
                rows[i] = {k: v for k, v in row.items() if k != "reason"}
                bar.update(1)
                bar.set_postfix_str(f"{row['status']} {row['run']}", refresh=False)
    except (KeyboardInterrupt, Interrupted, ClusterLost) as exc:
        exc.folder = folder  # what to resume
        raise
    finally:
        bar.close()
        got = [r for r in rows if r is not None]
        if got:
            _tables(folder, got)
    if spec.get("plot"):
        _plot(folder, rows, spec["plot"])
    done(folder, plan)
    return folder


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
        name = ", ".join(f"{k}={v}" for k, v in zip(others, label)) or None
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=name)
    ax.set(xlabel=x, ylabel=metric, yscale="log" if metric != "status" else "linear")
    if others:
        ax.legend(fontsize=7)
    fig.savefig(sweep_dir / "sweep.png", dpi=110)
    plt.close(fig)
