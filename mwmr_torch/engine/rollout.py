"""Sampled closed-loop rollouts through the engine: the online learner (:func:`run_learner`) and
a batch of gain sets of any tracking controller (:func:`run_controller`), each sampled on a time
grid with the config's solver; used by ``compare``, the LQR diagnostics and the benchmarks."""
from __future__ import annotations

import math

import numpy as np
import torch

from ..core.config import parameter
from ..solvers import Status, StepSizeUnderflow
from .problem import build
from .simulation import landing_times, simulate


def _sampled(f, solver, y0, t_grid: np.ndarray, lead: int, blowup: float, sample, breaks=(),
             every: float | None = None) -> tuple[dict, object]:
    """The closed loop through the engine, ``sample(y)`` at every time of t_grid (landed on at
    the ``breaks``, the ``every`` grid and the end, as :func:`landing_times`; from dense output
    between): stacked samples ``(T, ...)`` and the engine's outcome."""
    rows = []

    def on_sample(i, t, y, alive):
        rows.append(sample(t, y))
        return False

    with torch.no_grad():
        state = solver.init(f, 0.0, y0)
        rows.append(sample(0.0, state.y))
        times = [float(t) for t in t_grid[1:]]
        out = simulate(f, solver, state, times, on_sample, lead=lead, blowup=blowup, lands=landing_times(times, breaks, every))
    while len(rows) < len(t_grid):  # every member diverged before the end: frozen from there
        rows.append(rows[-1])
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}, out


def run_learner(cfg: dict, t_grid: np.ndarray) -> dict:
    """Online learning run sampled on t_grid: e ``(T, 6)``, τ, τ_r (member 0), its status.

    Args:
        cfg: resolved config.
        t_grid: sample times.
    """
    p = build(cfg)
    L = p.learner

    def sample(t, y):
        ev = L.evaluate(t, y)
        return {"e": ev.z[0, :6].cpu().numpy(), "tau": ev.tau[0].cpu().numpy(), "tau_r": (ev.tau - ev.u)[0].cpu().numpy()}

    out, outcome = _sampled(L, p.solver, p.y0, t_grid, L.slices["xr"].stop, cfg["solver"]["blowup"], sample,
                            [parameter(cfg, "probing", "until", math.inf)], cfg["checkpoint"]["every"])
    out["nfev"], out["status"] = outcome.state.stats.nfev, outcome.status[0]
    return out


def run_controller(controller, problem, t_grid: np.ndarray, batch: int = 1) -> dict:
    """A controller's batched closed loop on the simulated robot, sampled on t_grid, with the
    config's solver: e ``(T, B, 6)``, τ, τ_r, and each gain set's status (a diverged one is
    frozen at its last good sample).

    Args:
        controller: a :class:`~mwmr_torch.controllers.TrackingController` (gains ``(B,)``).
        problem: the built problem (plant, task, initial state, solver).
        t_grid: sample times.
        batch: B, the number of gain sets the controller holds.

    Raises:
        StepSizeUnderflow: a gain set's step underflowed (as a shared step would).
    """
    L = problem.learner
    plant, task = L.plant, L.task
    B = batch
    x0 = problem.y0[:1, L.slices["x"]].expand(B, -1)
    xr0 = problem.y0[:1, L.slices["xr"]].expand(B, -1)
    y0 = torch.cat((x0, xr0, controller.initial_state(B).to(x0)), -1)
    n = x0.shape[-1]

    def rhs(t, y):
        x, xr, c = y[:, :n], y[:, n:2 * n], y[:, 2 * n:]
        tau, dc = controller(t, x, xr, c)
        return torch.cat((plant.dynamics(x, tau), task.reference.h(xr), dc), -1)

    def sample(t, y):
        x, xr, c = y[:, :n], y[:, n:2 * n], y[:, 2 * n:]
        tau, _ = controller(t, x, xr, c)
        return {"e": (x - xr).cpu().numpy(), "tau": tau.cpu().numpy(),
                "tau_r": task.steady_state_control(xr).cpu().numpy()}

    out, outcome = _sampled(rhs, problem.solver, y0, t_grid, 2 * n, problem.configs[0]["solver"]["blowup"], sample)
    for b, status in enumerate(outcome.status):
        if status == Status.STEP_UNDERFLOW:
            dt = outcome.state.dt
            raise StepSizeUnderflow(outcome.t_diverged[b], float(dt[b]) if torch.is_tensor(dt) else float(dt))
    out["nfev"], out["status"] = outcome.state.stats.nfev, outcome.status
    return out
