"""Train: one run from a validated config to a run folder, top to bottom — build, folder,
integrate through the engine while recording, logging and checkpointing, then the
trajectory, the hyper-parameters and the summary (:func:`train`, :func:`resume`).

The pieces it uses each live in their own module: the folder (:mod:`mwmr_torch.io.rundir`), the
samples and the summary (:mod:`mwmr_torch.io.recorder`), TensorBoard (:mod:`mwmr_torch.io.tblog`),
checkpoints (:mod:`mwmr_torch.io.checkpoint`), the integration (:mod:`mwmr_torch.engine.simulation`).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ..core.atomic import WriteError, atomic_write
from ..core.config import load
from ..core.threads import intra_op_threads, run_threads
from ..engine.problem import Problem, applicable, build, region_value_error_of
from ..engine.simulation import landing_times, log_times, loop_evaluates, simulate
from ..io.checkpoint import FILENAME as CHECKPOINT_FILE
from ..io.checkpoint import Checkpoint, CheckpointError, SampleLog
from ..io.checkpoint import read as read_checkpoint
from ..io.recorder import Recorder, summarize
from ..io.rundir import new_run_dir, plugin_roots, write_config, write_json
from ..io.tblog import EVALUATE_METRICS, RunLogger, close_run, final_metrics, histogram_due, histogram_every, log_sample, open_run
from ..learning.learner import OnlineActorCritic
from ..solvers.compiled import evaluation_for, loop_report


def resample_points(learner: OnlineActorCritic, index: int) -> bool:
    """Redraw the extrapolation points for the interval ending at logging time ``index``
    (when ``resample`` is on); True if the right-hand side changed.

    Args:
        learner: the closed loop.
        index: logging index.
    """
    return learner.extrapolation is not None and learner.extrapolation.at_log_time(index)


#: samples kept for one batched evaluation at most, and the longest they wait (TensorBoard
#: follows a run this far behind)
FLUSH_SAMPLES, FLUSH_SECONDS = 256, 1.0


class Interrupted(BaseException):
    """Raised (from a signal handler) to stop a run cleanly, as Ctrl-C does: like
    KeyboardInterrupt not an ``Exception``, so that no ``except Exception`` on the way (a
    component's contract check, say) mistakes it for that component's failure.

    Args:
        signum: the signal number.
    """

    def __init__(self, signum: int):
        super().__init__(f"signal {signum}")
        self.signum = signum

def train(cfg: dict, out_dir: str | Path = "runs", progress: bool | None = None, basis=None) -> Path:
    """Run one config and write its run folder.

    Args:
        cfg: a resolved config (see :func:`mwmr_torch.core.config.load`).
        out_dir: parent folder of the new run folder.
        progress: show a progress bar (None: only on a terminal).
        basis: optional basis replacing the config's (see :func:`mwmr_torch.engine.problem.build`).

    Returns:
        The run folder.
    """
    # build everything first: a bad config fails here, before any folder exists
    problem = build(cfg, basis)
    threads = run_threads(problem.y0.shape[0])
    cfg = dict(cfg, plugin_path=plugin_roots(cfg["plugin_path"], problem.components))
    run_dir = new_run_dir(out_dir, cfg["name"])
    write_config(run_dir, cfg)
    return _run(problem, cfg, run_dir, None, progress, threads)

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
    threads = run_threads(problem.y0.shape[0])
    ck = Checkpoint.load(run_dir, problem.learner.state_dim)
    _check_given_basis(saved, problem, run_dir)
    return _run(problem, cfg, run_dir, ck, progress, threads)

def _run(problem: Problem, cfg: dict, run_dir: Path, ck: Checkpoint | None, progress: bool | None,
         threads: int | None) -> Path:
    """:func:`_steps` with ``threads`` intra-op threads (:func:`~mwmr_torch.core.threads.run_threads`,
    asked before the folder is touched: a bad ``MWMR_TORCH_THREADS`` changes nothing), torch's
    setting restored after."""
    with intra_op_threads(threads):
        return _steps(problem, cfg, run_dir, ck, progress)


def _steps(problem: Problem, cfg: dict, run_dir: Path, ck: Checkpoint | None, progress: bool | None) -> Path:
    """Integrate from log time to log time, logging, checkpointing, and finish the folder."""
    L, solver, trainer = problem.learner, problem.solver, problem.trainer
    duration, every = cfg["duration"], cfg["logging"]["every"]
    times = log_times(duration, every, [cfg["probing"]["until"]])
    ck_every = cfg["checkpoint"]["every"]
    tracking = L.task.reference_dim > 0
    given = given_basis(L.basis) if "given" in problem.components.get("basis.kind", {}) else None

    # TensorBoard: on resume, drop whatever was logged after the checkpoint
    logger = RunLogger(run_dir, purge_step=int(round(ck.state.t * 1000)) + 1 if ck else None)
    recorder = Recorder(ck.rows if ck else None, problem.optimum)
    samples = SampleLog(run_dir, ck.chunks if ck else ())  # checkpoints append the rows taken since the last one

    every_hist = histogram_every(len(times) + 1, cfg["logging"]["histograms"])  # the start's sample too
    region_error = region_value_error_of(problem, 0)
    if ck is None:
        open_run(logger, cfg, L.task.error_dim, tracking, problem.optimum is not None)

    # samples are evaluated in batches of rows (one evaluation per sample was the larger part of a
    # mild run), where the right-hand side stays the same between them: a batch of one without
    # redrawn extrapolation points or a hidden-layer trainer; with redrawn points each is evaluated
    # at once and their conversion and logging are batched the same way
    changes_rhs = trainer is not None or L.redraws_points
    batched = problem.y0.shape[0] == 1 and not changes_rhs
    lead, by_loop = L.slices["xr"].stop, False
    flushed_at = time.perf_counter()

    def log_recorded(samples):
        first = len(recorder) - len(samples)
        for j, sample in enumerate(samples):
            log_sample(logger, float(sample["t"]), sample, tracking, histograms=histogram_due(first + j, every_hist),
                       region_error=region_error)
        if samples:
            bar.set_postfix_str(f"nfev={state.stats.nfev} |e|max={np.abs(samples[-1]['e'][0]).max():.3g}", refresh=False)

    def flush():
        nonlocal flushed_at
        flushed_at = time.perf_counter()
        log_recorded(recorder.flush(L))

    def record(t, y):
        """Record the sample at (t, y); returns f(t, y) where its evaluation gave it, else None."""
        dy = None
        if batched:
            recorder.keep(t, y)
        elif by_loop:  # evaluated by the loop's next call, which starts here (see evaluated)
            recorder.expect(t, L, y)
            return None
        elif trainer is None and y.shape[0] == 1:  # evaluated now (the points change next), recorded with others
            dy = recorder.add(t, L, y, evaluation_for(solver, L, y), defer=True)
        else:  # one sample at a time: the basis itself changes
            log_recorded([recorder.add(t, L, y, evaluation_for(solver, L, y))])
            return None
        flush_due()
        return dy

    def flush_due():
        if len(recorder.pending) >= FLUSH_SAMPLES or time.perf_counter() - flushed_at > FLUSH_SECONDS:
            flush()

    def evaluated(t, ev):  # the loop's evaluation at its call's start: the quantities of the sample there
        if recorder.fill(t, ev):
            flush_due()

    status, reason, t_diverged, io_error, saved_t = "completed", None, None, None, ck.state.t if ck else 0.0

    def kept_reason(exc):  # a write failed: what summary.json says, with the checkpoint that resumes
        return f"{exc}; the checkpoint on disk (t = {saved_t:g} s) is kept: resume it"
    wall0 = time.perf_counter()
    wall_before = ck.wall if ck else 0.0
    bar = tqdm(total=duration, initial=ck.state.t if ck else 0.0, unit="s sim",
               disable=progress is False if progress is not None else None,
               bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} s simulated [{elapsed}<{remaining}{postfix}]")
    last_good = ck
    try:
        with torch.no_grad():
            # redrawn points: a compiled whole step evaluates each sample's quantities itself at
            # the start of its next call (the derivative it steps from), no call of its own
            by_loop = changes_rhs and trainer is None and loop_evaluates(L, solver, problem.y0, times, lead=lead)
            if ck is None:
                state = solver.init(L, 0.0, problem.y0)
                record(0.0, state.y)
                start = 0
            else:
                state, start = ck.state, ck.next_index
                torch.set_rng_state(ck.rng)
                if ck.extra and "device_rng" in ck.extra and state.y.is_cuda:  # the device's generator too
                    torch.cuda.set_rng_state(ck.extra["device_rng"], state.y.device)
                if trainer is not None and ck.extra:
                    trainer.load_state_dict(ck.extra["trainer"])
                resample_points(L, start)  # the points the checkpoint's derivative was taken with
            last_good = _snapshot(state, start, recorder, wall_before + time.perf_counter() - wall0, samples, trainer, given)
            saved_t, next_save = state.t, state.t + ck_every

            def on_sample(i, t, y, alive):
                # the points first: a sample is taken with the points of the interval it begins,
                # and its evaluation is then the derivative that interval starts from
                changed = resample_points(L, i + 1)
                dy = record(t, y)
                if trainer is not None:  # the slow time scale: hidden layers on δ²
                    trainer.observe(L.task.z(L.unpack(y, "x"), L.unpack(y, "xr")))
                    if trainer.due(t):
                        loss = trainer.update(t, y)
                        logger.scalars(int(round(t * 1000)), {"basis/bellman_loss": loss})
                        changed = True
                bar.update(t - bar.n)
                return dy if changed and dy is not None else changed

            def after_sample(i, out):
                nonlocal last_good, saved_t, next_save
                st = out.state
                last_good = _snapshot(st, i + 1, recorder, wall_before + time.perf_counter() - wall0, samples, trainer, given)
                if st.t >= next_save - 1e-9:
                    flush()  # a checkpoint holds every sample up to it
                    logger.flush()  # ... and their events are on disk before it (a kill -9 then loses none)
                    last_good.save(run_dir)
                    saved_t = st.t
                    next_save += ck_every

            outcome = simulate(L, solver, state, times, on_sample, lead=lead, blowup=cfg["solver"]["blowup"],
                               start=start, changes_rhs=changes_rhs,
                               after_sample=after_sample,
                               lands=landing_times(times, [cfg["probing"]["until"]], ck_every),
                               evaluated=evaluated if by_loop else None)
            state = outcome.state
            if outcome.status[0].diverged:
                status, reason, t_diverged = "diverged", outcome.reason[0], outcome.t_diverged[0]
    except (KeyboardInterrupt, Interrupted) as exc:
        status = "interrupted"
        signum = getattr(exc, "signum", 2)
        reason = "interrupted by the user" if isinstance(exc, KeyboardInterrupt) else f"stopped by {exc}"
    except WriteError as exc:  # a full disk, say: stop, keep the checkpoint already on disk
        status, reason, io_error = "interrupted", kept_reason(exc), exc
    finally:
        bar.close()
    if recorder.pending:  # samples taken before the end, not evaluated yet
        if io_error is None:
            try:
                flush()
            except WriteError as exc:
                status, reason, io_error = "interrupted", kept_reason(exc), exc
        recorder.flush(L)  # recorded even where they could not be logged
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
    summary.update(loop_report(solver, L), threads=torch.get_num_threads())
    summary["components"] = problem.components
    try:
        if io_error is None:
            last_good.save(run_dir)
        atomic_write(run_dir / "trajectory.npz", lambda fh: np.savez_compressed(fh, **arrays))
        if status != "interrupted":
            logger.hparams(applicable(cfg), final_metrics(summary), later=EVALUATE_METRICS)
        close_run(logger, summary, int(round(summary["t_final"] * 1000)))
    except WriteError as exc:  # the end itself could not be written: resumable from the disk's checkpoint
        io_error = io_error or exc
        summary.update(status="interrupted", reason=kept_reason(exc))
    try:
        logger.close()
    except WriteError as exc:
        io_error = io_error or exc
        summary.update(status="interrupted", reason=kept_reason(exc))
    try:
        write_json(run_dir / "summary.json", summary)
    except WriteError:
        pass  # nothing more can be written; the error below says what happened
    if io_error is not None:
        raise io_error
    if status == "interrupted":
        raise Interrupted(signum)
    return run_dir

def _snapshot(state, next_index: int, recorder: "Recorder", wall: float, samples: SampleLog, trainer=None,
              basis=None) -> Checkpoint:
    s = state.snapshot()
    extra = {"trainer": trainer.state_dict()} if trainer is not None else {}
    if basis is not None:
        extra["given_basis"] = basis
    if state.y.is_cuda:  # the random state of the device the run lives on, besides the CPU's
        extra["device_rng"] = torch.cuda.get_rng_state(state.y.device)
    return Checkpoint(s, next_index, recorder.rows, wall, torch.get_rng_state(), n_rows=len(recorder),
                      extra=extra or None, log=samples)
