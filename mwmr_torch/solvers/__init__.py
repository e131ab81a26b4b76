"""Our own batched torch ODE steppers: Euler, RK4 and adaptive Dormand–Prince 5(4)."""
from .base import (
    LANDED,
    RHS,
    WIDE,
    Solver,
    SolverState,
    SolverStats,
    StateBlowUp,
    Status,
    StepSizeUnderflow,
    check_loop,
    judge,
    verdict,
)
from .dopri5 import Dopri5
from .fixed import RK4, Euler, FixedStep


def make_solver(method: str, dt: float | None = None, rtol: float = 1e-6, atol: float = 1e-8,
                max_step: float = float("inf"), min_step: float = 1e-10, compile: bool | str = "auto",
                step_size: str = "per_member", loop: str = "auto") -> Solver:
    """Build a solver by name.

    Args:
        method: ``"euler"``, ``"rk4"`` or ``"dopri5"``.
        dt: the step (fixed-step methods, required) or the first step (dopri5, optional).
        rtol: relative tolerance (dopri5).
        atol: absolute tolerance (dopri5).
        max_step: largest step (dopri5).
        min_step: smallest step before :class:`StepSizeUnderflow` (dopri5).
        compile: ``"auto"``, ``True``, ``False`` or ``"cached"`` (a cached loop only, never a
            compile): the compiled stepping loop for a batch of
            one (every method; :func:`~mwmr_torch.solvers.compiled.loop_for`), and with ``True`` the
            compiled trial step of a larger batch (dopri5).
        step_size: ``"per_member"`` (each batch member its own steps) or ``"shared"``
            (dopri5; fixed-step methods share their step).
        loop: the compiled loop's body: ``"step"`` (a whole step per iteration: about twice the
            compile, 1.6–2× faster runs), ``"stage"`` (a stage per iteration) or ``"auto"``
            (:func:`~mwmr_torch.solvers.compiled.loop_for`).
    """
    if method == "euler":
        solver = Euler(dt, compile)
    elif method == "rk4":
        solver = RK4(dt, compile)
    elif method == "dopri5":
        solver = Dopri5(rtol=rtol, atol=atol, dt=dt, max_step=max_step, min_step=min_step, compile=compile,
                        step_size=step_size)
    else:
        raise ValueError(f"unknown solver method {method!r}")
    solver.loop = check_loop(loop)
    return solver


__all__ = ["LANDED", "WIDE", "RHS", "Solver", "SolverState", "SolverStats", "StateBlowUp", "Status", "StepSizeUnderflow", "judge",
           "verdict", "Dopri5", "RK4", "Euler",
           "FixedStep", "make_solver"]
