"""Checks behind the reproduction report: persistence of excitation and Theorem 1's gains.

* :func:`excitation` — eigenvalues of ∫σ̄σ̄ᵀ dt over time windows of a run (Assumption 3:
  the critic learns every weight only where the smallest eigenvalue is bounded away from 0).
* :func:`theorem1_gains` — whether the gains can meet the two conditions under (40).
"""
from __future__ import annotations

import numpy as np

from ..controllers.lqr import care, linearized_error_system  # noqa: F401 - re-exported: the LQR below the controllers


def excitation(t: np.ndarray, sigma_bar: np.ndarray, window: float) -> list[dict]:
    """Eigenvalues of ∫_w σ̄σ̄ᵀ dt (trapezoid on the logged grid) for consecutive windows.

    Args:
        t: logged times ``(T,)``.
        sigma_bar: σ̄ at those times ``(T, N)`` (one batch member).
        window: window length (s).

    Returns:
        One dict per window: ``start``, ``end``, ``lambda_min``, ``lambda_max``, ``rank``
        (eigenvalues above 1e-9·λ_max).
    """
    out = []
    start = float(t[0])
    while start < t[-1] - 1e-9:
        end = min(start + window, float(t[-1]))
        m = (t >= start - 1e-12) & (t <= end + 1e-12)
        ts, s = t[m], sigma_bar[m]
        if len(ts) >= 2:
            outer = s[:, :, None] * s[:, None, :]
            integral = np.trapezoid(outer, ts, axis=0) if hasattr(np, "trapezoid") else np.trapz(outer, ts, axis=0)
            ev = np.linalg.eigvalsh(integral)
            out.append({"start": start, "end": end, "lambda_min": float(ev[0]), "lambda_max": float(ev[-1]),
                        "rank": int((ev > 1e-9 * max(ev[-1], 1e-300)).sum())})
        start = end
    return out


def theorem1_gains(eta_a1: float, eta_a2: float, eta_a: float, beta: float, gamma0_max: float) -> dict:
    """Can the gains meet the conditions of Theorem 1 (below (40)) for some ε > 0?

        β/(4α₂) ≥ (1/2ε)(ηa1/ηa + κ₃)   and   (ηa1 + ηa2)/(2ηa) ≥ κ₃ + (ε/2)(ηa1/ηa + κ₃).

    Taking the most favourable κ₃ = 0, the second gives ε ≤ 1 + ηa2/ηa1 and the first
    ε ≥ 2α₂(ηa1/ηa)/β, so both hold only if α₂ ≤ α₂,max = β(1 + ηa2/ηa1)/(2ηa1/ηa). Since
    α₂ bounds Γ(t) from above (32), α₂ ≥ λ_max(Γ(0)).

    Args:
        eta_a1: ηa1.
        eta_a2: ηa2.
        eta_a: ηa.
        beta: β.
        gamma0_max: λ_max(Γ(0)), a lower bound on α₂.

    Returns:
        ``alpha2_max``, ``alpha2_at_least``, ``satisfiable`` and ``violation_factor``
        (α₂ lower bound / α₂,max).
    """
    r = eta_a1 / eta_a
    alpha2_max = beta * (1 + eta_a2 / eta_a1) / (2 * r)
    return {"alpha2_max": alpha2_max, "alpha2_at_least": gamma0_max,
            "satisfiable": gamma0_max <= alpha2_max, "violation_factor": gamma0_max / alpha2_max}


def lqr_tracking(cfg: dict, duration: float | None = None) -> dict:
    """The LQR of the linearized error system for the config's Q and R, run on the config's
    (slipping) robot: τ = τ_r(x_r) − R⁻¹ g(x)ᵀ P e, the exact optimum of the undiscounted
    linear-quadratic problem near e = 0 (its value eᵀPe; θ-invariant with Table I).

    Args:
        cfg: a resolved mecanum3 tracking config.
        duration: simulated time (the config's by default).

    Returns:
        ``P`` (6×6 list), ``band`` {``from``, ``min``, ``max``, ``abs_max``} over the last
        third, ``peak_torque`` (max |τ| in the first second), ``cost`` ∫(eᵀQe + uᵀRu)dt.
    """
    from ..controllers import LQRController
    from ..engine.problem import build, matrix
    from ..engine.rollout import run_controller
    from .metrics import metrics

    cfg = dict(cfg, duration=float(duration or cfg["duration"]))
    problem = build(cfg)
    Q = matrix(cfg["cost"]["Q"], 6, "cost.Q").numpy()
    R = matrix(cfg["cost"]["R"], 3, "cost.R").numpy()
    controller = LQRController(problem.learner.task, Q, R)
    T = cfg["duration"]
    t = np.round(np.arange(0.0, T + 1e-9, 0.01), 10)
    r = run_controller(controller, problem, t)
    e, tau = r["e"][:, 0], r["tau"][:, 0]
    late = t >= T * 2 / 3 - 1e-9
    band = {"from": T * 2 / 3, "min": e[late, :3].min(0).tolist(), "max": e[late, :3].max(0).tolist(),
            "abs_max": float(np.abs(e[late, :3]).max())}
    m = metrics(t, e, tau, r["tau_r"][:, 0], dict(cfg, cost=dict(cfg["cost"], discount=0.0)))
    return {"P": controller.P.tolist(), "band": band, "peak_torque": m["peak_torque_first_second"], "cost": m["paper_cost"]}
