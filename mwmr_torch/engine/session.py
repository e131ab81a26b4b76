"""One run session: a problem from its first sample (or a checkpoint) to its last, with the
samples handed to sinks.

:class:`RunSession` plans the logging and landing times of a config, starts or resumes the
state (the random generators, a trainer's state, the extrapolation points of the interval it
resumes in), decides how its samples are recorded (below), and integrates through the engine
(:func:`~mwmr_torch.engine.simulation.simulate`). At every sample it redraws the points of the
interval the sample begins, records the sample, steps a hidden-layer trainer where the run has
one, and calls its sinks; where a checkpoint is due (every ``checkpoint.every`` simulated
seconds, written where ``checkpoint.seconds`` of wall time passed since the last one
written: a fast run does not write one a few milliseconds after another) it first flushes the
samples it keeps, so that every sink sees each of them before a checkpoint holds it.
``train`` (one run), the batches of ``sweep`` and ``bench`` (:mod:`mwmr_torch.apps.batch`)
each attach their sinks — TensorBoard, checkpoints, a progress bar, live per-member logs — and
read the outcome; none of them integrates by itself.

How samples are recorded follows from the problem, not from the command:

- ``kept``: a batch of one whose right-hand side stays the same between samples: samples are
  kept and evaluated together, up to :data:`FLUSH_SAMPLES` of them or :data:`FLUSH_SECONDS`
  after the last flush (one evaluation per sample was the larger part of a mild run);
- ``by_loop``: redrawn points with a compiled whole-step loop that evaluates the start of its
  every call itself (:func:`~mwmr_torch.engine.simulation.loop_evaluates`): a sample's
  quantities come from that evaluation;
- ``deferred``: redrawn points otherwise (a batch of one): each sample is evaluated at once, its
  derivative is the one the next interval starts from, its conversion and logging are batched;
- ``each``: a trained basis, or a batch of several members: each sample recorded at once.

The recorder (:class:`~mwmr_torch.io.recorder.Recorder`) is passed in: the session lives in
the engine, below the records it fills.
"""
from __future__ import annotations

import math
import time

import torch

from ..core.config import parameter
from ..core.errors import held_signals
from ..solvers.compiled import evaluation_for
from .problem import Problem
from .simulation import Outcome, landing_times, log_times, loop_evaluates, simulate

#: samples kept for one batched evaluation at most, and the longest they wait (TensorBoard
#: follows a run this far behind)
FLUSH_SAMPLES, FLUSH_SECONDS = 256, 1.0


class Sink:
    """What a :class:`RunSession` hands its run to; every hook is optional."""

    def started(self, session: "RunSession") -> None:
        """The state is set (``session.state``, ``session.start``), before the first step.

        Args:
            session: the session.
        """

    def samples(self, session: "RunSession", samples: list[dict]) -> None:
        """Recorded samples, complete (their quantities evaluated), in time order.

        Args:
            session: the session.
            samples: one dict of arrays per sample (:meth:`~mwmr_torch.io.recorder.Recorder.flush`).
        """

    def sampled(self, session: "RunSession", t: float) -> None:
        """A sample was taken at ``t`` (recorded or kept to evaluate later).

        Args:
            session: the session.
            t: its time.
        """

    def scalars(self, session: "RunSession", t: float, values: dict) -> None:
        """Scalars of the run outside the samples (a trainer's loss).

        Args:
            session: the session.
            t: the time.
            values: ``{tag: value}``.
        """

    def after(self, session: "RunSession", i: int, outcome: Outcome, due: bool) -> None:
        """After the sample at ``times[i]``, where the run can be resumed from
        (:func:`~mwmr_torch.engine.simulation.simulate`'s ``after_sample``).

        Args:
            session: the session.
            i: the sample's index.
            outcome: the run so far.
            due: a checkpoint is due here (the kept samples are flushed already). Whether
                to write what the sink holds to disk: ``session.write_due`` (at a checkpoint
                and at least every :data:`FLUSH_SECONDS`).
        """


def resample_points(learner, index: int) -> bool:
    """Redraw the extrapolation points for the interval ending at logging time ``index``
    (when ``resample`` is on); True if the right-hand side changed.

    Args:
        learner: the closed loop (:class:`~mwmr_torch.learning.learner.OnlineActorCritic`).
        index: logging index.
    """
    return learner.extrapolation is not None and learner.extrapolation.at_log_time(index)


class RunSession:
    """A run of ``problem`` (see the module).

    Args:
        problem: the built problem (:func:`~mwmr_torch.engine.problem.build`).
        cfg: its (first member's) config: duration, logging, checkpoint, probing, solver.
        recorder: the :class:`~mwmr_torch.io.recorder.Recorder` the samples go into (a resumed
            run's holds the checkpoint's rows).
        checkpoint: the :class:`~mwmr_torch.io.checkpoint.Checkpoint` to resume from, or None.
        checkpoints: whether checkpoints are taken (their schedule: ``checkpoint.every``); without,
            per-member stepping runs without windows and no checkpoint is ever due.
    """

    def __init__(self, problem: Problem, cfg: dict, recorder, checkpoint=None, checkpoints: bool = True):
        self.problem, self.cfg, self.recorder, self.checkpoint = problem, cfg, recorder, checkpoint
        self.learner, self.solver, self.trainer = problem.learner, problem.solver, problem.trainer
        until = [parameter(cfg, "probing", "until", math.inf)]
        self.times = log_times(cfg["duration"], cfg["logging"]["every"], until)
        self.every, self.write_every = cfg["checkpoint"]["every"], cfg["checkpoint"].get("seconds", 0.0)
        self.lands = landing_times(self.times, until, self.every)
        self.checkpoints = bool(checkpoints)
        # checkpoints come at the end of a window of logging times: at most one interval apart
        self.window = max(1, int(self.every / cfg["logging"]["every"])) if checkpoints else None
        self.lead = self.learner.slices["xr"].stop
        self.changes_rhs = self.trainer is not None or self.learner.redraws_points
        self.mode: str | None = None  # decided at start (by_loop asks the solver which loop it steps)
        self.state, self.start = None, 0
        self.wall_before = checkpoint.wall if checkpoint is not None else 0.0
        self.sinks: list[Sink] = []
        self._wall0 = self._flushed = self._written = self._saved = time.perf_counter()
        self._next_save = None
        #: whether the sinks should put what they hold on disk after this sample: at a checkpoint
        #: and at least every :data:`FLUSH_SECONDS` (one clock for every sink; set before ``after``)
        self.write_due = False

    # the run ---------------------------------------------------------------------------------------

    def begin(self):
        """Start (f at t = 0, the first sample) or resume from the checkpoint; returns the state."""
        L, ck = self.learner, self.checkpoint
        B = self.problem.y0.shape[0]
        if self.changes_rhs and self.trainer is None and B == 1 and \
                loop_evaluates(L, self.solver, self.problem.y0, self.times, lead=self.lead):
            self.mode = "by_loop"
        elif not self.changes_rhs and B == 1:
            self.mode = "kept"
        elif self.trainer is None and B == 1:
            self.mode = "deferred"
        else:
            self.mode = "each"
        if ck is None:
            self.state, self.start = self.solver.init(L, 0.0, self.problem.y0), 0
            self.record(0.0, self.state.y)
        else:
            self.state, self.start = ck.state, ck.next_index
            torch.set_rng_state(ck.rng)
            if ck.extra and "device_rng" in ck.extra and self.state.y.is_cuda:  # the device's generator too
                torch.cuda.set_rng_state(ck.extra["device_rng"], self.state.y.device)
            if self.trainer is not None and ck.extra:
                self.trainer.load_state_dict(ck.extra["trainer"])
            resample_points(L, self.start)  # the points the checkpoint's derivative was taken with
        self._next_save = self.state.t + self.every
        for sink in self.sinks:
            sink.started(self)
        return self.state

    def run(self, sinks: list[Sink], prior: Outcome | None = None) -> Outcome:
        """Integrate to the end (from :meth:`begin`, called here), handing the run to ``sinks``.

        Args:
            sinks: the run's sinks, called in this order.
            prior: a resumed batch's outcome so far (its checkpoint's), or None.

        Returns:
            The engine's :class:`~mwmr_torch.engine.simulation.Outcome`. An interrupt propagates
            (the sinks hold what they had; :meth:`flush` the kept samples before reading them).
        """
        self.sinks = list(sinks)
        with torch.no_grad():
            state = self.begin()
            t0 = float(torch.as_tensor(state.t).max())
            PROGRESS.update(t0=t0, t=t0, duration=float(self.times[-1]) if self.times else t0, wall0=time.monotonic())
            by_loop = self.mode == "by_loop"
            outcome = simulate(self.learner, self.solver, state, self.times, self._on_sample, lead=self.lead,
                               blowup=self.cfg["solver"]["blowup"], start=self.start, changes_rhs=self.changes_rhs,
                               after_sample=self._after_sample, prior=prior, window=self.window, lands=self.lands,
                               evaluated=self._evaluated if by_loop else None)
        self.state = outcome.state
        return outcome

    def wall(self) -> float:
        """Wall seconds of the run so far, a resumed run's earlier stretch included (no arguments)."""
        return self.wall_before + time.perf_counter() - self._wall0

    # samples ---------------------------------------------------------------------------------------

    def record(self, t: float, y: torch.Tensor):
        """Record the sample at ``(t, y)`` as :attr:`mode` says; returns f(t, y) where its
        evaluation gave it (``deferred``), else None.

        Args:
            t: its time.
            y: the state ``(B, D)``.
        """
        rec, L, dy = self.recorder, self.learner, None
        if self.mode == "kept":
            rec.keep(t, y)
        elif self.mode == "by_loop":  # evaluated by the loop's next call, which starts here (_evaluated)
            rec.expect(t, L, y)
            return None
        elif self.mode == "deferred":  # evaluated now (the points change next), recorded with others
            dy = rec.add(t, L, y, evaluation_for(self.solver, L, y), defer=True)
        else:  # one sample at a time: the basis itself changes, or many members
            self._emit([rec.add(t, L, y, evaluation_for(self.solver, L, y))])
            return None
        self.flush_due()
        return dy

    def flush(self) -> None:
        """Evaluate the kept samples and hand them to the sinks (no arguments)."""
        self._flushed = time.perf_counter()
        self._emit(self.recorder.flush(self.learner))

    def flush_due(self) -> None:
        """:meth:`flush` where :data:`FLUSH_SAMPLES` samples wait or :data:`FLUSH_SECONDS` passed (no arguments)."""
        if len(self.recorder.pending) >= FLUSH_SAMPLES or time.perf_counter() - self._flushed > FLUSH_SECONDS:
            self.flush()

    def _emit(self, samples: list[dict]) -> None:
        if samples:
            for sink in self.sinks:
                sink.samples(self, samples)

    # the engine's hooks: a stop signal waits until a hook's sinks are done (core.errors.held_signals)

    @held_signals()
    def _evaluated(self, t, ev) -> None:  # the loop's evaluation at its call's start: the sample's quantities
        if self.recorder.fill(t, ev):
            self.flush_due()

    @held_signals()
    def _on_sample(self, i, t, y, alive):
        PROGRESS["t"] = float(t)
        L = self.learner
        # the points first: a sample is taken with the points of the interval it begins, and its
        # evaluation is then the derivative that interval starts from
        changed = resample_points(L, i + 1)
        dy = self.record(t, y)
        if self.trainer is not None:  # the slow time scale: hidden layers on δ²
            self.trainer.observe(L.task.z(L.unpack(y, "x"), L.unpack(y, "xr")))
            if self.trainer.due(t):
                loss = self.trainer.update(t, y)
                for sink in self.sinks:
                    sink.scalars(self, t, {"basis/bellman_loss": loss})
                changed = True
        for sink in self.sinks:
            sink.sampled(self, t)
        return dy if changed and dy is not None else changed

    @held_signals()
    def _after_sample(self, i, outcome):
        now = time.perf_counter()
        due = self.checkpoints and outcome.state.t >= self._next_save - 1e-9
        if due:  # a checkpoint time: written where checkpoint.seconds passed since the last one written
            self._next_save += self.every
            due = now - self._saved >= self.write_every
        if due:
            self.flush()  # a checkpoint holds every sample up to it
            self._saved = now
        self.write_due = due or now - self._written > FLUSH_SECONDS
        if self.write_due:
            self._written = now
        for sink in self.sinks:
            sink.after(self, i, outcome, due)


#: the latest session of this process: the simulated time it started from (``t0``), has reached
#: (``t``) and ends at (``duration``); what a budgeted bench worker reports to the process that
#: may stop it (:func:`~mwmr_torch.apps.budgeted.budgeted_jobs`)
PROGRESS: dict = {"t0": 0.0, "t": 0.0, "duration": 0.0, "wall0": 0.0}


def seconds_left() -> tuple[float, float, float] | None:
    """The latest session of this process: ``(simulated time reached, its end, wall seconds it
    would still take at its rate so far)``, or None where it has not advanced or has ended; no
    arguments."""
    p = dict(PROGRESS)
    done, left = p["t"] - p["t0"], p["duration"] - p["t"]
    if done <= 0 or left <= 0:
        return None
    return p["t"], p["duration"], (time.monotonic() - p["wall0"]) / done * left


__all__ = ["FLUSH_SAMPLES", "FLUSH_SECONDS", "PROGRESS", "RunSession", "Sink", "resample_points", "seconds_left"]
