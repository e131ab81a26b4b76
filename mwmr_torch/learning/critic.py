"""The critic: V̂(z) = Ŵcᵀφ(z) (25), with its weights, its gain matrix Γ and its law."""
from __future__ import annotations

import torch
from torch import nn

from ..bases import Basis
from .laws import CriticLaw


class Critic(nn.Module):
    """Holds Ŵc ``(B, N)`` and Γ ``(B, N, N)`` (initial values, then the learned ones).

    Args:
        basis: the basis φ.
        law: the critic law (29) or another :class:`CriticLaw`.
        W0: initial weights, ``(B, N)``.
        Gamma0: initial gain matrix, ``(B, N, N)``.
    """

    def __init__(self, basis: Basis, law: CriticLaw, W0: torch.Tensor, Gamma0: torch.Tensor):
        super().__init__()
        self.basis = basis
        self.law = law
        self.register_buffer("W", torch.as_tensor(W0, dtype=torch.float64).clone())
        self.register_buffer("Gamma", torch.as_tensor(Gamma0, dtype=torch.float64).clone())

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """V̂(z) = Ŵcᵀφ(z), ``(B,)``.

        Args:
            z: learner state ``(B, n_z)``.
        """
        return (self.basis(z) * self.W).sum(-1)
