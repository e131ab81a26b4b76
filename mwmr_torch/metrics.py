"""Rollout metrics of a tracking run: ISE, IAE, the band over the last third, peak torque,
control energy and the paper's cost (14)."""
from __future__ import annotations

import numpy as np

from .values import matrix


def metrics(t: np.ndarray, e: np.ndarray, tau: np.ndarray, tau_r: np.ndarray, cfg: dict) -> dict:
    """ISE, IAE, band over the last third, peak |τ| in the first second, ∫‖τ‖², cost (14).

    Args:
        t: times ``(T,)``.
        e: errors ``(T, 6)`` (position errors first).
        tau: torques ``(T, 3)``.
        tau_r: steady-state torques ``(T, 3)``.
        cfg: config (Q, R, discount, λ_M).
    """
    trap = np.trapezoid if hasattr(np, "trapezoid") else np.trapz
    eq = e[:, :3]
    Q = matrix(cfg["cost"]["Q"], 6, "cost.Q").numpy()
    R = matrix(cfg["cost"]["R"], 3, "cost.R").numpy()
    u = tau - tau_r
    lam = cfg["cost"]["lambda_m"]
    U = np.einsum("ti,ij,tj->t", e, Q, e) + np.einsum("ti,ij,tj->t", u, R, u)
    if lam["kind"] == "quadratic":
        U = U + lam["k"] * (e * e).sum(-1)
    late = t >= t[-1] * 2 / 3 - 1e-9
    first = t <= 1.0 + 1e-9
    return {
        "ISE": float(trap((eq * eq).sum(-1), t)),
        "IAE": float(trap(np.linalg.norm(eq, axis=-1), t)),
        "band_last_third": np.abs(eq[late]).max(0).tolist(),
        "band_abs_max": float(np.abs(eq[late]).max()),
        "peak_torque_first_second": float(np.abs(tau[first]).max()),
        "control_energy": float(trap((tau * tau).sum(-1), t)),
        "paper_cost": float(trap(np.exp(-cfg["cost"]["discount"] * t) * U, t)),
    }
