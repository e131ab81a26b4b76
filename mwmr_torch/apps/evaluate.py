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
from ..engine.rollout import FrozenPolicy, Rollouts, batched_rollouts, rollout
from ..io.rundir import write_json
from .compare import trained_basis
from .report import RunFolderError

#: the rollout is long enough when V*(x(T)) ≤ SETTLED · V*(x0)
SETTLED = 1e-9
MAX_DOUBLINGS = 3

#: a scored rollout has diverged once its cost passes this many times the optimum's V*(x0), where one is known
COST_CAP = 1000.0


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
    def scores(ws):  # each with how its rollouts stepped
        rolled = _policies(problem, ws, basis, cost_cap)
        results = rolled.to(duration)
        return [{**_scores(r), "loop": rolled.loop()} for r in results]

    return _each_alone(problem, Was, scores)


def _each_alone(problem, Was: list, scores: Callable[[list], list]) -> list:
    """``scores(Was)``: one batch where the solver gives each row the steps it takes alone
    (:func:`~mwmr_torch.engine.rollout.batched_rollouts`), else each actor as a batch of one."""
    if len(Was) > 1 and not batched_rollouts(problem):
        return [scores([Wa])[0] for Wa in Was]
    return scores(Was)


def compile_scoring(problem, duration: float) -> None:
    """Roll out the start actor twice over (as a scored run's start and learned actors, one
    batch) for ``duration`` with ``solver.compile: true``: the scoring rollouts' loop compiled,
    or found, for the scores of the runs after (the bench's queue, :mod:`.precompile`).

    Args:
        problem: a built problem.
        duration: seconds (a few logging intervals: the loop's structure does not depend on them).
    """
    W0 = problem.learner.actor.W[0].detach()
    _each_alone(problem, [W0, W0.clone()], lambda ws: _policies(problem, ws, None, None, compile=True).to(duration))


def _policies(problem, Was: list, basis, cost_cap: float | None, compile=None) -> Rollouts:
    """The frozen actors Ŵa (26) as the rows of one :class:`~mwmr_torch.engine.rollout.Rollouts`
    (a :class:`~mwmr_torch.engine.rollout.FrozenPolicy`: compiled where its loop is cached)."""
    Wa = torch.stack([w.to(problem.y0).reshape(-1) for w in Was])
    return Rollouts(problem, FrozenPolicy(problem.learner, Wa, basis), len(Was), cost_cap, f"{COST_CAP:g}× the optimum",
                    compile=compile)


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
    return _each_alone(problem, Was, lambda ws: _optimal_scores(problem, ws, float(duration), basis))


def _optimal_scores(problem, Was: list, T: float, basis) -> list[dict]:
    """:func:`optimal_scores_of` for actors that roll out as one batch."""
    opt = problem.optimum
    x0 = problem.y0[:1, : problem.learner.plant.state_dim]
    V0 = float(opt.value(x0).reshape(-1)[0])
    todo, out = list(range(len(Was))), [None] * len(Was)
    rolled = _policies(problem, Was, basis, COST_CAP * V0 if V0 > 0 else None)
    for k in range(MAX_DOUBLINGS + 1):
        later, results = [], rolled.to(T)  # on from the last horizon, every row (the settled ones' go unread)
        for i in todo:
            scores = {**_scores(results[i]), "loop": rolled.loop()}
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


__all__ = ["computed_scores", "computed_scores_of", "evaluate", "lqr_scores",
           "optimal_scores", "optimal_scores_of", "policy_scores", "policy_scores_of"]
