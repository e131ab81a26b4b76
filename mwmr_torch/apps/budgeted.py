"""Jobs on worker processes with a wall-clock budget (a bench's ``budget``): each worker takes
job after job and reports its run's progress; a job past its budget, or one that at its rate
would run far past it, is stopped with its worker, which is replaced.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

from ..core.registry import one_line
from ..core.threads import job_threads, local_workers
from .jobs import _finished_first, _worker, run_job, worker_context


def _serve(inbox, outbox, threads: int) -> None:
    """A budgeted worker: job after job from ``inbox`` (None: stop), each one's
    ``(g, kind, value)`` into ``outbox``."""
    import threading

    from ..engine.session import PROGRESS, seconds_left

    _worker(threads)
    running = [None]

    def report():  # the running job's progress, for the parent's projection (``(g, "progress", …)``)
        while True:
            time.sleep(PROGRESS_EVERY)
            g, left = running[0], seconds_left()
            if g is not None and left is not None:
                outbox.put((g, "progress", left))

    threading.Thread(target=report, daemon=True, name="mwmr-torch-progress").start()
    while True:
        item = inbox.get()
        if item is None:
            return
        g, job = item
        PROGRESS.update(t0=0.0, t=0.0, duration=0.0)
        running[0] = g
        try:
            result = (g, "ok", run_job(job))
        except BaseException as exc:  # noqa: BLE001 - reported as the batch's rows
            result = (g, "error", one_line(exc))
        running[0] = None
        outbox.put(result)


#: seconds between a budgeted worker's progress reports
PROGRESS_EVERY = 2.0
#: a budgeted job is stopped early where, after this fraction of its budget, it would need more
#: than :data:`PROJECTED_OVER` budgets at its rate so far (it would only be stopped later)
PROJECT_AFTER = 0.25
PROJECTED_OVER = 4.0


@dataclass(frozen=True)
class Stopped:
    """A budgeted job that was stopped (:func:`budgeted_jobs`).

    Args:
        seconds: the wall seconds it had run.
        why: why, as the end of a sentence about its batch (its budget spent, or a projection
            far past it).
    """

    seconds: float
    why: str


class _Budgeted:
    """One worker process of :func:`budgeted_jobs` and the job it runs (``g``, its deadline)."""

    def __init__(self, ctx, threads: int):
        self.inbox, self.outbox = ctx.Queue(), ctx.Queue()
        self.proc = ctx.Process(target=_serve, args=(self.inbox, self.outbox, threads), daemon=True)
        self.proc.start()
        self.g, self.deadline = None, None

    def take(self, g: int, job: dict, budget: float) -> None:
        self.g, self.budget, self.started = g, budget, time.monotonic()
        self.deadline, self.progress = self.started + budget, None
        self.inbox.put((g, job))

    def ended(self):
        """``(g, result, lost)`` once its job ended — a result or ``"error: …"``, or, with ``lost``
        (the process is gone or must be stopped), ``"error: …"`` of a dead process or a
        :class:`Stopped` (past its budget, or early: at its rate it would run far past it) — else
        None."""
        import queue as queues

        while True:  # read before join: a large result blocks the child's exit until it is read
            try:
                g, kind, value = self.outbox.get_nowait()
            except queues.Empty:
                break
            if kind == "progress":
                if g == self.g:
                    self.progress = value
                continue
            self.g = None
            return g, value if kind == "ok" else f"error: {value}", False
        if not self.proc.is_alive() and self.outbox.empty():
            return self.g, f"error: the batch's process died (exit code {self.proc.exitcode})", True
        now = time.monotonic()
        if now > self.deadline:
            return self.g, Stopped(self.budget, f"ran past the budget of {self.budget:g} s and was stopped"), True
        if self.progress is not None and now - self.started >= PROJECT_AFTER * self.budget:
            t, duration, left = self.progress
            need = now - self.started + left
            if need > PROJECTED_OVER * self.budget:
                return self.g, Stopped(now - self.started, (
                    f"was stopped after {now - self.started:.0f} s at t = {t:.3g} s of {duration:g} s: at that rate it "
                    f"would take ~{need:.0f} s, over {PROJECTED_OVER:g}x the budget of {self.budget:g} s")), True
        return None

    def stop(self) -> None:
        if self.proc.is_alive():
            self.proc.terminate()
        self.proc.join()


def budgeted_jobs(jobs: list[dict], log, budget: float, workers: int | None = None):
    """The jobs on ``workers`` worker processes (:func:`~mwmr_torch.apps.jobs.worker_context`),
    each job stopped after ``budget`` wall seconds: yields ``(g, result)``, ``(g, Stopped(…))`` or
    ``(g, "error: …")`` as each ends. A worker takes job after job (a bench's cells are short: a
    process started per cell cost its torch import each time); one whose job ran past the budget,
    or died, is stopped and replaced. A job that, after a quarter of its budget
    (:data:`PROJECT_AFTER`), would need more than four budgets (:data:`PROJECTED_OVER`) at the rate
    its run has advanced so far (reported by the worker every :data:`PROGRESS_EVERY` s) is stopped
    then: its :class:`Stopped` says when and how long it would have taken (a stiff cell crawling at
    tiny steps used its whole budget for nothing). Jobs are taken in
    :func:`~mwmr_torch.apps.jobs.run_order`.

    Args:
        jobs: the jobs.
        log: where progress lines go.
        budget: wall seconds a job may take.
        workers: processes at once (None: :func:`~mwmr_torch.core.threads.local_workers`).
    """
    ctx = worker_context(parents=False)
    threads = job_threads()
    waiting = yield from _finished_first(jobs)
    pool = [_Budgeted(ctx, threads) for _ in range(min(max(1, workers or local_workers()), len(waiting)))]
    try:
        while waiting or any(w.g is not None for w in pool):
            for w in pool:
                if w.g is None and waiting:
                    g = waiting.pop(0)
                    log(f"group {g + 1}/{len(jobs)}: {len(jobs[g]['cfgs'])} member(s)")
                    w.take(g, jobs[g], budget)
            ended = None
            for i, w in enumerate(pool):
                got = w.g is not None and w.ended()
                if got:
                    g, result, lost = got
                    ended = g, result
                    if lost:  # its process is stopped (or gone): a fresh one for the jobs to come
                        if isinstance(result, Stopped):
                            log(f"group {g + 1}/{len(jobs)}: {result.why}")
                        w.stop()
                        w.g = None
                        if waiting:
                            pool[i] = _Budgeted(ctx, threads)
                    break
            if ended is None:
                time.sleep(0.05)
                continue
            yield ended
        for w in pool:
            w.inbox.put(None)
    finally:
        for w in pool:
            w.stop()


__all__ = ["PROGRESS_EVERY", "PROJECTED_OVER", "PROJECT_AFTER", "Stopped", "budgeted_jobs"]
