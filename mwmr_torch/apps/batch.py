"""One batch of a sweep or a bench, top to bottom: its members integrated together through the
engine, each logged live into its own run folder, the batch checkpointed into a work folder
of its own (resumed from there), then every member's folder finished (trajectory, summary,
hyper-parameters) and its table row returned.

A job (:func:`run_group`) takes plain data only — configs, folder paths, swept values — and
returns plain data, so that it runs here, in a spawned process (the bench's budget) or on a
Ray worker alike. Its work folder holds ``checkpoint.pt`` and ``samples.bin`` while it runs
(:mod:`mwmr_torch.io.checkpoint`, every ``checkpoint.every`` simulated seconds) and
``rows.json`` once it is done: a job started again on the same work folder continues from
the checkpoint, or returns the rows of a finished batch without running.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..core.atomic import atomic_write
from ..engine.problem import applicable, build, region_value_error_of
from ..engine.session import RunSession, Sink
from ..engine.simulation import Outcome
from ..io.checkpoint import FILENAME, SAMPLES, Checkpoint, CheckpointSink, SampleLog
from ..io.recorder import Recorder, stack_rows, summarize
from ..io.rundir import write_json
from ..io.tblog import (
    EVALUATE_METRICS,
    RunLogger,
    close_run,
    final_metrics,
    histogram_due,
    histogram_every,
    log_samples,
    open_run,
)
from ..solvers import Status
from ..solvers.compiled import loop_report
from .train import Interrupted

#: the work folder's record of a finished batch: its members' table rows
ROWS = "rows.json"


class LiveLogs(Sink):
    """Each member's TensorBoard events, written while the batch runs (a
    :class:`~mwmr_torch.engine.session.Sink`: where the session says a write is due, at every
    checkpoint and at least every :data:`~mwmr_torch.engine.session.FLUSH_SECONDS`).

    Args:
        dirs: the members' run folders.
        cfgs: their configs.
        problem: the batch's problem.
        n_samples: samples the run will take (for the histogram spacing).
        resumed: ``(checkpoint time, rows logged per member)`` of a resumed batch (events after
            that time are dropped by TensorBoard), or None for a fresh start.
    """

    def __init__(self, dirs, cfgs, problem, n_samples: int, resumed=None):
        self.tracking = problem.learner.task.reference_dim > 0
        purge = int(round(resumed[0] * 1000)) + 1 if resumed else None
        self.loggers = [RunLogger(Path(d), purge_step=purge) for d in dirs]
        self.logged = list(resumed[1]) if resumed else [0] * len(dirs)
        self.every = histogram_every(n_samples, cfgs[0]["logging"]["histograms"])  # shared by the batch
        self.region_errors = [region_value_error_of(problem, b) for b in range(len(dirs))]
        if resumed is None:
            for logger, cfg in zip(self.loggers, cfgs):
                open_run(logger, cfg, problem.learner.task.error_dim, self.tracking, problem.optimum is not None)

    def after(self, session, i: int, outcome, due: bool) -> None:
        """Log what the members recorded, where the session says a write is due.

        Args:
            session: the batch's run session.
            i: the sample's index.
            outcome: the batch so far.
            due: a checkpoint is due (the kept samples are flushed already).
        """
        if session.write_due:
            session.flush()
            self.log(session.recorder.rows, _counts(outcome.samples, len(session.recorder)))

    def log(self, rows: dict, counts) -> None:
        """Log each member's rows it has not logged yet, up to ``counts[b]`` (a diverged
        member's count stops at its last good sample).

        Args:
            rows: the recorder's rows, ``{key: [(B, ...) array or scalar, ...]}``.
            counts: rows that belong to each member.
        """
        lo, hi = min(self.logged), max(counts, default=0)
        if hi <= lo:
            return
        block = stack_rows(rows, lo, hi)  # once for every member
        for b, logger in enumerate(self.loggers):
            if counts[b] > self.logged[b]:
                part = {key: v[self.logged[b] - lo:counts[b] - lo] for key, v in block.items()}
                due = [k - self.logged[b] for k in range(self.logged[b], counts[b]) if histogram_due(k, self.every)]
                log_samples(logger, part, b, self.tracking, due, self.region_errors[b])
                logger.flush()  # on disk now: a running batch is watched in TensorBoard
            self.logged[b] = max(self.logged[b], counts[b])

    def close(self) -> None:
        """Close every event file (no arguments)."""
        for logger in self.loggers:
            logger.close()


def _outcome_so_far(session, outcome) -> dict:
    """What a batch's checkpoint keeps besides the state: each member's outcome so far."""
    return {"outcome": {"status": [int(c) for c in outcome.status], "t_diverged": list(outcome.t_diverged),
                        "reason": list(outcome.reason), "samples": list(outcome.samples)}}


def _counts(samples: list[int], n_rows: int) -> list[int]:
    """Rows that belong to each member (of its samples taken while good, per member): the first
    sample and those."""
    return [min(n_rows, 1 + n) for n in samples]


def simulate(cfgs: list[dict], dirs=None, work: str | Path | None = None) -> tuple:
    """Integrate a batch of compatible configs together through a run session
    (:class:`~mwmr_torch.engine.session.RunSession`): a member that diverges is frozen at its
    last good sample while the rest of its batch goes on. With per-member step sizes
    (``solver.step_size``, the default) every member runs through the logging times without
    waiting for the others and a member whose step underflows stops alone; with a shared
    step an underflow ends every member still running (``run_group`` then reruns them one by
    one).

    Args:
        cfgs: configs that differ only in per-member keys.
        dirs: the members' run folders, to log their TensorBoard events into as the batch runs
            (None: no live logs).
        work: the batch's work folder, checkpointed into every ``checkpoint.every`` simulated
            seconds and resumed from when it holds a checkpoint (None: no checkpoints).

    Returns:
        (problem, recorder arrays, per-member ``[(status, reason, n_samples, t_diverged)]``
        with a :class:`~mwmr_torch.solvers.Status`, solver stats (with ``member_nfev``, each
        member's evaluations, when stepped per member), wall seconds, the live logs or None).

    Raises:
        Interrupted, KeyboardInterrupt: after the last resumable point's checkpoint is written
            (with ``work``) and the live logs are flushed.
    """
    problem = build(cfgs)
    L, solver, cfg = problem.learner, problem.solver, cfgs[0]
    work = Path(work) if work is not None else None
    ck = Checkpoint.load(work, L.state_dim) if work is not None and (work / FILENAME).exists() else None
    prior = Outcome(ck.state, **ck.extra["outcome"]) if ck is not None else None
    recorder = Recorder(ck.rows if ck else None, problem.optimum)
    session = RunSession(problem, cfg, recorder, ck, checkpoints=work is not None)
    sinks = []
    live = None
    if dirs is not None:
        live = LiveLogs(dirs, cfgs, problem, len(session.times) + 1,
                        (ck.state.t, _counts(prior.samples, len(recorder))) if ck else None)
        sinks.append(live)
    checkpoints = None
    if work is not None:
        checkpoints = CheckpointSink(work, SampleLog(work, ck.chunks if ck else ()), _outcome_so_far)
        sinks.append(checkpoints)
    try:
        out = session.run(sinks, prior=prior)
    except (KeyboardInterrupt, Interrupted):
        last = checkpoints.last if checkpoints is not None else None
        if last is not None:
            session.flush()
            if live is not None:
                live.log(recorder.rows, _counts(last.extra["outcome"]["samples"], last.n_rows))
            last.save(work)
        if live is not None:
            live.close()
        raise
    session.flush()
    fate = [(st, why, 1 + n, td) for st, why, n, td in zip(out.status, out.reason, out.samples, out.t_diverged)]
    if live is not None:
        live.log(recorder.rows, _counts(out.samples, len(recorder)))
    stats = out.state.stats.as_dict() | loop_report(solver, L)
    if out.state.member_nfev is not None:
        stats["member_nfev"] = out.state.member_nfev.tolist()
    return problem, recorder.arrays(), fate, stats, session.wall(), live


def finish_member(run_dir: Path, swept: dict, cfg: dict, problem, arrays, fate, stats, wall, member: int,
                  batch: int, logger: RunLogger, score=None) -> dict:
    """Finish a member's run folder from its batch's samples: trajectory, summary, final
    scalars and hyper-parameters; returns its table row.

    Args:
        run_dir: the member's run folder (holding its config.yaml).
        swept: the member's swept values (its row's first columns).
        cfg: its config.
        problem: the batch's problem (layout and basis of the summary).
        arrays: the batch's recorded arrays.
        fate: the member's ``(status, reason, n_samples, t_diverged)``.
        stats: its solver counters.
        wall: the batch's wall seconds.
        member: its index in the batch.
        batch: the batch size.
        logger: its live logger (every sample logged already).
        score: ``score(run_dir, summary, member arrays) -> {name: value}``, extra final metrics
            (the bench's), or None.
    """
    run_dir = Path(run_dir)
    status, reason, n, t_diverged = fate
    status = status.label
    arrays = {k: v[:n] for k, v in arrays.items()}
    summary = summarize(problem, arrays, status, reason, stats, wall, member=member)
    summary.update({"t_diverged": t_diverged, "batch_size": batch, "swept": swept})
    member_arrays = {k: (v if k == "t" else v[:, member:member + 1]) for k, v in arrays.items()}
    atomic_write(run_dir / "trajectory.npz", lambda fh: np.savez(fh, **member_arrays))  # as train's: uncompressed
    extra = score(run_dir, summary, member_arrays) if score is not None else {}
    # one row per member in the HPARAMS tab of `tensorboard --logdir SWEEP_DIR`
    logger.hparams(applicable(cfg), final_metrics(summary) | {k: v for k, v in extra.items() if isinstance(v, (int, float))},
                   later=EVALUATE_METRICS)
    close_run(logger, summary, int(round(summary["t_final"] * 1000)))
    logger.close()
    write_json(run_dir / "summary.json", summary)
    band = summary.get("error_band") or {}
    return {**swept, "status": status, "error_band_abs_max": band.get("abs_max"),
            "weight_gap_relative": summary["weight_gap_relative"],
            "critic_drift": (summary.get("weight_drift") or {}).get("critic"), "cost": summary["cost"],
            "nfev": stats["nfev"], "wall_seconds": wall, "loop": stats.get("loop"), "batch_size": batch, "run": run_dir.name,
            "reason": reason, **extra}


def run_group(cfgs: list[dict], dirs: list, swept: list[dict], work=None, score=None) -> tuple[list[dict], bool]:
    """One job: simulate a group of compatible members (as one batch), finish each member's
    run folder and return their table rows; when its shared step underflows
    (``solver.step_size: shared``), rerun its members one by one (not checkpointed). Plain
    data in and out, so the job can run in another process or on another machine.

    Args:
        cfgs: the group's configs.
        dirs: the members' run folders (existing, each with its config.yaml).
        swept: each member's swept values.
        work: the batch's work folder (checkpoints, resume, the finished rows), or None.
        score: ``score(b, run_dir, summary, member arrays)`` → a member's extra metrics (a
            picklable function: the bench's scores), or None.

    Returns:
        (one row per member, whether the members were rerun one by one).
    """
    work = Path(work) if work is not None else None
    if work is not None and (work / ROWS).exists():  # done before: its members' folders are finished
        return json.loads((work / ROWS).read_text()), False
    if work is not None:
        work.mkdir(parents=True, exist_ok=True)
    problem, arrays, fate, stats, wall, logs = simulate(cfgs, dirs, work)
    shared = cfgs[0]["solver"].get("step_size") == "shared"  # per member, an underflow stops one member only
    reran = shared and len(cfgs) > 1 and any(f[0] == Status.STEP_UNDERFLOW for f in fate)

    def member_score(b):
        return None if score is None else (lambda run_dir, summary, arr: score(b, run_dir, summary, arr))
    rows = []
    if reran:
        logs.close()
        for b, (c, d) in enumerate(zip(cfgs, dirs)):
            for events in Path(d).glob("events.out.tfevents.*"):  # the batch's stretch, replaced by the member's own
                events.unlink()
            p1, a1, f1, s1, w1, l1 = simulate([c], [d])
            rows.append(finish_member(Path(d), swept[b], c, p1, a1, f1[0], s1, w1, 0, 1, l1.loggers[0], member_score(b)))
    else:
        for b in range(len(cfgs)):
            rows.append(finish_member(Path(dirs[b]), swept[b], cfgs[b], problem, arrays, fate[b], _member_stats(stats, b),
                                      wall, b, len(cfgs), logs.loggers[b], member_score(b)))
    if work is not None:
        write_json(work / ROWS, rows)
        for part in (FILENAME, SAMPLES):  # the finished batch's rows are all it keeps
            (work / part).unlink(missing_ok=True)
    return rows, reran


def _member_stats(stats: dict, b: int) -> dict:
    """Member b's counters: its own evaluations when it stepped alone, the batch's besides."""
    per = stats.get("member_nfev")
    out = {k: v for k, v in stats.items() if k != "member_nfev"}
    if per is not None:
        out["batch_nfev"], out["nfev"] = out["nfev"], per[b]
    return out


__all__ = ["LiveLogs", "finish_member", "run_group", "simulate"]
