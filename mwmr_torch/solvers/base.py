"""Common pieces of the ODE steppers: state, statistics, errors, and the stepping loop."""
from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Callable

import torch
from torch import nn

#: A right-hand side ``f(t, y) -> dy/dt`` on batched ``(B, D)`` states; ``t`` is a float, or
#: a ``(B, 1)`` tensor of member times when a batch is stepped per member.
RHS = Callable[[float, torch.Tensor], torch.Tensor]


class StepSizeUnderflow(RuntimeError):
    """The adaptive step size fell below ``min_step`` (the solution is likely blowing up).

    Args:
        t: time where it happened.
        dt: the step size that was refused.
    """

    def __init__(self, t: float, dt: float):
        super().__init__(f"step size {dt:.3g} fell below the minimum at t = {t:.6g}")
        self.t, self.dt = t, dt


class StateBlowUp(RuntimeError):
    """A step's monitor found the state unusable (non-finite, or beyond a bound).

    Args:
        t: time of the step.
        reason: the monitor's reason.
    """

    def __init__(self, t: float, reason: str):
        super().__init__(f"{reason} at t = {t:.6g}")
        self.t, self.reason = t, reason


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
        stopped: ``{member: (time, reason)}`` of the members per-member stepping stopped.
        member_nfev: evaluations per member ``(B,)`` (per-member stepping; else None).
    """

    t: float
    y: torch.Tensor
    dt: float | torch.Tensor
    f: torch.Tensor | None = None
    stats: SolverStats = field(default_factory=SolverStats)
    active: torch.Tensor | None = None
    stopped: dict = field(default_factory=dict)
    member_nfev: torch.Tensor | None = None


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
