"""Rollout metrics of a tracking run: ISE, IAE, the band over the last third, peak torque,
control energy and the paper's cost (14)."""
from __future__ import annotations

import numpy as np

from ..core.config import ConfigError
from ..core.values import matrix


def metrics(t: np.ndarray, e: np.ndarray, tau: np.ndarray, tau_r: np.ndarray, cfg: dict,
            positions: int | None = None) -> dict:
    """ISE, IAE, band over the last third, peak |τ| in the first second and over the run,
    ∫‖τ‖², and the cost (14) J = ∫ e^{−γt}(λ_M² + eᵀQe + uᵀRu) dt with u = τ − τ_r.

    Args:
        t: times ``(T,)``.
        e: errors ``(T, n)`` (position errors first).
        tau: plant inputs ``(T, m)``.
        tau_r: their feed-forward part ``(T, m)`` (τ_r (11) for tracking, 0 for regulation).
        cfg: config (Q, R, discount, λ_M).
        positions: how many leading entries of e the ISE, IAE and band measure (n/2, the
            position errors, by default; n for a regulation task's whole state).
    """
    trap = np.trapezoid if hasattr(np, "trapezoid") else np.trapz
    k = e.shape[-1] // 2 if positions is None else positions
    eq = e[:, :k]
    Q = matrix(cfg["cost"]["Q"], e.shape[-1], "cost.Q").numpy()
    R = matrix(cfg["cost"]["R"], tau.shape[-1], "cost.R").numpy()
    u = tau - tau_r
    lam = cfg["cost"]["lambda_m"]
    U = np.einsum("ti,ij,tj->t", e, Q, e) + np.einsum("ti,ij,tj->t", u, R, u)
    if lam["kind"] == "quadratic":
        U = U + lam["k"] * (e * e).sum(-1)
    elif lam["kind"] != "none":
        raise ConfigError("cost.lambda_m.kind", f"these metrics take λ_M² none or quadratic, not {lam['kind']!r}")
    late = t >= t[-1] * 2 / 3 - 1e-9
    first = t <= 1.0 + 1e-9
    return {
        "ISE": float(trap((eq * eq).sum(-1), t)),
        "IAE": float(trap(np.linalg.norm(eq, axis=-1), t)),
        "band_last_third": np.abs(eq[late]).max(0).tolist(),
        "band_abs_max": float(np.abs(eq[late]).max()),
        "peak_torque_first_second": float(np.abs(tau[first]).max()),
        "peak_torque": float(np.abs(tau).max()),
        "control_energy": float(trap((tau * tau).sum(-1), t)),
        "paper_cost": float(trap(np.exp(-cfg["cost"]["discount"] * t) * U, t)),
    }
