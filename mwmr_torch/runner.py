"""Train: one run from a validated config to a run folder, top to bottom.

A run folder ``runs/<name>-<timestamp>/`` holds

* ``config.yaml``     — the resolved config (every key, defaults filled in);
* ``events.out.tfevents.*`` — TensorBoard scalars (step = simulated time in ms) and hparams;
* ``checkpoint.pt``   — the last checkpoint (see :mod:`mwmr_torch.checkpoint`);
* ``trajectory.npz``  — the logged time series (t, x, x_r, e, τ, u, û, δ, σ̄ = σ/m, Ŵc, Ŵa, J);
* ``summary.json``    — status and final numbers (see :func:`summarize`).
"""
from __future__ import annotations

import json
import math
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from . import __version__
from .atomic import WriteError, atomic_write
from .build import Problem, build
from .checkpoint import FILENAME as CHECKPOINT_FILE
from .checkpoint import Checkpoint, CheckpointError
from .checkpoint import read as read_checkpoint
from .config import dump, load
from .learner import OnlineActorCritic
from .engine import simulate
from .solvers import SolverState, SolverStats
from .tblog import RunLogger


def new_run_dir(parent: str | Path, name: str) -> Path:
    """Create a fresh run folder ``parent/name-YYYYmmdd-HHMMSS[-k]``; never reuses one.

    Args:
        parent: the folder that holds runs.
        name: the run name.
    """
    parent = Path(parent)
    parent.mkdir(parents=True, exist_ok=True)
    stem = f"{name}-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    for k in range(1000):
        path = parent / (stem if k == 0 else f"{stem}-{k}")
        try:
            path.mkdir()  # atomic: two runs started at once get two folders
            return path
        except FileExistsError:
            continue
    raise RuntimeError(f"could not create a new run folder under {parent}")


def write_json(path: Path, data: dict) -> None:
    """Write JSON atomically (a temporary file, then rename).

    Args:
        path: destination.
        data: JSON-serializable dict.

    Raises:
        WriteError: it could not be written (a previous version is kept).
    """
    text = json.dumps(data, indent=2, allow_nan=True)
    atomic_write(path, lambda fh: fh.write(text), binary=False)


def log_times(duration: float, every: float, breaks: list[float]) -> list[float]:
    """The logging grid k·every up to duration, plus breakpoints (e.g. probing switch-off).

    Args:
        duration: final time.
        every: logging interval.
        breaks: extra times the solver must land on.
    """
    n = int(math.floor(duration / every + 1e-9))
    grid = {round(k * every, 12) for k in range(1, n + 1)} | {duration}
    grid |= {b for b in breaks if 0 < b < duration}
    return sorted(grid)


class Recorder:
    """Samples of the closed loop at the logging times (batched, stored as numpy).

    Args:
        rows: samples to start from (a checkpoint's), ``{key: [array, ...]}``.
    """

    def __init__(self, rows: dict | None = None):
        self.rows: dict[str, list] = {k: list(v) for k, v in (rows or {}).items()}

    def truncate(self, n: int) -> None:
        """Keep the first n samples.

        Args:
            n: number of samples to keep.
        """
        self.rows = {k: v[:n] for k, v in self.rows.items()}

    def add(self, t: float, learner: OnlineActorCritic, y: torch.Tensor) -> dict:
        """Evaluate the loop at (t, y) and keep the sample.

        Args:
            t: time.
            learner: the closed loop.
            y: joint state ``(B, D)``.
        """
        ev = learner.evaluate(t, y)
        x, xr = learner.unpack(y, "x"), learner.unpack(y, "xr")
        sample = {
            "t": np.array(t), "x": x, "xr": xr, "e": ev.z[:, : learner.task.error_dim],
            "tau": ev.tau, "u": ev.u, "u_hat": ev.u_hat, "delta": ev.delta,
            "sigma_bar": ev.sigma / ev.m2.sqrt().unsqueeze(-1),
            "Wc": learner.unpack(y, "Wc"), "Wa": learner.unpack(y, "Wa"), "J": learner.unpack(y, "J")[:, 0],
        }
        if ev.delta_points is not None:  # RMS Bellman error over the extrapolation points
            sample["delta_points_rms"] = ev.delta_points.pow(2).mean(-1).sqrt()
        sample = {k: (v.detach().cpu().numpy() if torch.is_tensor(v) else v) for k, v in sample.items()}
        for k, v in sample.items():
            self.rows.setdefault(k, []).append(v)
        return sample

    def arrays(self) -> dict[str, np.ndarray]:
        """Stacked samples, time first: ``t`` ``(T,)``, others ``(T, B, ...)`` (no arguments)."""
        return {k: np.stack(v) for k, v in self.rows.items()}


def _tb_values(sample: dict, member: int, tracking: bool) -> dict:
    b = member
    values = {
        "critic/bellman_error": sample["delta"][b],
        "actor/weight_gap": np.linalg.norm(sample["Wc"][b] - sample["Wa"][b]),
        "critic/weight_norm": np.linalg.norm(sample["Wc"][b]),
        "cost/accumulated": sample["J"][b],
    }
    if "delta_points_rms" in sample:
        values["critic/bellman_error_points_rms"] = sample["delta_points_rms"][b]
    for i, e in enumerate(sample["e"][b]):
        values[f"tracking/e{i + 1}"] = e
    if tracking:
        k = sample["x"].shape[-1] // 2
        for i in range(k):
            values[f"tracking/q{i + 1}"] = sample["x"][b, i]
            values[f"tracking/q{i + 1}_ref"] = sample["xr"][b, i]
    for i, v in enumerate(sample["tau"][b]):
        values[f"control/tau{i + 1}"] = v
    for i, v in enumerate(sample["u"][b]):
        values[f"control/u{i + 1}"] = v
    return values


def versions() -> dict:
    """Package, torch and (when the package lives in a git checkout) git commit (no arguments)."""
    import subprocess

    commit = None
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True,
                             text=True, timeout=5)
        commit = out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass
    return {"mwmr_torch": __version__, "torch": torch.__version__, "git_commit": commit}


def log_sample(logger: RunLogger, t: float, sample: dict, tracking: bool) -> None:
    """Log one recorded sample (member 0) at step = simulated time in ms.

    Args:
        logger: the run's logger.
        t: simulated time (s).
        sample: a :class:`Recorder` sample.
        tracking: whether the task tracks a reference.
    """
    step = int(round(float(t) * 1000))
    values = _tb_values(sample, 0, tracking)
    values.update(logger.vector_tags("critic/W", sample["Wc"][0]))
    values.update(logger.vector_tags("actor/W", sample["Wa"][0]))
    logger.scalars(step, values)


def summarize(problem: Problem, arrays: dict, status: str, reason: str | None, stats: dict,
              wall: float, member: int = 0) -> dict:
    """The machine-readable summary of one member.

    Keys: ``status`` (completed | diverged | interrupted), ``reason``, ``t_final``,
    ``x_final``, ``critic_weights``, ``actor_weights``, ``weight_gap`` (‖Ŵc − Ŵa‖),
    ``weight_gap_relative`` (/‖Ŵc‖), ``weight_drift`` (relative change of Ŵc and Ŵa over
    the last third), ``basis_exponents``, ``basis_coefficients``, ``error_band`` (per
    axis min/max of the position error over the last third; tracking only),
    ``bellman_error_final``, ``cost`` (∫U dt), ``nfev``, ``n_accepted``, ``n_rejected``,
    ``wall_seconds``, ``versions``.

    Args:
        problem: the built problem.
        arrays: the recorder's arrays.
        status: final status.
        reason: why the run stopped early, if it did.
        stats: solver counters.
        wall: wall-clock seconds.
        member: batch member to summarize.
    """
    L = problem.learner
    t = arrays["t"]
    b = member
    Wc, Wa = arrays["Wc"][:, b], arrays["Wa"][:, b]
    t_final = float(t[-1])
    duration = problem.configs[b]["duration"]
    start = duration * 2 / 3
    window = t >= start - 1e-9
    norm_c = float(np.linalg.norm(Wc[-1]))
    gap = float(np.linalg.norm(Wc[-1] - Wa[-1]))

    def drift(W):
        if t_final < duration - 1e-9 or not window.any():
            return None
        i0 = int(np.argmax(window))
        return float(np.linalg.norm(W[-1] - W[i0]) / max(np.linalg.norm(W[-1]), 1e-300))

    out = {
        "status": status,
        "reason": reason,
        "name": problem.configs[b]["name"],
        "t_final": t_final,
        "x_final": arrays["x"][-1, b].tolist(),
        "critic_weights": Wc[-1].tolist(),
        "actor_weights": Wa[-1].tolist(),
        "weight_gap": gap,
        "weight_gap_relative": gap / norm_c if norm_c > 0 else None,
        "weight_drift": {"from": start, "critic": drift(Wc), "actor": drift(Wa)},
        "bellman_error_final": float(arrays["delta"][-1, b]),
        "cost": float(arrays["J"][-1, b]),
        **stats,
        "wall_seconds": wall,
        "versions": versions(),
    }
    basis = L.basis
    if hasattr(basis, "exponents"):
        out["basis_exponents"] = basis.exponents.tolist()
        out["basis_coefficients"] = basis.coefficients.tolist()
    if L.task.reference_dim:
        k = L.plant.state_dim // 2
        if status == "completed" and window.any():
            e = arrays["e"][window, b, :k]
            out["error_band"] = {"from": start, "min": e.min(0).tolist(), "max": e.max(0).tolist(),
                                 "abs_max": float(np.abs(e).max())}
        else:
            out["error_band"] = None
    return out


def resample_points(learner: OnlineActorCritic, index: int) -> bool:
    """Redraw the extrapolation points for the interval ending at logging time ``index``
    (when ``resample`` is on); True if the right-hand side changed.

    Args:
        learner: the closed loop.
        index: logging index.
    """
    return learner.extrapolation is not None and learner.extrapolation.at_log_time(index)


class Interrupted(Exception):
    """Raised (from a signal handler) to stop a run cleanly, as Ctrl-C does.

    Args:
        signum: the signal number.
    """

    def __init__(self, signum: int):
        super().__init__(f"signal {signum}")
        self.signum = signum


def train(cfg: dict, out_dir: str | Path = "runs", progress: bool | None = None, basis=None) -> Path:
    """Run one config and write its run folder.

    Args:
        cfg: a resolved config (see :func:`mwmr_torch.config.load`).
        out_dir: parent folder of the new run folder.
        progress: show a progress bar (None: only on a terminal).
        basis: optional basis replacing the config's (see :func:`mwmr_torch.build.build`).

    Returns:
        The run folder.
    """
    # build everything first: a bad config fails here, before any folder exists
    problem = build(cfg, basis)
    cfg = dict(cfg, plugin_path=plugin_roots(cfg["plugin_path"], problem.components))
    run_dir = new_run_dir(out_dir, cfg["name"])
    (run_dir / "config.yaml").write_text(dump(cfg))
    return _run(problem, cfg, run_dir, None, progress)


def plugin_roots(path: list[str], components: dict) -> list[str]:
    """``plugin_path`` extended by the folder each plugin module was imported from, so that
    a run folder's config.yaml finds its plugins again from any working directory.

    Args:
        path: the config's ``plugin_path``.
        components: :attr:`mwmr_torch.build.Problem.components`.
    """
    roots = list(path)
    for origin in components.values():
        file = origin.get("file")
        if file:
            root = Path(file).parent
            for _ in range(origin["module"].count(".") + (Path(file).name == "__init__.py")):
                root = root.parent  # a package's root is above the module's own folder
            roots.append(str(root))
    return list(dict.fromkeys(roots))


def given_basis(basis) -> dict:
    """What a checkpoint keeps of a basis passed from Python: class, size and state.

    Args:
        basis: the basis the run was built with.
    """
    inner = getattr(basis, "module", basis)
    return {"class": f"{type(inner).__module__}.{type(inner).__qualname__}", "size": int(basis.size),
            "state": {k: v.detach().cpu().clone() for k, v in basis.state_dict().items()}}


def _check_given_basis(saved: dict | None, problem: Problem, run_dir: Path) -> None:
    """Resume with the same φ: a run whose basis came from Python needs that basis again."""
    if saved is None:
        if "given" in problem.components.get("basis.kind", {}):
            raise CheckpointError(f"{run_dir} was run with the basis of its config.yaml; resume it without one")
        return
    now = given_basis(problem.learner.basis)
    same = now["class"] == saved["class"] and now["size"] == saved["size"] and now["state"].keys() == saved["state"].keys() \
        and all(torch.equal(now["state"][k], saved["state"][k]) for k in now["state"])
    if not same:
        raise CheckpointError(f"the given basis ({now['class']}, N = {now['size']}) is not the one {run_dir} ran with "
                              f"({saved['class']}, N = {saved['size']}, same parameters)")


def resume(run_dir: str | Path, progress: bool | None = None, basis=None) -> Path:
    """Continue an interrupted (or killed) run from its last checkpoint, in the same folder.

    Args:
        run_dir: the run folder.
        progress: show a progress bar (None: only on a terminal).
        basis: the basis the run was started with, when it was given from Python (the
            checkpoint checks that it is the same: class, size and parameters).

    Raises:
        CheckpointError: the folder cannot be resumed (the message says why); nothing in
            it is changed then.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CheckpointError(f"not a run folder: {run_dir}")
    summary_path = run_dir / "summary.json"
    if summary_path.exists():
        try:
            status = json.loads(summary_path.read_text()).get("status")
        except (json.JSONDecodeError, AttributeError):
            raise CheckpointError(f"{summary_path} is not valid JSON") from None
        if status in ("completed", "diverged"):
            raise CheckpointError(f"{run_dir} is {status}: nothing to resume")
    if not (run_dir / "config.yaml").exists():
        raise CheckpointError(f"{run_dir} has no config.yaml: is it a run folder?")
    cfg = load(run_dir / "config.yaml")
    path = run_dir / CHECKPOINT_FILE
    saved = ((read_checkpoint(path) if path.exists() else {}).get("extra") or {}).get("given_basis")
    if saved is not None and basis is None:  # config.yaml names another basis: that would be the wrong φ
        raise CheckpointError(f"{run_dir} was run with a basis given from Python ({saved['class']}, "
                              f"N = {saved['size']}); resume it from Python: resume(run_dir, basis=...)")
    problem = build(cfg, basis)
    ck = Checkpoint.load(run_dir, problem.learner.state_dim)
    _check_given_basis(saved, problem, run_dir)
    return _run(problem, cfg, run_dir, ck, progress)


def _run(problem: Problem, cfg: dict, run_dir: Path, ck: Checkpoint | None, progress: bool | None) -> Path:
    """Integrate from log time to log time, logging, checkpointing, and finish the folder."""
    L, solver, trainer = problem.learner, problem.solver, problem.trainer
    duration, every = cfg["duration"], cfg["logging"]["every"]
    times = log_times(duration, every, [cfg["probing"]["until"]])
    ck_every = cfg["checkpoint"]["every"]
    tracking = L.task.reference_dim > 0
    given = given_basis(L.basis) if "given" in problem.components.get("basis.kind", {}) else None

    # TensorBoard: on resume, drop whatever was logged after the checkpoint
    logger = RunLogger(run_dir, purge_step=int(round(ck.state.t * 1000)) + 1 if ck else None)
    recorder = Recorder(ck.rows if ck else None)

    def record(t, y):
        sample = recorder.add(t, L, y)
        log_sample(logger, t, sample, tracking)
        return sample

    status, reason, t_diverged, io_error, saved_t = "completed", None, None, None, ck.state.t if ck else 0.0
    wall0 = time.perf_counter()
    wall_before = ck.wall if ck else 0.0
    bar = tqdm(total=duration, initial=ck.state.t if ck else 0.0, unit="s sim",
               disable=progress is False if progress is not None else None,
               bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} s simulated [{elapsed}<{remaining}{postfix}]")
    last_good = ck
    try:
        with torch.no_grad():
            if ck is None:
                state = solver.init(L, 0.0, problem.y0)
                record(0.0, state.y)
                start = 0
            else:
                state, start = ck.state, ck.next_index
                torch.set_rng_state(ck.rng)
                if trainer is not None and ck.extra:
                    trainer.load_state_dict(ck.extra["trainer"])
                resample_points(L, start)  # the points the checkpoint's derivative was taken with
            last_good = _snapshot(state, start, recorder, wall_before + time.perf_counter() - wall0, trainer, given)
            saved_t, next_save = state.t, state.t + ck_every

            def on_sample(i, t, y, alive):
                sample = record(t, y)
                changed = resample_points(L, i + 1)
                if trainer is not None:  # the slow time scale: hidden layers on δ²
                    trainer.observe(L.task.z(L.unpack(y, "x"), L.unpack(y, "xr")))
                    if trainer.due(t):
                        loss = trainer.update(t, y)
                        logger.scalars(int(round(t * 1000)), {"basis/bellman_loss": loss})
                        changed = True
                bar.update(t - bar.n)
                bar.set_postfix_str(f"nfev={state.stats.nfev} |e|max={np.abs(sample['e'][0]).max():.3g}", refresh=False)
                return changed

            def after_sample(i, st):
                nonlocal last_good, saved_t, next_save
                last_good = _snapshot(st, i + 1, recorder, wall_before + time.perf_counter() - wall0, trainer, given)
                if st.t >= next_save - 1e-9:
                    last_good.save(run_dir)
                    saved_t = st.t
                    next_save += ck_every

            outcome = simulate(L, solver, state, times, on_sample, lead=L.slices["xr"].stop, blowup=cfg["solver"]["blowup"],
                               start=start, changes_rhs=L.extrapolation is not None or trainer is not None,
                               after_sample=after_sample)
            state = outcome.state
            if outcome.status[0].diverged:
                status, reason, t_diverged = "diverged", outcome.reason[0], outcome.t_diverged[0]
    except (KeyboardInterrupt, Interrupted) as exc:
        status = "interrupted"
        signum = getattr(exc, "signum", 2)
        reason = "interrupted by the user" if isinstance(exc, KeyboardInterrupt) else f"stopped by {exc}"
    except WriteError as exc:  # a full disk, say: stop, keep the checkpoint already on disk
        status, reason, io_error = "interrupted", f"{exc}; the checkpoint on disk (t = {saved_t:g} s) is kept: resume it", exc
    finally:
        bar.close()
    wall = wall_before + time.perf_counter() - wall0
    if last_good is None:  # interrupted before the first sample: nothing worth keeping
        try:
            logger.close()
        except WriteError:
            pass
        if io_error is not None:
            raise io_error
        raise Interrupted(signum)

    # the end: last good checkpoint, trajectory, summary and (finished runs) hparams
    last_good.wall = wall
    recorder.truncate(last_good.n_rows)
    arrays = recorder.arrays()
    stats = (last_good.state if status == "interrupted" else state).stats.as_dict()
    summary = summarize(problem, arrays, status, reason, stats, wall)
    summary["t_diverged"] = t_diverged  # t_final is the last logged (good) sample
    summary["components"] = problem.components
    try:
        if io_error is None:
            last_good.save(run_dir)
        atomic_write(run_dir / "trajectory.npz", lambda fh: np.savez_compressed(fh, **arrays))
        if status != "interrupted":
            metrics = {"final/weight_gap": summary["weight_gap"], "final/cost": summary["cost"],
                       "final/completed": float(status == "completed")}
            if summary.get("error_band"):
                metrics["final/error_band_abs_max"] = summary["error_band"]["abs_max"]
            logger.hparams(cfg, metrics)
    except WriteError as exc:  # the end itself could not be written: resumable from the disk's checkpoint
        io_error = io_error or exc
        summary.update(status="interrupted", reason=f"{exc}; the checkpoint on disk (t = {saved_t:g} s) is kept: resume it")
    try:
        logger.close()
    except WriteError as exc:
        io_error = io_error or exc
        summary.update(status="interrupted", reason=f"{exc}; the checkpoint on disk (t = {saved_t:g} s) is kept: resume it")
    try:
        write_json(run_dir / "summary.json", summary)
    except WriteError:
        pass  # nothing more can be written; the error below says what happened
    if io_error is not None:
        raise io_error
    if status == "interrupted":
        raise Interrupted(signum)
    return run_dir


def _snapshot(state, next_index: int, recorder: "Recorder", wall: float, trainer=None, basis=None) -> Checkpoint:
    s = SolverState(t=state.t, y=state.y, dt=state.dt, f=state.f, stats=SolverStats(**state.stats.as_dict()))
    extra = {"trainer": trainer.state_dict()} if trainer is not None else {}
    if basis is not None:
        extra["given_basis"] = basis
    return Checkpoint(s, next_index, recorder.rows, wall, torch.get_rng_state(), n_rows=len(recorder.rows["t"]),
                      extra=extra or None)
