"""Fixed-gain references: PD and LQR on the error system, and backstepping on (5)–(8)."""
from __future__ import annotations

import numpy as np
import torch

from ..core.registry import CONTROLLERS
from .base import TrackingController, col, solve_input
from .lqr import care, linearized_error_system


class PDController(TrackingController):
    """Computed-torque PD with feed-forward: ḡτ = v̇_r − f̄v − Kp e_q − Kd e_v.

    Args:
        task: tracking task.
        kp: proportional gain (float or ``(B,)``).
        kd: derivative gain (float or ``(B,)``).
    """

    name = "PD"

    def __init__(self, task, kp=25.0, kd=10.0):
        super().__init__(task)
        self.register_buffer("kp", col(kp))
        self.register_buffer("kd", col(kd))

    def forward(self, t, x, xr, c):
        eq, ev, v, vr, ar, fv, g = self.split(x, xr)
        return solve_input(g, ar - fv - self.kp * eq - self.kd * ev), c


class LQRController(TrackingController):
    """LQR of the linearized error system for the cost's Q and R: τ = τ_r − R⁻¹g(x)ᵀPe
    (see :func:`mwmr_torch.analysis.diagnostics.lqr_tracking`); ``scale`` multiplies the gain.

    Args:
        task: tracking task.
        Q: ``(n, n)`` state weight.
        R: ``(m, m)`` input weight.
        scale: gain multiplier (float or ``(B,)``), 1 = the LQR.
    """

    name = "LQR"

    def __init__(self, task, Q, R, scale=1.0):
        super().__init__(task)
        A, B = linearized_error_system(task.plant)
        P = care(A, B, np.asarray(Q, dtype=float), np.asarray(R, dtype=float))
        self.register_buffer("P", torch.as_tensor(P))
        self.register_buffer("R_inv", torch.linalg.inv(torch.as_tensor(np.asarray(R, dtype=float))))
        self.register_buffer("scale", col(scale))

    def forward(self, t, x, xr, c):
        _, g, tau_r = self.task.model(self.task.z(x, xr))
        gx = g[:, : x.shape[-1]]
        u = -((gx.transpose(-1, -2) @ ((x - xr) @ self.P).unsqueeze(-1)).squeeze(-1)) @ self.R_inv.T
        return tau_r + self.scale * u, c


class BacksteppingController(TrackingController):
    """Backstepping for q̇ = v, v̇ = f̄v + ḡτ:

        z₁ = q − q_r,  α = v_r − k₁z₁,  z₂ = v − α,
        ḡτ = α̇ − f̄v − z₁ − k₂z₂,  α̇ = v̇_r − k₁(v − v_r),

    so that V = ½‖z₁‖² + ½‖z₂‖² has V̇ = −k₁‖z₁‖² − k₂‖z₂‖² on the nominal robot.

    Args:
        task: tracking task.
        k1: first-step gain (float or ``(B,)``).
        k2: second-step gain (float or ``(B,)``).
    """

    name = "backstepping"

    def __init__(self, task, k1=2.0, k2=5.0):
        super().__init__(task)
        self.register_buffer("k1", col(k1))
        self.register_buffer("k2", col(k2))

    def forward(self, t, x, xr, c):
        eq, ev, v, vr, ar, fv, g = self.split(x, xr)
        z2 = v - (vr - self.k1 * eq)
        alpha_dot = ar - self.k1 * ev
        return solve_input(g, alpha_dot - fv - eq - self.k2 * z2), c


# ---- registered for configs (the same way a plugin is used) ----

@CONTROLLERS.register("backstepping")
def backstepping(task, scale, k1=2.0, k2=5.0) -> BacksteppingController:
    """Backstepping: k1 = 2·s, k2 = 5·s.

    Args:
        task: the tracking task.
        scale: gain multipliers s ``(B,)``.
        k1: first-step gain at s = 1.
        k2: second-step gain at s = 1.
    """
    return BacksteppingController(task, k1=k1 * scale, k2=k2 * scale)


@CONTROLLERS.register("pd")
def pd(task, scale, kp=25.0, kd=10.0) -> PDController:
    """PD: Kp = 25·s², Kd = 10·s.

    Args:
        task: the tracking task.
        scale: gain multipliers s ``(B,)``.
        kp: proportional gain at s = 1.
        kd: derivative gain at s = 1.
    """
    return PDController(task, kp=kp * scale * scale, kd=kd * scale)


@CONTROLLERS.register("lqr")
def lqr(task, scale, Q, R) -> LQRController:
    """LQR(Q, R) of the linearized error system, gain × s.

    Args:
        task: the tracking task.
        scale: gain multipliers s ``(B,)``.
        Q: state weight (the config's cost.Q).
        R: input weight (the config's cost.R).
    """
    return LQRController(task, Q, R, scale=scale)
