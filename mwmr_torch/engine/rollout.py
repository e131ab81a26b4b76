"""Closed-loop rollouts through the engine, with the config's solver: the online learner sampled
on a time grid (:func:`run_learner`), a batch of gain sets of any tracking controller
(:func:`run_controller`; both for ``compare``, the LQR diagnostics and the benchmarks), and fixed
feedback laws with the cost (14) integrated beside the plant (:class:`Rollouts`, :func:`rollout`:
what ``evaluate`` and the bench score)."""
from __future__ import annotations

import copy
import math

import numpy as np
import torch
from torch import nn

from ..core.config import parameter
from ..solvers import Status, StepSizeUnderflow
from .problem import build
from .simulation import landing_times, log_times, simulate

#: a frozen rollout has diverged once a plant or reference state passes this many times the
#: start's largest entry (at least 1), judged after every step: it stops there, instead of
#: crawling towards ``solver.blowup`` with ever smaller steps (740 s of nothing, seen)
DIVERGED_SCALE = 100.0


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


def rollout(problem, control, duration: float, cost_cap: float | None = None, cap_is: str = "") -> dict:
    """The plant under a fixed feedback law, through the engine, with the cost (14) and the
    ISE integrated as two more states (so they are exact to the solver's tolerance): samples
    on the run's logging grid for the band. A rollout that diverges stops at once: a state
    past :data:`DIVERGED_SCALE` times the start's (after any step), or a cost past
    ``cost_cap`` (at a sample).

    Args:
        problem: the built problem (plant, task, cost, initial state, solver).
        control: ``control(t, x, xr) -> (u, τ_ff)``, both ``(B, m)``; u is the feedback part.
        duration: seconds.
        cost_cap: the cost at which it has diverged (None: no cap).
        cap_is: what the cap is, for the reason.

    Returns:
        ``{"t", "e", "tau", "cost", "ise", "status", "t_diverged", "reason"}`` (member 0;
        ``cost`` and ``ise`` at the last good sample).
    """
    return Rollouts(problem, control, 1, cost_cap, cap_is).to(duration)[0]


class FrozenPolicy(nn.Module):
    """The actor's feedback (26) with frozen weights, row b the b-th set: ``(u, τ_ff)`` at
    ``(t, x, x_r)``. A module, so that a rollout of it steps through the compiled loop like a
    run (its weights are the per-member tensor of the rows).

    Args:
        learner: the closed loop whose task (z, its model G) and actor (R⁻¹) it uses.
        weights: the frozen Ŵa, one row per law ``(rows, N)``.
        basis: the basis (the learner's by default).
    """

    def __init__(self, learner, weights: torch.Tensor, basis=None):
        super().__init__()
        self.task, self.actor = learner.task, learner.actor
        self.basis = learner.basis if basis is None else basis
        self.register_buffer("Wa", weights.detach().clone())

    def forward(self, t, x, xr):
        """``(u, τ_ff)``, each ``(rows, m)``.

        Args:
            t: the time.
            x: plant states ``(rows, n)``.
            xr: reference states ``(rows, n_r)``.
        """
        z = self.task.z(x, xr)
        _, G, tff = self.task.model(z)
        _, dphi = self.basis.value_and_jacobian(z)
        return self.actor.control(dphi @ G, self.Wa), tff

    def member_tensors(self) -> dict[str, torch.Tensor]:
        """The rows' own tensor: ``{"Wa": (rows, N)}`` (no arguments)."""
        return {"Wa": self.Wa}


class ClosedLoop(nn.Module):
    """The plant under a feedback law, with the cost (14) and the ISE as two more states: the
    right-hand side that :class:`Rollouts` integrates, ``[x | x_r | J | ISE]``. Stepped as a
    module where the law is one (:class:`FrozenPolicy`), so that the compiled loop steps it; with
    a plain function law :class:`Rollouts` steps its ``forward`` eagerly.

    Args:
        learner: the learner whose plant, task and cost it takes.
        control: ``control(t, x, xr) -> (u, τ_ff)``.
        k: the position errors' count (ISE).
    """

    def __init__(self, learner, control, k: int):
        super().__init__()
        self.plant, self.task, self.cost = learner.plant, learner.task, learner.cost
        self.control = control
        self.n, self.nr, self.k = learner.plant.state_dim, learner.task.reference_dim, int(k)

    def forward(self, t, y):
        """``dy/dt`` ``(rows, n + n_r + 2)``.

        Args:
            t: the time (a float or a ``(rows, 1)`` tensor).
            y: ``(rows, n + n_r + 2)``.
        """
        n, nr = self.n, self.nr
        x, xr = y[:, :n], y[:, n:n + nr]
        u, tff = self.control(t, x, xr)
        z = self.task.z(x, xr)
        e = z[:, :self.k]
        gamma, cost = self.cost.discount.reshape(-1)[:1], self.cost
        dJ = torch.exp(-gamma * torch.as_tensor(t, dtype=y.dtype)).reshape(-1) * (cost.state_cost(z) + cost.control_cost(u))
        return torch.cat((self.plant.dynamics(x, u + tff), self.task.reference_rhs(xr), dJ.reshape(-1, 1),
                          (e * e).sum(-1, keepdim=True)), -1)

    def member_tensors(self) -> dict[str, torch.Tensor] | None:
        """The law's per-row tensors (``control.Wa``), or None for a law that has none (no arguments)."""
        get = getattr(self.control, "member_tensors", None)
        return {f"control.{k}": v for k, v in get().items()} if isinstance(self.control, nn.Module) and callable(get) else None


class Rollouts:
    """``rows`` feedback laws rolled out from the problem's start as one batch whose rows take the
    steps each takes alone (per-member steps: a fixed-step method's, or dopri5's with
    ``solver.step_size: per_member``; :func:`batched_rollouts` says whether the problem's solver
    does): a second law costs a fraction of a second rollout. :meth:`to` integrates on to a
    later horizon from where the last one ended (a horizon that doubles goes on from T, the
    steps those of one rollout to 2T, instead of starting again from 0). A row whose state
    diverges stops there (the engine freezes it); one whose cost passes ``cost_cap`` has
    diverged at that sample (its later samples are not kept; with one row, the rollout stops).

    A law that is an ``nn.Module`` (:class:`FrozenPolicy`) steps through the compiled loop where
    the solver's ``compile`` allows (:func:`~mwmr_torch.solvers.compiled.loop_for`; its structure
    is the rollout's own). ``compile`` None takes the config's, but ``auto`` as ``cached``: a
    rollout steps a cached loop where there is one and never compiles one itself (a scoring
    rollout is seconds; the bench's queue compiles them, :mod:`mwmr_torch.apps.precompile`).

    Args:
        problem: the built problem (plant, task, cost, initial state, solver).
        control: ``control(t, x, xr) -> (u, τ_ff)`` on ``rows`` rows (row b: law b); u is the
            feedback part.
        rows: the laws.
        cost_cap: the cost at which a row has diverged (None: no cap).
        cap_is: what the cap is, for a capped row's reason (``"1000× the optimum"``).
        compile: the rollout's ``solver.compile`` (True, False, ``"cached"``), or None (above).
    """

    def __init__(self, problem, control, rows: int, cost_cap: float | None = None, cap_is: str = "",
                 compile=None):
        L = problem.learner
        self.problem, self.control, self.rows, self.cost_cap = problem, control, rows, cost_cap
        self.cap_is = f" ({cap_is})" if cap_is else ""
        self.n, self.nr = L.plant.state_dim, L.task.reference_dim
        nz = L.task.error_dim
        self.k = nz // 2 if self.nr else nz  # the position errors (the whole state for regulation)
        # a law that is not a module steps eagerly: a function's closure is no structure a
        # compiled loop's key could tell from another's
        loop = ClosedLoop(L, control, self.k)
        self.f = loop if isinstance(control, nn.Module) else loop.forward
        self.solver = copy.copy(problem.solver)  # its own compile mode and its own memory of loops
        self.solver.__dict__.pop("_loops", None), self.solver.__dict__.pop("_pending", None)
        mode = getattr(self.solver, "compile", False)
        self.solver.compile = ("cached" if mode == "auto" else mode) if compile is None else compile
        cfg = problem.configs[0]
        self.every, self.blowup = cfg["logging"]["every"], float(cfg["solver"]["blowup"])
        n, nr = self.n, self.nr
        self.y0 = torch.cat((problem.y0[:1, : n + nr], problem.y0.new_zeros(1, 2)), -1).repeat(rows, 1)
        self.bound = min(self.blowup, DIVERGED_SCALE * max(1.0, float(self.y0[0, : n + nr].abs().max())))
        self._start()

    def loop(self) -> str:
        """How the last integration stepped: ``"compiled"`` or ``"eager"`` (no arguments)."""
        from ..solvers.compiled import loop_report

        return loop_report(self.solver, self.f)["loop"] if isinstance(self.f, nn.Module) else "eager"

    def _start(self) -> None:
        """At t = 0: nothing kept but the start's sample."""
        self.capped: dict[int, tuple] = {}  # row: (t, why) where its cost passed the cap
        self.kept: list[list] = [[] for _ in range(self.rows)]
        self.times: list[float] = []
        self.outcome = None
        with torch.no_grad():
            self.state = self.solver.init(self.f, 0.0, self.y0)
            self._record(0.0, self.state.y)

    def _record(self, t, y, alive=None):
        L, n, nr = self.problem.learner, self.n, self.nr
        x, xr = y[:, :n], y[:, n:n + nr]
        u, tff = self.control(t, x, xr)
        e = L.task.z(x, xr)[:, :self.k].cpu().numpy()
        tau, acc = (u + tff).cpu().numpy(), y[:, -2:].cpu().numpy()
        for b in range(self.rows):  # a sample's bookkeeping per row (the right-hand side is batched)
            if b in self.capped or (alive is not None and not bool(alive[b])):
                continue
            self.kept[b].append((t, e[b], tau[b], acc[b]))
            if self.cost_cap is not None and not float(acc[b, 0]) <= self.cost_cap:
                self.capped[b] = (t, f"its cost passed {self.cost_cap:.4g} at t = {t:.6g}{self.cap_is}")
        if self.capped and len(self.capped) == self.rows:
            raise _CostCap

    def to(self, duration: float) -> list[dict]:
        """Integrate on to ``duration`` (≥ the last one's) and score each row there.

        Args:
            duration: seconds.

        Returns:
            One :func:`rollout` dict per row (a row stopped before has its dict of then).
        """
        times = log_times(duration, self.every, [])
        start = len(self.times)
        if times[:start] != self.times:  # a grid that does not extend the last one's: from 0 again
            self._start()
            start = 0
        stopped = self.outcome is not None and all(s.diverged for s in self.outcome.status)
        if start < len(times) and not stopped and len(self.capped) < self.rows:
            with torch.no_grad():
                try:
                    self.outcome = simulate(self.f, self.solver, self.state, times,
                                            lambda i, t, y, alive: self._record(t, y, alive), lead=self.n + self.nr,
                                            blowup=self.bound, lands=landing_times(times, []), start=start,
                                            prior=self.outcome)
                    self.state = self.outcome.state
                except _CostCap:
                    pass
        self.times = times
        return [self._result(b) for b in range(self.rows)]

    def _result(self, b: int) -> dict:
        out = self.outcome
        status, t_div, why = (out.status[b], out.t_diverged[b], out.reason[b]) if out is not None else \
            (Status.COMPLETED, None, None)
        if b in self.capped:
            status, (t_div, why) = Status.BLOWUP, self.capped[b]
        if why and self.bound < self.blowup:  # the rollout's own bound, not the config's
            why = why.replace(f"solver.blowup = {self.bound:g}", f"{DIVERGED_SCALE:g}× the start's ({self.bound:g})")
        t, e, tau, acc = (np.array(c) for c in zip(*self.kept[b]))
        return {"t": t, "e": e, "tau": tau, "cost": float(acc[-1, 0]), "ise": float(acc[-1, 1]),
                "status": status, "t_diverged": t_div, "reason": why}


def batched_rollouts(problem) -> bool:
    """Whether several laws as one :class:`Rollouts` give each law's numbers alone: the solver
    steps each row on its own (not dopri5 with ``solver.step_size: shared``).

    Args:
        problem: the built problem.
    """
    return getattr(problem.solver, "step_size", "per_member") == "per_member"


class _CostCap(Exception):
    """Every row's cost passed its cap: the rollout stops (each row's sample is in ``capped``)."""
