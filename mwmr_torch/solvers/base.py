"""Common pieces of the ODE steppers: state, statistics, errors, and the stepping loop."""
from __future__ import annotations

import abc
import enum
from dataclasses import dataclass, field
from typing import Callable

import torch
from torch import nn

from ..core.errors import StateBlowUp, StepSizeUnderflow  # noqa: F401 - its home, re-exported

#: A right-hand side ``f(t, y) -> dy/dt`` on batched ``(B, D)`` states; ``t`` is a float, or
#: a ``(B, 1)`` tensor of member times when a batch is stepped per member.
RHS = Callable[[float, torch.Tensor], torch.Tensor]


class Status(enum.IntEnum):
    """How an integration ended for one batch member (as torchode's status codes or
    diffrax's RESULTS)."""

    COMPLETED = 0
    NON_FINITE = 1      #: diverged: a non-finite value in the state
    BLOWUP = 2          #: diverged: a plant or reference state entry above ``solver.blowup``
    STEP_UNDERFLOW = 3  #: diverged: the adaptive step fell below ``min_step``
    INTERRUPTED = 4     #: stopped from outside (Ctrl-C, SIGTERM, a full disk); resumable

    @property
    def diverged(self) -> bool:
        """Whether the member diverged (no arguments)."""
        return self in (Status.NON_FINITE, Status.BLOWUP, Status.STEP_UNDERFLOW)

    @property
    def label(self) -> str:
        """``completed``, ``diverged`` or ``interrupted``, as summary.json writes it (no arguments)."""
        return "diverged" if self.diverged else self.name.lower()


#: a stepping loop's row flag for a row that reached its time (landed on ``t_end``, or with
#: dense output stepped past ``t_cross``). The other flags are 0 (still stepping) and the
#: :class:`Status` that stopped the row (``NON_FINITE``, ``BLOWUP``, ``STEP_UNDERFLOW``): one
#: code set for the compiled loop, per-member stepping and :func:`judge`.
LANDED = -1

#: a row flag of a loop that samples from dense output several times per call: the next step
#: would pass more logging times than the loop interpolates at per step
#: (:attr:`~mwmr_torch.solvers.compiled.SteppingLoop.per_step`); the row stopped *before* that
#: step (nothing of it counted), for the caller to take it eagerly
WIDE = -2


def judge(y: torch.Tensor, lead: int, blowup: float) -> torch.Tensor:
    """The one divergence criterion of the package, per member and branch-free:
    ``Status.NON_FINITE`` (1) where the state holds a non-finite value, ``Status.BLOWUP`` (2)
    where an entry of its first ``lead`` columns (the plant
    and reference states) exceeds ``blowup`` in magnitude, else 0; ``(B,)`` int64. Weights
    and Γ may legitimately be large, so only the leading block is bounded.

    Args:
        y: states ``(B, D)``.
        lead: columns of the plant and reference states.
        blowup: largest admissible magnitude there.
    """
    nonfinite = ~torch.isfinite(y.sum(-1))
    big = y[:, :lead].abs().amax(-1) > blowup if lead else torch.zeros_like(nonfinite)
    return torch.where(nonfinite, int(Status.NON_FINITE), torch.where(big, int(Status.BLOWUP), 0))


def verdict(code: int, y: torch.Tensor, lead: int, blowup: float, t: float) -> str:
    """The reason text of a :func:`judge` code for one member.

    Args:
        code: ``Status.NON_FINITE`` or ``Status.BLOWUP``.
        y: the member's state ``(D,)``.
        lead: as in :func:`judge`.
        blowup: as in :func:`judge`.
        t: the time it was found.
    """
    if code == Status.NON_FINITE:
        return f"non-finite state at t = {t:.6g}"
    peak = float(y[:lead].abs().max())
    return f"plant state magnitude {peak:.3g} exceeded solver.blowup = {blowup:g} at t = {t:.6g}"


@dataclass
class SolverStats:
    """Counters of one integration.

    Attributes:
        nfev: right-hand-side evaluations.
        n_accepted: accepted steps.
        n_rejected: rejected steps (adaptive methods).
    """

    nfev: int = 0
    n_accepted: int = 0
    n_rejected: int = 0

    def as_dict(self) -> dict:
        """The counters as a plain dict (no arguments)."""
        return {"nfev": self.nfev, "n_accepted": self.n_accepted, "n_rejected": self.n_rejected}


@dataclass
class SolverState:
    """Where an integration stands.

    Attributes:
        t: current time.
        y: current state ``(B, D)``.
        dt: step size to try next.
        f: dy/dt at (t, y), kept by first-same-as-last methods (else None).
        stats: the counters so far.
        active: members still integrated ``(B,)`` bool (None: all); per-member stepping
            skips the others.
        stopped: ``{member: (time, reason, Status)}`` of the members per-member stepping stopped.
        member_nfev: evaluations per member ``(B,)`` (per-member stepping; else None).
        dense: the last accepted step's interpolant
            (:class:`~mwmr_torch.solvers.dense.DenseStep`) where the step was asked to keep it,
            else None; after a sample the engine leaves the samples still inside that step
            (:class:`~mwmr_torch.solvers.dense.KeptSamples`: what a checkpoint keeps).
    """

    t: float
    y: torch.Tensor
    dt: float | torch.Tensor
    f: torch.Tensor | None = None
    stats: SolverStats = field(default_factory=SolverStats)
    active: torch.Tensor | None = None
    stopped: dict = field(default_factory=dict)
    member_nfev: torch.Tensor | None = None
    dense: object = None

    def snapshot(self) -> "SolverState":
        """A copy to keep (a checkpoint's) of what the steppers change in place: the counters,
        the active members, the stopped ones and their evaluations; the tensors ``y``, ``dt``
        and ``f`` (and the interpolant ``dense``) are replaced, never written, by a step, so they
        are shared (no arguments)."""
        return SolverState(t=self.t, y=self.y, dt=self.dt, f=self.f, stats=SolverStats(**self.stats.as_dict()),
                           active=None if self.active is None else self.active.clone(), stopped=dict(self.stopped),
                           member_nfev=None if self.member_nfev is None else self.member_nfev.clone(), dense=self.dense)


#: the default ``solver.compile_budget`` (the config's default too): a compile still running
#: after this many seconds is stopped, noted (``.failed``) and the run steps eagerly
COMPILE_BUDGET = 240.0


class Solver(nn.Module, abc.ABC):
    """A one-step method driven step by step: ``state = init(f, t0, y0)``, then
    ``state = step(f, state, t_stop)`` (one accepted step, never past ``t_stop``) or
    ``state = advance(f, state, t_end)`` (as many steps as it takes to land on ``t_end``)."""

    @abc.abstractmethod
    def init(self, f: RHS, t0: float, y0: torch.Tensor) -> SolverState:
        """Start an integration.

        Args:
            f: right-hand side.
            t0: initial time.
            y0: initial state ``(B, D)``.
        """

    @abc.abstractmethod
    def step(self, f: RHS, state: SolverState, t_stop: float) -> SolverState:
        """Take one accepted step, ending at or before ``t_stop``.

        Args:
            f: right-hand side.
            state: current state.
            t_stop: time not to step past.
        """

    #: the method's tableau (:mod:`~mwmr_torch.solvers.tableau`), for the compiled loop
    tableau = None
    #: ``True``, ``False``, ``"auto"`` or ``"cached"`` (see :func:`~mwmr_torch.solvers.compiled.loop_for`)
    compile = False
    #: the compiled loop's body: ``"auto"``, ``"stage"`` or ``"step"`` (see :func:`~mwmr_torch.solvers.compiled.loop_for`)
    loop = "auto"
    #: seconds a compile of the loop may take (see :func:`~mwmr_torch.solvers.compiled.compiled_loop`)
    compile_budget = COMPILE_BUDGET
    #: samples between landing times from the method's dense output (``solver.dense_output``;
    #: off by default: fewer evaluations, not less time yet, docs/PERFORMANCE.md)
    dense_output = False

    @property
    def interpolates(self) -> bool:
        """Whether samples may come from dense output: ``dense_output`` is on and the method
        has a continuous extension (dopri5's; the fixed-step methods land on every sample)."""
        return bool(self.dense_output) and self.tableau is not None and self.tableau.dense is not None

    def advance(self, f: RHS, state: SolverState, t_end: float, monitor=None) -> SolverState:
        """Step until ``t_end`` is reached exactly.

        Args:
            f: right-hand side.
            state: current state.
            t_end: time to reach.
            monitor: optional ``monitor(state) -> str | None`` called after every accepted
                step; a returned reason stops the integration with :class:`StateBlowUp`.
        """
        while state.t < t_end:
            state = self.step(f, state, t_end)
            if monitor is not None:
                reason = monitor(state)
                if reason:
                    raise StateBlowUp(state.t, reason)
        return state


def check_compile(value) -> bool | str:
    """A solver's ``compile`` setting: ``True``, ``False``, ``"auto"`` or ``"cached"``, else a
    ``ValueError``.

    Args:
        value: the ``compile`` setting.
    """
    if value is True or value is False or value in ("auto", "cached"):
        return value
    raise ValueError(f"compile must be true, false, auto or cached, got {value!r}")


def check_loop(value) -> str:
    """A solver's ``loop`` setting: ``"auto"``, ``"stage"`` or ``"step"``, else a ``ValueError``.

    Args:
        value: the ``loop`` setting.
    """
    if value in ("auto", "stage", "step"):
        return value
    raise ValueError(f"loop must be auto, stage or step, got {value!r}")


def remaining(t: float, dt: float, t_stop: float) -> tuple[float, float]:
    """The step to take from t with a wish dt, landing on t_stop when within 1e-9·dt.

    Args:
        t: current time.
        dt: desired step.
        t_stop: time not to step past.

    Returns:
        (step, new time).
    """
    left = t_stop - t
    if left <= dt * (1 + 1e-9):
        return left, t_stop
    return dt, t + dt
