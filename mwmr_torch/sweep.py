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

Members that differ only in per-member keys (:data:`mwmr_torch.build.PER_MEMBER`: slip,
initial state and weights, gains, discount, probing scale) run as one batched simulation;
the others run one group after another. A member that diverges is frozen at its last good
state while the rest of its batch goes on; a batch whose shared step underflows is rerun
member by member, so every member gets its own status. Each member gets a run folder under ``OUT/<name>-<time>/`` (config, summary,
trajectory, TensorBoard), and the sweep writes ``sweep.csv``, ``sweep.md`` and, with
``plot``, ``sweep.png``.
"""
from __future__ import annotations

import copy
import csv
import itertools
import time
from pathlib import Path

import numpy as np
import torch

from .build import PER_MEMBER, build
from .config import ConfigError, apply_overrides, dump, load, parse_yaml
from .runner import Recorder, check_state, log_sample, log_times, new_run_dir, resample_points, summarize, write_json
from .solvers import StepSizeUnderflow
from .tblog import RunLogger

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
    if not path.is_file():
        raise ConfigError("", f"sweep file not found: {path}")
    try:
        spec = parse_yaml(path.read_text()) or {}
    except Exception as exc:  # yaml errors
        raise ConfigError("", f"{path} is not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(spec, dict):
        raise ConfigError("", f"{path} must hold a mapping")
    unknown = set(spec) - SWEEP_KEYS
    if unknown:
        raise ConfigError(f"sweep.{sorted(unknown)[0]}", f"unknown sweep key; known: {', '.join(sorted(SWEEP_KEYS))}")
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


def _yaml(v) -> str:
    import json

    return json.dumps(v)


def _structure_key(cfg: dict) -> str:
    c = copy.deepcopy(cfg)
    for path in PER_MEMBER + [("name",), ("seed",)]:
        node = c
        for p in path[:-1]:
            node = node[p]
        node[path[-1]] = None
    return dump(c)


def simulate(cfgs: list[dict]) -> tuple:
    """Integrate a batch of compatible configs together.

    A member whose state turns non-finite or passes ``solver.blowup`` at a logging time is
    marked diverged there, put back to its last good state and frozen (zero derivative, so
    it no longer steers the shared step); the others go on.

    Args:
        cfgs: configs that differ only in per-member keys.

    Returns:
        (problem, recorder arrays, per-member ``[(status, reason, n_samples)]``, solver
        stats, wall seconds). A step-size underflow ends the whole batch: every member still
        running is then ``diverged`` with that reason.
    """
    problem = build(cfgs)
    L, solver, cfg = problem.learner, problem.solver, cfgs[0]
    B = len(cfgs)
    alive = torch.ones(B, 1, dtype=problem.y0.dtype)

    def rhs(t, y):
        return L(t, y) * alive

    recorder = Recorder()
    fate = [("completed", None, None)] * B
    t0 = time.perf_counter()
    with torch.no_grad():
        state = solver.init(rhs, 0.0, problem.y0)
        recorder.add(0.0, L, state.y)
        last_y, n = state.y.clone(), 1
        for t in log_times(cfg["duration"], cfg["logging"]["every"], [cfg["probing"]["until"]]):
            try:
                state = solver.advance(rhs, state, t)
            except StepSizeUnderflow as exc:
                fate = [f if f[0] != "completed" else ("diverged", str(exc), n) for f in fate]
                break
            k = L.slices["xr"].stop  # every member checked at once: x and x_r lead the state
            total, peak = state.y.sum(-1), state.y[:, :k].abs().amax(-1)
            bad = (~torch.isfinite(total) | (peak > cfg["solver"]["blowup"])) & (alive[:, 0] > 0)
            for b in bad.nonzero().flatten().tolist():  # only the members diverging now
                reason = check_state(state.y[b:b + 1], L, cfg["solver"]["blowup"])
                fate[b] = ("diverged", f"{reason} at t = {state.t:.6g}", n)
                alive[b] = 0
                state.y = state.y.clone()
                state.y[b] = last_y[b]
                if state.f is not None:
                    state.f = state.f.clone()
                    state.f[b] = 0
            if not bool(alive.any()):
                break
            recorder.add(state.t, L, state.y)
            last_y, n = state.y.clone(), n + 1
            if resample_points(L, n - 1) and state.f is not None:  # the index train uses
                state.f = rhs(state.t, state.y)
    fate = [(s, r, k if k is not None else n) for s, r, k in fate]
    return problem, recorder.arrays(), fate, state.stats.as_dict(), time.perf_counter() - t0


def _write_member(parent: Path, index: int, swept: dict, cfg: dict, problem, arrays, fate, stats, wall,
                  member: int, batch: int) -> dict:
    status, reason, n = fate
    label = "-".join(f"{k.split('.')[-1]}{v}" for k, v in swept.items())
    run_dir = new_run_dir(parent, f"{index:03d}-{label}" if label else f"{index:03d}")
    (run_dir / "config.yaml").write_text(dump(cfg))
    arrays = {k: v[:n] for k, v in arrays.items()}
    summary = summarize(problem, arrays, status, reason, stats, wall, member=member)
    summary.update({"batch_size": batch, "swept": swept})
    member_arrays = {k: (v if k == "t" else v[:, member:member + 1]) for k, v in arrays.items()}
    np.savez_compressed(run_dir / "trajectory.npz", **member_arrays)
    logger = RunLogger(run_dir)
    tracking = problem.learner.task.reference_dim > 0
    for k, t in enumerate(arrays["t"]):
        log_sample(logger, t, {key: v[k] for key, v in member_arrays.items()}, tracking)
    logger.close()
    write_json(run_dir / "summary.json", summary)
    band = summary.get("error_band") or {}
    return {**swept, "status": status, "error_band_abs_max": band.get("abs_max"),
            "weight_gap_relative": summary["weight_gap_relative"],
            "critic_drift": (summary.get("weight_drift") or {}).get("critic"), "cost": summary["cost"],
            "nfev": stats["nfev"], "wall_seconds": wall, "batch_size": batch, "run": run_dir.name}


def sweep(path: str | Path, out_dir: str | Path = "runs", batch: bool = True, log=print) -> Path:
    """Run a sweep file; returns the sweep folder.

    Args:
        path: the sweep YAML file.
        out_dir: parent of the sweep folder.
        batch: run compatible members as one batch (False: one by one, for comparison).
        log: where progress lines go.
    """
    spec, members = load_sweep(path)
    groups: dict[str, list[int]] = {}
    for i, (_, cfg) in enumerate(members):
        groups.setdefault(_structure_key(cfg) if batch else str(i), []).append(i)
    sweep_dir = new_run_dir(out_dir, spec["name"])
    rows = [None] * len(members)
    for g, idx in enumerate(groups.values()):
        cfgs = [members[i][1] for i in idx]
        log(f"group {g + 1}/{len(groups)}: {len(idx)} member(s)")
        problem, arrays, fate, stats, wall = simulate(cfgs)
        underflow = any(f[0] == "diverged" and "step size" in (f[1] or "") for f in fate)
        if underflow and len(idx) > 1:
            log("  the batch's shared step underflowed; rerunning its members one by one")
            for i in idx:
                p1, a1, f1, st1, w1 = simulate([members[i][1]])
                rows[i] = _write_member(sweep_dir, i, members[i][0], members[i][1], p1, a1, f1[0], st1, w1, 0, 1)
            continue
        for b, i in enumerate(idx):
            rows[i] = _write_member(sweep_dir, i, members[i][0], members[i][1], problem, arrays, fate[b],
                                    stats, wall, b, len(idx))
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
