"""Fixed-step explicit methods: forward Euler and the classic fourth-order Runge–Kutta."""
from __future__ import annotations

import torch

from .base import RHS, Solver, SolverState, check_compile, remaining
from .tableau import EULER, RK4_TABLEAU


class FixedStep(Solver):
    """Base of fixed-step methods; the last step before ``t_stop`` is shortened to land on it.

    Args:
        dt: step size (s), > 0.
        compile: ``"auto"``, ``True`` or ``False``: whether a batch of one runs through the
            compiled stepping loop (:func:`~mwmr_torch.solvers.compiled.loop_for`).
    """

    def __init__(self, dt: float, compile: bool | str = "auto"):
        super().__init__()
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.dt = float(dt)
        self.compile = check_compile(compile)

    def init(self, f: RHS, t0: float, y0: torch.Tensor) -> SolverState:
        """Start at (t0, y0).

        Args:
            f: right-hand side (not called).
            t0: initial time.
            y0: initial state ``(B, D)``.
        """
        return SolverState(t=float(t0), y=y0, dt=self.dt)

    def step(self, f: RHS, state: SolverState, t_stop: float) -> SolverState:
        """One step of size dt (or less, to land on ``t_stop``).

        Args:
            f: right-hand side.
            state: current state.
            t_stop: time not to step past.
        """
        h, t_new = remaining(state.t, self.dt, t_stop)
        state.y = self.update(f, state.t, state.y, h, state)
        state.t = t_new
        state.stats.n_accepted += 1
        return state


class Euler(FixedStep):
    """Forward Euler, y ← y + h f(t, y).

    Args:
        dt: step size (s).
        compile: as in :class:`FixedStep`.
    """

    tableau = EULER

    def update(self, f: RHS, t: float, y: torch.Tensor, h: float, state: SolverState) -> torch.Tensor:
        """One Euler step.

        Args:
            f: right-hand side.
            t: time.
            y: state ``(B, D)``.
            h: step.
            state: solver state (its counters are updated).
        """
        state.stats.nfev += 1
        return y + h * f(t, y)


class RK4(FixedStep):
    """The classic four-stage Runge–Kutta method (order 4).

    Args:
        dt: step size (s).
        compile: as in :class:`FixedStep`.
    """

    tableau = RK4_TABLEAU

    def update(self, f: RHS, t: float, y: torch.Tensor, h: float, state: SolverState) -> torch.Tensor:
        """One RK4 step.

        Args:
            f: right-hand side.
            t: time.
            y: state ``(B, D)``.
            h: step.
            state: solver state (its counters are updated).
        """
        k1 = f(t, y)
        k2 = f(t + h / 2, y + h / 2 * k1)
        k3 = f(t + h / 2, y + h / 2 * k2)
        k4 = f(t + h, y + h * k3)
        state.stats.nfev += 4
        return y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
