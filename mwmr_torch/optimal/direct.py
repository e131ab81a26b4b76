"""A computed optimum J*_T(x0) where no V* is known: direct optimal control by single shooting.

The problem is the one ``evaluate`` scores a policy on: the simulated plant from the config's
x0 (and its reference), the input τ = u + τ_ff (τ_ff the task's feed-forward, zero for
regulation), and the cost (14) J = ∫₀ᵀ e^{−γt}(λ_M² + eᵀQe + uᵀRu) dt of the feedback part u.
Its minimum over [0, T] bounds every policy's cost over [0, T] from below.

How it is found:

* u = u_stab(z) + v(t): u_stab = −K e is the LQR of the error system linearized at e = 0 (at
  the reference's initial state; the CARE of (A − γI/2, B) for the config's Q, R), so that an
  open-loop-unstable plant does not blow the shooting up. Any input signal is some v, so this
  changes the parametrization, not the problem. Where that CARE has no stabilizing solution,
  u_stab = 0 (said in ``stabilizer``).
* v is piecewise linear between nodes on the steps of a fixed-step RK4 (the project's
  :class:`~mwmr_torch.solvers.RK4`), the cost integrated as one more state; the gradient of
  J(v) by autograd through the steps; minimized by L-BFGS (strong Wolfe line search) from
  v = 0, i.e. from the LQR's own trajectory.
* Convergence is judged twice: L-BFGS stops when the gradient's largest entry is below
  ``GRAD_TOL`` · (1 + J) or J stops changing; then the whole problem is solved again on the
  halved step (warm-started from the coarser v), halving up to ``MAX_HALVINGS`` times until
  two grids' optima agree within ``rtol`` (default 0.1 %). ``cost`` is the finest one's,
  integrated once more on steps halved again (``integration``: the relative change, the RK4
  error of the reported cost).

The reported cost is that of a feasible input, so it is ≥ J*_T up to the integration error,
and within about ``refinement`` of it: a policy's cost / ``cost`` can dip below 1 by that much.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np
import torch

from ..core.values import DTYPE
from ..solvers.base import SolverState
from ..solvers.fixed import RK4

#: L-BFGS stops when max |∂J/∂v| ≤ GRAD_TOL · (1 + J) ...
GRAD_TOL = 1e-6
#: ... or after this many iterations on one grid
MAX_ITERATIONS = 400
#: the default fine step: the horizon over this many intervals, at most DT_MAX (s)
STEPS = 50
DT_MAX = 0.2
#: halvings of the grid, at most, until two grids' optima agree
MAX_HALVINGS = 3
#: ... and at most this over the linearization's fastest rate (so that the coarse grid's RK4,
#: at twice the step, stays accurate on the stabilized loop)
RATE_STEP = 0.5


@dataclass
class DirectOptimum:
    """The result of :func:`direct_optimum`.

    Attributes:
        cost: J of the optimal input found, over [0, horizon] (fine grid, integrated on half steps).
        horizon: T (s).
        dt: the finest grid's step (s); v is linear on each.
        converged: L-BFGS converged on every grid and the last two grids' optima agree within ``rtol``.
        refinement: |J(dt) − J(2·dt)| / J(dt).
        integration: |J on dt/2 − J on dt| / J for the final input (the RK4 error).
        coarse_cost: J on the grid before the finest (2·dt).
        iterations: L-BFGS iterations on each grid, coarsest first.
        stabilizer: what u_stab is.
        K: u_stab's gain ``(m, n_e)`` as a list.
        known: V*(x0) where the problem has a known optimum, else None.
        seconds: wall time.
        note: why it did not converge, when it did not.
    """

    cost: float
    horizon: float
    dt: float
    converged: bool
    refinement: float
    integration: float
    coarse_cost: float
    iterations: list = field(default_factory=list)
    stabilizer: str = ""
    K: list = field(default_factory=list)
    known: float | None = None
    seconds: float = 0.0
    note: str = ""

    def to_json(self) -> dict:
        """The result as plain data."""
        return asdict(self)


def stabilizing_gain(task, cost) -> tuple[torch.Tensor, str, float]:
    """K of u_stab = −K e: the LQR of the task's error dynamics linearized at e = 0, u = 0 (and
    x_r = x_r(0)), for the cost's Q, R and discount; zeros where the CARE fails.

    Args:
        task: the built task (its nominal model F, G).
        cost: the built cost.

    Returns:
        (K ``(m, n_e)``, a one-line description, the linearization's fastest rate: the largest
        |eigenvalue| of A and of A − BK, 1/s).
    """
    from ..controllers.lqr import care, linearization

    ne = task.error_dim
    A, B = linearization(task)
    m = B.shape[-1]
    gamma = float(cost.discount.reshape(-1)[0])
    Q, R = cost.Q.detach().to(DTYPE), cost.R.detach().to(DTYPE)
    try:
        P = care(A.numpy(), B.numpy(), Q.numpy(), R.numpy(), gamma)
    except (ValueError, np.linalg.LinAlgError) as exc:
        K, how = torch.zeros(m, ne, dtype=DTYPE), f"none (the linearization's CARE failed: {exc})"
    else:
        K, how = torch.linalg.solve(R, B.T @ torch.as_tensor(P, dtype=DTYPE)), "the LQR of the linearization at e = 0"
    rate = max(float(torch.linalg.eigvals(M).abs().max()) for M in (A, A - B @ K))
    return K, how, rate


class _Shooting:
    """J(v) of one problem: the plant (and the cost as one more state) stepped by RK4 under
    u = v(t) − K e. The reference does not depend on the input, so its RK4 stage values and
    τ_ff there are computed once per grid, batched, and only the plant is differentiated."""

    def __init__(self, plant, task, cost, K: torch.Tensor, y0: torch.Tensor):
        self.plant, self.task, self.cost, self.K = plant, task, cost, K
        self.n, self.nr, self.ne = plant.state_dim, task.reference_dim, task.error_dim
        self.gamma = float(cost.discount.reshape(-1)[0])
        self.x0 = torch.cat((y0[:1, : self.n], y0.new_zeros(1, 1)), -1)  # (x, J)
        self.xr0 = y0[:1, self.n:self.n + self.nr]
        self._stages: dict = {}

    def reference(self, h: float, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
        """x_r and τ_ff at every RK4 stage of ``steps`` steps of h: ``(steps, 4, n_r)``, ``(steps, 4, m)``."""
        key = (h, steps)
        if key not in self._stages:
            seen = []

            def f(t, xr):
                seen.append(xr)
                return self.task.reference_rhs(xr)

            rk, state, xr = RK4(h), SolverState(t=0.0, y=self.xr0, dt=h), self.xr0
            with torch.no_grad():
                for k in range(steps):
                    xr = rk.update(f, k * h, xr, h, state)
                stages = torch.cat(seen).reshape(steps, 4, self.nr)
                tff = self.task.steady_state_control(stages.reshape(-1, self.nr)).reshape(steps, 4, -1)
            self._stages[key] = (stages, tff)
        return self._stages[key]

    def rhs(self, t: float, y: torch.Tensor, v: torch.Tensor, xr: torch.Tensor, tff) -> torch.Tensor:
        """(ẋ, U) of y = (x, J) ``(1, n + 1)`` at time t under v ``(1, m)``."""
        x = y[:, : self.n]
        z = self.task.z(x, xr)
        u = v - z[:, : self.ne] @ self.K.T
        dJ = self.cost.state_cost(z) + self.cost.control_cost(u)  # (14)
        if self.gamma:
            dJ = math.exp(-self.gamma * t) * dJ
        return torch.cat((self.plant.dynamics(x, u if tff is None else u + tff), dJ.reshape(-1, 1)), -1)

    def __call__(self, v: torch.Tensor, dt: float, substeps: int = 1) -> torch.Tensor:
        """J of the piecewise-linear input through the nodes v ``(N + 1, m)`` (v[k] at k·dt) from
        x0 to T = N·dt, RK4 with ``substeps`` steps per interval."""
        N, h = v.shape[0] - 1, dt / substeps
        if self.nr:
            xr, tff = self.reference(h, N * substeps)
        rk, state, y = RK4(h), SolverState(t=0.0, y=self.x0, dt=h), self.x0
        offsets = (0.0, h / 2, h / 2, h)  # RK4's stage times within a step
        for k in range(N):
            a, b = v[k:k + 1], v[k + 1:k + 2]
            for s in range(substeps):
                stage, i = iter(range(4)), k * substeps + s

                def f(t, y, k=k, a=a, b=b, i=i, s=s, stage=stage):
                    j = next(stage)  # RK4.update calls f once per stage, in order
                    tau = s * h + offsets[j]  # time since the interval's start
                    r, ff = (xr[i, j:j + 1], tff[i, j:j + 1]) if self.nr else (self.xr0, None)
                    return self.rhs(k * dt + tau, y, a + (tau / dt) * (b - a), r, ff)

                y = rk.update(f, k * dt + s * h, y, h, state)
        return y[0, -1]


def _minimize(J_of: _Shooting, v: torch.Tensor, dt: float, max_iter: int,
              progress) -> tuple[torch.Tensor, float, int, bool]:
    """L-BFGS on J(v) from v, in rounds of 20 iterations until converged (the module's rule)."""
    v = v.clone().requires_grad_(True)
    opt = torch.optim.LBFGS([v], lr=1.0, max_iter=20, history_size=20, line_search_fn="strong_wolfe",
                            tolerance_grad=0.0, tolerance_change=0.0)

    def closure():
        opt.zero_grad()
        J = J_of(v, dt)
        J.backward()
        return J

    iterations, last, converged = 0, float("inf"), False
    while iterations < max_iter:
        J = float(opt.step(closure).detach())
        iterations = int(opt.state[v]["n_iter"])
        grad = float(v.grad.abs().max())
        if progress is not None:
            progress(f"  dt {dt:g}: J {J:.10g}  max|∂J/∂v| {grad:.2e}  ({iterations} iterations)")
        if grad <= GRAD_TOL * (1 + abs(J)) or abs(last - J) <= 1e-12 * (1 + abs(J)):
            converged = True
            break
        last = J
    with torch.no_grad():
        J = float(J_of(v.detach(), dt))
    return v.detach(), J, iterations, converged


def _refined(v: torch.Tensor) -> torch.Tensor:
    """The same piecewise-linear input on halved intervals: nodes ``(2N + 1, m)``."""
    out = v.new_empty(2 * v.shape[0] - 1, v.shape[1])
    out[0::2], out[1::2] = v, (v[:-1] + v[1:]) / 2
    return out


def direct_optimum(plant, task, cost, y0: torch.Tensor, horizon: float, dt: float | None = None,
                   rtol: float = 1e-3, max_iter: int = MAX_ITERATIONS,
                   progress: Callable[[str], None] | None = None) -> DirectOptimum:
    """J*_T(x0) by direct single shooting (the module's method).

    Args:
        plant: the simulated plant (its ``dynamics``).
        task: the task (z, the nominal model for the linearization and τ_ff, the reference).
        cost: the cost (14).
        y0: the start ``(1, n + n_r)``: plant state then reference state.
        horizon: T (s), > 0.
        dt: the second grid's step (default: T / 50, at most 0.2 s and 0.5 / the linearization's
            fastest rate); the first grid's is 2·dt, later ones halve it.
        rtol: the agreement asked of two grids' optima.
        max_iter: L-BFGS iterations per grid.
        progress: called with a line per L-BFGS round (None: silent).

    Returns:
        The :class:`DirectOptimum` (``known`` left None: the caller knows whether a V* exists).
    """
    if not horizon > 0:
        raise ValueError(f"the horizon must be positive, got {horizon}")
    start = time.perf_counter()
    K, how, rate = stabilizing_gain(task, cost)
    dt = float(dt) if dt is not None else min(DT_MAX, horizon / STEPS, RATE_STEP / max(rate, 1e-12))
    N = max(1, int(round(horizon / (2 * dt))))
    dt = horizon / (2 * N)  # the fine grid: 2N intervals of dt ending on T
    J_of = _Shooting(plant, task, cost, K, y0[:1].detach().to(DTYPE))
    v, h = torch.zeros(N + 1, K.shape[0], dtype=DTYPE), horizon / N
    v, J_prev, it, ok = _minimize(J_of, v, h, max_iter, progress)
    iterations, fine = [it], ok
    for _ in range(MAX_HALVINGS):
        h /= 2
        v, J, it, ok = _minimize(J_of, _refined(v), h, max_iter, progress)
        iterations.append(it)
        fine = fine and ok
        refinement = abs(J - J_prev) / max(abs(J), 1e-300)
        if refinement <= rtol or not fine:
            break
        J_prev = J
    with torch.no_grad():
        J_half = float(J_of(v, h, substeps=2))
    integration = abs(J_half - J) / max(abs(J), 1e-300)
    converged = fine and refinement <= rtol
    note = "" if converged else (
        f"the last two grids' optima differ by {refinement:.2g} (> {rtol:g}) at dt {h:.4g}: a finer --dt is needed"
        if fine else f"L-BFGS did not converge in {max_iter} iterations at dt {h:.4g}")
    return DirectOptimum(cost=J_half, horizon=float(horizon), dt=h, converged=converged, refinement=refinement,
                         integration=integration, coarse_cost=J_prev, iterations=iterations, stabilizer=how,
                         K=K.tolist(), seconds=time.perf_counter() - start, note=note)


__all__ = ["DirectOptimum", "direct_optimum", "stabilizing_gain"]
