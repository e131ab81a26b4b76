"""The actor: û(z) = −½ R⁻¹ Gᵀ(z) ∇φᵀ(z) Ŵa (26), with its weights and its law."""
from __future__ import annotations

import torch
from torch import nn

from ..bases import Basis
from .laws import ActorLaw


def policy(dphi_G: torch.Tensor, W: torch.Tensor, R_inv: torch.Tensor) -> torch.Tensor:
    """û = −½ R⁻¹ (∇φ G)ᵀ W (26), ``(B, m)``.

    Args:
        dphi_G: ∇φ(z) G(z), ``(B, N, m)``.
        W: actor weights, ``(B, N)`` (or ``(1, N)``, broadcast).
        R_inv: R⁻¹, ``(m, m)``.
    """
    # the contractions over N and m written out: batched small matmuls cost the compiled loop more
    return weighed_policy((dphi_G * W.unsqueeze(-1)).sum(-2), R_inv)


def weighed_policy(GtW: torch.Tensor, R_inv: torch.Tensor) -> torch.Tensor:
    """û = −½ R⁻¹ GtW (26) from GtW = (∇φ G)ᵀ W, ``(B, m)``.

    Args:
        GtW: ``(B, m)``.
        R_inv: R⁻¹, ``(m, m)``.
    """
    return -0.5 * (GtW.unsqueeze(-2) * R_inv).sum(-1)


class Actor(nn.Module):
    """Holds Ŵa ``(B, N)`` (initial values, then the learned ones).

    Args:
        basis: the basis φ (shared with the critic).
        law: the actor law (34) or another :class:`ActorLaw`.
        W0: initial weights, ``(B, N)``.
        R_inv: R⁻¹, ``(m, m)``.
    """

    def __init__(self, basis: Basis, law: ActorLaw, W0: torch.Tensor, R_inv: torch.Tensor):
        super().__init__()
        self.basis = basis
        self.law = law
        self.register_buffer("W", torch.as_tensor(W0, dtype=torch.float64).clone())
        self.register_buffer("R_inv", torch.as_tensor(R_inv, dtype=torch.float64))

    def control(self, dphi_G: torch.Tensor, W: torch.Tensor) -> torch.Tensor:
        """û = −½ R⁻¹ (∇φ G)ᵀ W (26), given ∇φ G.

        Args:
            dphi_G: ∇φ(z) G(z), ``(B, N, m)``.
            W: actor weights, ``(B, N)``.
        """
        return policy(dphi_G, W, self.R_inv)

    def weighed_control(self, GtW: torch.Tensor) -> torch.Tensor:
        """û = −½ R⁻¹ GtW (26), given GtW = (∇φ G)ᵀ W.

        Args:
            GtW: ``(B, m)``.
        """
        return weighed_policy(GtW, self.R_inv)

    def forward(self, z: torch.Tensor, G: torch.Tensor) -> torch.Tensor:
        """û(z) with the held weights, ``(B, m)``.

        Args:
            z: learner state ``(B, n_z)``.
            G: G(z), ``(B, n_z, m)``.
        """
        _, dphi_G = self.basis.value_and_jacobian_product(z, G)
        return self.control(dphi_G, self.W)
