"""The learned policy with frozen weights: τ = τ_r − ½R⁻¹Gᵀ∇φᵀŴa (26), (11)."""
from __future__ import annotations

import torch

from ..learning.actor import policy
from .base import TrackingController


class FrozenPolicyController(TrackingController):
    """The paper's controller with fixed actor weights (e.g. a finished run's final Ŵa).

    Args:
        task: tracking task.
        basis: the basis φ the weights belong to.
        weights: Ŵa, ``(N,)`` or ``(B, N)``.
        R_inv: R⁻¹, ``(m, m)``.
    """

    name = "learned (frozen)"

    def __init__(self, task, basis, weights, R_inv):
        super().__init__(task)
        self.basis = basis
        self.register_buffer("W", torch.as_tensor(weights, dtype=torch.float64).reshape(-1, basis.size))
        self.register_buffer("R_inv", torch.as_tensor(R_inv, dtype=torch.float64))

    def forward(self, t, x, xr, c):
        z = self.task.z(x, xr)
        _, G, tau_r = self.task.model(z)
        _, dphi = self.basis.value_and_jacobian(z)
        return tau_r + policy(dphi @ G, self.W.expand(x.shape[0], -1), self.R_inv), c
