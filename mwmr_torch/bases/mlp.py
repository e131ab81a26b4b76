"""Deep bases: φ(z) = (h(z) − h(z₀))² with h an MLP (fixed random features for now).

z₀ is z with its first ``vanish_dims`` coordinates set to zero (the error e for tracking,
the whole state for regulation), so φ(0, x_r) = 0, ∇_e φ(0, x_r) = 0 and φ ≥ 0: V̂ = Ŵᵀφ
has the shape a value function needs at e = 0. ∇φ comes from autograd like every basis.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from .base import Basis

ACTIVATIONS = {"tanh": nn.Tanh, "softplus": nn.Softplus, "silu": nn.SiLU, "sigmoid": nn.Sigmoid}


class MLPBasis(Basis):
    """An MLP feature map made to vanish where the value must.

    Args:
        in_dim: n_z.
        size: N, the number of features (the MLP's output width).
        widths: hidden-layer widths, e.g. ``[32, 32]``.
        activation: a smooth activation: ``tanh``, ``softplus``, ``silu`` or ``sigmoid``.
        vanish_dims: leading coordinates zeroed in z₀ (n_z by default).
        seed: seed of the random initialization.
    """

    def __init__(self, in_dim: int, size: int, widths: Sequence[int] = (32,), activation: str = "tanh",
                 vanish_dims: int | None = None, seed: int = 0):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; known: {', '.join(ACTIVATIONS)}")
        gen = torch.random.fork_rng(devices=[])
        with gen:
            torch.manual_seed(seed)
            layers, width = [], in_dim
            for w in widths:
                layers += [nn.Linear(width, int(w), dtype=torch.float64), ACTIVATIONS[activation]()]
                width = int(w)
            layers.append(nn.Linear(width, size, dtype=torch.float64))
            self.net = nn.Sequential(*layers)
        for p in self.net.parameters():  # random features: the hidden layers stay fixed
            p.requires_grad_(False)
        self.in_dim, self.size = in_dim, size
        self.vanish_dims = in_dim if vanish_dims is None else vanish_dims
        mask = torch.ones(in_dim, dtype=torch.float64)
        mask[: self.vanish_dims] = 0
        self.register_buffer("anchor_mask", mask)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """φ(z) = (h(z) − h(z₀))².

        Args:
            z: ``(B, n_z)``.
        """
        d = self.net(z) - self.net(z * self.anchor_mask.to(z.dtype))
        return d * d
