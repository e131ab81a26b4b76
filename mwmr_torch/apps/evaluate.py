"""``mwmr-torch evaluate RUN_DIR``: the policy a run learned, judged on its own.

The run's final actor Ŵa is frozen (no learning, no probing) and rolled out through the
engine on the run's simulated plant (its slip), reference and initial state; for tracking
runs on the Mecanum robot the LQR of the linearized error system for the run's (Q, R) runs
under the same conditions. Both are scored by the cost (14),
J = ∫₀ᵀ e^{−γt}(λ_M² + eᵀQe + uᵀRu) dt with u the feedback part of the input (τ = u + τ_r),
integrated with the plant (band: max |e_q| over the last third of the logging grid; ise:
∫‖e_q‖² dt; peak_tau: max |τ| over the run), and ``RUN_DIR/evaluation.json`` gets
``{"learned": {cost, band, ise, peak_tau},
"optimal": {cost, source, horizon, …}, "ratio": learned cost / optimal cost, "lqr": {…}, "lqr_ratio": learned cost / LQR
cost}`` (the LQR's for Mecanum tracking), also attached to the run's TensorBoard log.

Where no V* is known, the optimum is computed (``source: computed``): J*_T(x0) over the
rollout's own horizon T by direct shooting (:mod:`mwmr_torch.apps.optimum`, cached), so that
``ratio`` compares the frozen actor's cost over [0, T] with the least any input can cost
over [0, T] (≥ 1 up to the optimum's ``refinement``).

Where the problem has a known optimum (:mod:`mwmr_torch.optimal.known`: a plant's
``optimal_value``, or a linear plant's CARE), the evaluation gets ``"optimal": {cost: V*(x0),
source: known, of, horizon, note}`` and ``ratio`` is the learned cost / V*(x0). That cost is undiscounted
and over a horizon long enough that the state has settled: the run's duration (or
``--duration``), doubled (at most :data:`MAX_DOUBLINGS` times) until what V* says is left
from the final state, V*(x(T)), is below :data:`SETTLED` · V*(x0); ``horizon`` and
``tail`` (V*(x(T))/V*(x0)) are reported. A policy with J < V* would mean a wrong evaluator
(or a wrong V*): the bench checks ratio ≥ 0.999.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..controllers import LQRController
from ..core.config import load
from ..engine.problem import build
from ..engine.simulation import landing_times, log_times, simulate
from ..io.rundir import write_json
from ..solvers import Status
from .compare import trained_basis
from .report import RunFolderError

#: the rollout is long enough when V*(x(T)) ≤ SETTLED · V*(x0)
SETTLED = 1e-9
MAX_DOUBLINGS = 3

#: a frozen rollout has diverged once a plant or reference state passes this many times the
#: start's largest entry (at least 1), judged after every step: it stops there, instead of
#: crawling towards ``solver.blowup`` with ever smaller steps (740 s of nothing, seen)
DIVERGED_SCALE = 100.0

#: ... or once its cost passes this many times the optimum's V*(x0), where one is known
COST_CAP = 1000.0


def rollout(problem, control, duration: float, cost_cap: float | None = None) -> dict:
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

    Returns:
        ``{"t", "e", "tau", "cost", "ise", "status", "t_diverged", "reason"}`` (member 0;
        ``cost`` and ``ise`` at the last good sample).
    """
    return Rollouts(problem, control, 1, cost_cap).to(duration)[0]


class Rollouts:
    """``rows`` feedback laws rolled out from the problem's start as one batch whose rows take the
    steps each takes alone (per-member steps: a fixed-step method's, or dopri5's with
    ``solver.step_size: per_member``; :func:`batched_rollouts` says whether the problem's solver
    does): a second law costs a fraction of a second rollout. :meth:`to` integrates on to a
    later horizon from where the last one ended (a horizon that doubles goes on from T, the
    steps those of one rollout to 2T, instead of starting again from 0). A row whose state
    diverges stops there (the engine freezes it); one whose cost passes ``cost_cap`` has
    diverged at that sample (its later samples are not kept; with one row, the rollout stops).

    Args:
        problem: the built problem (plant, task, cost, initial state, solver).
        control: ``control(t, x, xr) -> (u, τ_ff)`` on ``rows`` rows (row b: law b); u is the
            feedback part.
        rows: the laws.
        cost_cap: the cost at which a row has diverged (None: no cap).
    """

    def __init__(self, problem, control, rows: int, cost_cap: float | None = None):
        L = problem.learner
        self.problem, self.control, self.rows, self.cost_cap = problem, control, rows, cost_cap
        self.n, self.nr = L.plant.state_dim, L.task.reference_dim
        nz = L.task.error_dim
        self.k = nz // 2 if self.nr else nz  # the position errors (the whole state for regulation)
        self.gamma = L.cost.discount.reshape(-1)[:1]
        cfg = problem.configs[0]
        self.every, self.blowup = cfg["logging"]["every"], float(cfg["solver"]["blowup"])
        n, nr = self.n, self.nr
        self.y0 = torch.cat((problem.y0[:1, : n + nr], problem.y0.new_zeros(1, 2)), -1).repeat(rows, 1)
        self.bound = min(self.blowup, DIVERGED_SCALE * max(1.0, float(self.y0[0, : n + nr].abs().max())))
        self._start()

    def _start(self) -> None:
        """At t = 0: nothing kept but the start's sample."""
        self.capped: dict[int, tuple] = {}  # row: (t, why) where its cost passed the cap
        self.kept: list[list] = [[] for _ in range(self.rows)]
        self.times: list[float] = []
        self.outcome = None
        with torch.no_grad():
            self.state = self.problem.solver.init(self._rhs, 0.0, self.y0)
            self._record(0.0, self.state.y)

    def _rhs(self, t, y):
        L, n, nr = self.problem.learner, self.n, self.nr
        task, cost = L.task, L.cost
        x, xr = y[:, :n], y[:, n:n + nr]
        u, tff = self.control(t, x, xr)
        z = task.z(x, xr)
        e = z[:, :self.k]
        dJ = torch.exp(-self.gamma * torch.as_tensor(t, dtype=y.dtype)).reshape(-1) * (cost.state_cost(z) + cost.control_cost(u))
        return torch.cat((L.plant.dynamics(x, u + tff), task.reference_rhs(xr), dJ.reshape(-1, 1),
                          (e * e).sum(-1, keepdim=True)), -1)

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
                self.capped[b] = (t, f"its cost passed {self.cost_cap:.4g} at t = {t:.6g} ({COST_CAP:g}× the optimum)")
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
                    self.outcome = simulate(self._rhs, self.problem.solver, self.state, times,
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
    """Whether :func:`rollouts` of several laws give each law's numbers alone: the solver
    steps each row on its own (not dopri5 with ``solver.step_size: shared``).

    Args:
        problem: the built problem.
    """
    return getattr(problem.solver, "step_size", "per_member") == "per_member"


class _CostCap(Exception):
    """Every row's cost passed its cap: the rollout stops (each row's sample is in ``capped``)."""


def _scores(r: dict) -> dict:
    late = r["t"] >= r["t"][-1] * 2 / 3 - 1e-9
    out = {"cost": r["cost"], "band": float(np.abs(r["e"][late]).max()), "ise": r["ise"],
           "peak_tau": float(np.abs(r["tau"]).max()), "status": r["status"].label, "t_final": float(r["t"][-1]),
           "e_final": r["e"][-1].tolist()}
    if r["status"].diverged:
        out.update(cost=float("inf"), t_diverged=r["t_diverged"], reason=r.get("reason"))
    return out


def evaluate(run_dir: str | Path, duration: float | None = None, lqr: bool | None = None,
             progress: Callable[[str], None] | None = None, optimum: bool = True) -> dict:
    """Roll out a finished run's frozen actor (and the LQR) and write ``evaluation.json``.

    Args:
        run_dir: a completed run folder.
        duration: seconds to roll out (the run's duration by default).
        lqr: compare with the LQR (None: for Mecanum tracking runs, where it exists).
        progress: called with the computed optimum's progress lines, where one is computed.
        optimum: compute the optimum where no V* is known (False: the learned policy and the LQR
            alone, no ``optimal`` and no ``ratio``; minutes saved on long tracking runs).

    Returns:
        The evaluation (as written to ``RUN_DIR/evaluation.json``).

    Raises:
        RunFolderError: not a completed run folder, a bad duration, or the LQR asked for a
            run that is not Mecanum tracking.
    """
    run_dir = Path(run_dir)
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        raise RunFolderError(f"{run_dir} has no readable summary.json: is it a run folder?") from None
    if summary.get("status") != "completed":
        raise RunFolderError(f"{run_dir} is {summary.get('status')}: evaluate needs a completed run")
    cfg = load(run_dir / "config.yaml")
    T = float(duration if duration is not None else cfg["duration"])
    if not T > 0:
        raise RunFolderError(f"--duration must be positive, got {T:g}")
    mecanum = cfg["plant"]["kind"] == "mecanum3" and cfg["task"]["kind"] == "tracking"
    if lqr and not mecanum:
        raise RunFolderError(f"{run_dir} is not a tracking run of the Mecanum robot: it has no LQR of the "
                             "linearized error system to compare with")
    problem = build(dict(cfg, duration=T))
    basis = trained_basis(run_dir, problem.learner.basis).to(problem.y0)
    Wa = torch.as_tensor(summary["actor_weights"]).to(problem.y0).reshape(-1)
    if problem.optimum is not None:
        out = {"run": run_dir.name, **optimal_scores(problem, Wa, T, basis)}
    elif optimum:
        out = {"run": run_dir.name, **computed_scores(problem, Wa, T, basis, progress)}
    else:
        out = {"run": run_dir.name, "duration": T, "learned": policy_scores(problem, Wa, T, basis)}
    out["task"] = cfg["task"]["kind"]
    if lqr is not False and mecanum:
        out["lqr"] = lqr_scores(problem, T)
        out["lqr_ratio"] = out["learned"]["cost"] / out["lqr"]["cost"]
    write_json(run_dir / "evaluation.json", out)
    _attach(run_dir, out)
    return out


def policy_scores(problem, Wa: torch.Tensor, duration: float, basis=None, cost_cap: float | None = None) -> dict:
    """The frozen actor Ŵa (26) rolled out on the problem's plant (no learning, no probing),
    scored: ``cost`` J of (14), ``band``, ``ise``, ``peak_tau``, ``status`` (and, diverged,
    ``t_diverged`` and ``reason``).

    Args:
        problem: the built problem.
        Wa: actor weights ``(N,)``.
        duration: seconds.
        basis: the basis (the problem's by default; a run's trained one for ``evaluate``).
        cost_cap: the cost at which the rollout has diverged (:func:`rollout`).
    """
    return policy_scores_of(problem, [Wa], duration, basis, cost_cap)[0]


def policy_scores_of(problem, Was: list, duration: float, basis=None, cost_cap: float | None = None) -> list[dict]:
    """:func:`policy_scores` of several frozen actors: one batch of rollouts where the solver
    gives each row its own steps (:func:`batched_rollouts`), else one after another.

    Args:
        problem: the built problem.
        Was: actor weights, each ``(N,)``.
        duration: seconds.
        basis: the basis (the problem's by default).
        cost_cap: the cost at which a rollout has diverged.
    """
    if len(Was) > 1 and not batched_rollouts(problem):
        return [policy_scores_of(problem, [Wa], duration, basis, cost_cap)[0] for Wa in Was]
    return [_scores(r) for r in _policies(problem, Was, basis, cost_cap).to(duration)]


def _policies(problem, Was: list, basis, cost_cap: float | None) -> "Rollouts":
    """The frozen actors Ŵa (26) as the rows of one :class:`Rollouts`."""
    L = problem.learner
    basis = L.basis if basis is None else basis
    Wa = torch.stack([w.to(problem.y0).reshape(-1) for w in Was])

    def learned(t, x, xr):  # (26) with Ŵa frozen, row b the b-th actor
        z = L.task.z(x, xr)
        _, G, tff = L.task.model(z)
        _, dphi = basis.value_and_jacobian(z)
        return L.actor.control(dphi @ G, Wa), tff

    return Rollouts(problem, learned, len(Was), cost_cap)


def optimal_scores(problem, Wa: torch.Tensor, duration: float, basis=None) -> dict:
    """The frozen actor's cost from x0 against the known optimum V*(x0), over a horizon
    that starts at ``duration`` and doubles until the state has settled (the module's rule).

    Args:
        problem: a built problem with a known optimum (``problem.optimum``).
        Wa: actor weights ``(N,)``.
        duration: the first horizon (s).
        basis: the basis (the problem's by default).

    Returns:
        ``{"duration", "learned", "optimal": {cost, source: "known", of: "plant"|"care",
        horizon, note}, "ratio", "horizon", "tail", "settled"}``.
    """
    return optimal_scores_of(problem, [Wa], duration, basis)[0]


def optimal_scores_of(problem, Was: list, duration: float, basis=None) -> list[dict]:
    """:func:`optimal_scores` of several frozen actors, their rollouts one batch
    (:class:`Rollouts`); each actor's horizon doubles on its own, the batch integrating on from
    the last horizon.

    Args:
        problem: a built problem with a known optimum.
        Was: actor weights, each ``(N,)``.
        duration: the first horizon (s).
        basis: the basis (the problem's by default).
    """
    if len(Was) > 1 and not batched_rollouts(problem):
        return [optimal_scores_of(problem, [Wa], duration, basis)[0] for Wa in Was]
    opt = problem.optimum
    x0 = problem.y0[:1, : problem.learner.plant.state_dim]
    V0 = float(opt.value(x0).reshape(-1)[0])
    T, todo, out = float(duration), list(range(len(Was))), [None] * len(Was)
    rolled = _policies(problem, Was, basis, COST_CAP * V0 if V0 > 0 else None)
    for k in range(MAX_DOUBLINGS + 1):
        later, results = [], rolled.to(T)  # on from the last horizon, every row (the settled ones' go unread)
        for i in todo:
            scores = _scores(results[i])
            xT = torch.as_tensor(scores["e_final"], dtype=x0.dtype, device=x0.device).reshape(1, -1)
            tail = float(opt.value(xT).reshape(-1)[0]) / V0 if V0 > 0 else 0.0
            if scores["status"] != "completed" or tail <= SETTLED or k == MAX_DOUBLINGS:
                ratio = scores["cost"] / V0 if V0 > 0 else float("nan")
                out[i] = {"duration": T, "learned": scores, "optimal": {"cost": V0, "source": "known", "of": opt.source,
                                                                         "horizon": T, "note": problem.optimum_note},
                          "ratio": ratio, "horizon": T, "tail": tail, "settled": tail <= SETTLED}
            else:
                later.append(i)
        todo = later
        if not todo:
            break
        T *= 2
    return out


def computed_scores(problem, Wa: torch.Tensor, duration: float, basis=None,
                    progress: Callable[[str], None] | None = None) -> dict:
    """The frozen actor's cost over [0, T] against the computed optimum J*_T(x0) of the same
    horizon (:mod:`mwmr_torch.apps.optimum`, cached per problem): for problems with no known V*.

    Args:
        problem: a built problem.
        Wa: actor weights ``(N,)``.
        duration: T (s).
        basis: the basis (the problem's by default).
        progress: called with the optimum's progress lines when it is computed.

    Returns:
        ``{"duration", "learned", "optimal": {cost, source: "computed", horizon, converged,
        refinement, note}, "ratio", "horizon"}``.
    """
    return computed_scores_of(problem, [Wa], duration, basis, progress)[0]


def computed_scores_of(problem, Was: list, duration: float, basis=None,
                       progress: Callable[[str], None] | None = None) -> list[dict]:
    """:func:`computed_scores` of several frozen actors, their rollouts batched
    (:func:`policy_scores_of`).

    Args:
        problem: a built problem.
        Was: actor weights, each ``(N,)``.
        duration: T (s).
        basis: the basis (the problem's by default).
        progress: called with the optimum's progress lines when it is computed.
    """
    from .optimum import computed_optimum

    T = float(duration)
    opt = computed_optimum(problem, T, progress=progress)
    J = opt["cost"]
    optimal = {"cost": J, "source": "computed", "horizon": T, "converged": opt["converged"],
               "refinement": opt["refinement"], "note": opt["note"] or f"J*_T(x0) by direct shooting, dt {opt['dt']:.4g} s"}
    return [{"duration": T, "learned": scores, "optimal": dict(optimal),
             "ratio": scores["cost"] / J if J > 0 else float("nan"), "horizon": T}
            for scores in policy_scores_of(problem, Was, T, basis, COST_CAP * J if J > 0 else None)]


def lqr_scores(problem, duration: float) -> dict:
    """The LQR of the linearized error system for the problem's (Q, R), rolled out and scored
    as :func:`policy_scores`, with its ``P``.

    Args:
        problem: a built Mecanum tracking problem.
        duration: seconds.
    """
    L = problem.learner
    Q = L.cost.Q.cpu().numpy()
    R = L.cost.R.cpu().numpy()
    ctrl = LQRController(L.task, Q, R).to(problem.y0)
    return {**_scores(rollout(problem, lambda t, x, xr: _feedback(ctrl, L, t, x, xr), duration)), "P": ctrl.P.tolist()}


def _feedback(ctrl, L, t, x, xr):
    """An LQRController's τ split into its feedback part and τ_r."""
    tau, _ = ctrl(t, x, xr, x[:, :0])
    tff = L.task.steady_state_control(xr)
    return tau - tff, tff


def _attach(run_dir: Path, out: dict) -> None:
    from ..io.tblog import RunLogger

    logger = RunLogger(run_dir)
    values = {f"evaluate/{who}_{k}": v for who in ("learned", "lqr", "optimal") if who in out
              for k, v in out[who].items() if isinstance(v, float)}
    for k in ("ratio", "lqr_ratio"):
        if k in out:
            values[f"evaluate/{k}"] = out[k]
    logger.scalars(int(round(out["duration"] * 1000)), values)
    logger.text("evaluation", json.dumps({k: v for k, v in out.items() if k != "lqr"} | (
        {"lqr": {k: v for k, v in out["lqr"].items() if k != "P"}} if "lqr" in out else {}), indent=2))
    logger.close()


__all__ = ["Rollouts", "batched_rollouts", "computed_scores", "computed_scores_of", "evaluate", "lqr_scores",
           "optimal_scores", "optimal_scores_of", "policy_scores", "policy_scores_of", "rollout"]
