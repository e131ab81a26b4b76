"""Robust neural-network PD control after Hendzel (2018), the paper's [36].

With the filtered error s = e_v + Λe_q, the unknown part of the dynamics (here the slip
term ḡd of (8)) is compensated by a one-hidden-layer network f̂ = Ŵᵀσ(V[e; x_r]) with a
fixed random hidden layer and online output weights, plus a smooth robustifying term:

    ḡτ = v̇_r − Λe_v − f̄v − K_d s − f̂ − k_r s/(‖s‖ + ε)
    Ŵ̇ = F σ sᵀ − κ F ‖s‖ Ŵ          (e-modification keeps Ŵ bounded)

Hendzel's controller follows the same pattern (PD on s, NN compensator, robust term,
Lyapunov-derived weight law); the features and constants here are our choices, documented.
"""
from __future__ import annotations

import torch

from ..core.registry import CONTROLLERS
from .base import TrackingController, col, solve_input


class RobustNNPDController(TrackingController):
    """Robust NN PD (see the module docstring).

    Args:
        task: tracking task.
        kd: PD gain on s (float or ``(B,)``).
        lam: Λ, the error filter's bandwidth.
        hidden: number of hidden units.
        F: weight adaptation gain.
        kappa: e-modification gain κ.
        kr: robustifying gain k_r.
        eps: smoothing ε of the robust term.
        seed: seed of the fixed random hidden layer.
    """

    name = "robust NN PD"

    def __init__(self, task, kd=10.0, lam=2.0, hidden=20, F=5.0, kappa=0.1, kr=0.5, eps=0.05, seed=0):
        super().__init__(task)
        n = task.plant.state_dim
        gen = torch.Generator().manual_seed(seed)
        self.register_buffer("V", torch.randn(hidden, 2 * n, generator=gen, dtype=torch.float64))
        self.register_buffer("b", torch.randn(hidden, generator=gen, dtype=torch.float64))
        self.register_buffer("kd", col(kd))
        self.lam, self.F, self.kappa, self.kr, self.eps = lam, F, kappa, kr, eps
        self.hidden, self.k = hidden, n // 2
        self.internal_dim = hidden * self.k

    def forward(self, t, x, xr, c):
        """τ and Ŵ̇.

        Args:
            t: time.
            x: plant state.
            xr: reference state.
            c: flattened output weights Ŵ ``(B, hidden·k)``.
        """
        eq, ev, v, vr, ar, fv, g = self.split(x, xr)
        s = ev + self.lam * eq
        sig = torch.tanh(torch.cat((x - xr, xr), -1) @ self.V.T + self.b)            # (B, h)
        W = c.reshape(-1, self.hidden, self.k)
        f_hat = (sig.unsqueeze(-1) * W).sum(-2)                                        # (B, k)
        s_norm = s.norm(dim=-1, keepdim=True)
        accel = ar - self.lam * ev - fv - self.kd * s - f_hat - self.kr * s / (s_norm + self.eps)
        dW = self.F * (sig.unsqueeze(-1) * s.unsqueeze(-2) - self.kappa * s_norm.unsqueeze(-1) * W)
        return solve_input(g, accel), dW.reshape(c.shape)


# ---- registered for configs (the same way a plugin is used) ----

@CONTROLLERS.register("robust_nn_pd")
def robust_nn_pd(task, scale, kd=10.0) -> RobustNNPDController:
    """Robust NN PD [36]: kd = 10·s, Λ = 2, 20 tanh units, F = 5, κ = 0.1, k_r = 0.5.

    Args:
        task: the tracking task.
        scale: gain multipliers s ``(B,)``.
        kd: derivative gain at s = 1.
    """
    return RobustNNPDController(task, kd=kd * scale)


robust_nn_pd.label = "robust NN PD [36]"  # the comparison table's row name
