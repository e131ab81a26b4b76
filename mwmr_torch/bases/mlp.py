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


def random_mlp(in_dim: int, widths: Sequence[int], out_dim: int, activation: str, seed: int) -> nn.Sequential:
    """A float64 MLP drawn from ``seed`` (without touching the global random state), its
    parameters fixed (random features; ``basis.train`` switches them on to train them).

    Args:
        in_dim: input width.
        widths: hidden-layer widths.
        out_dim: output width.
        activation: ``tanh``, ``softplus``, ``silu`` or ``sigmoid``.
        seed: seed of the initialization.
    """
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; known: {', '.join(ACTIVATIONS)}")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        layers, width = [], in_dim
        for w in widths:
            layers += [nn.Linear(width, int(w), dtype=torch.float64), ACTIVATIONS[activation]()]
            width = int(w)
        layers.append(nn.Linear(width, out_dim, dtype=torch.float64))
        net = nn.Sequential(*layers)
    for p in net.parameters():
        p.requires_grad_(False)
    return net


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
        self.net = random_mlp(in_dim, widths, size, activation, seed)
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


class QuadraticMLPBasis(Basis):
    """A quadratic form in the error whose coefficients are functions of the reference state:
    φ(z) = (e_i e_j)_{i≤j} ⊗ (1, h(x_r)) (or ⊗ (1, x_r, h(x_r)) with ``linear``), so V̂ = Σ_{ij} e_i e_j (w_ij + Σ_f w_ijf h_f(x_r)) with
    h an MLP of x_r (fixed random features). V̂(0, x_r) = 0 and ∇_e V̂(0, x_r) = 0 by
    construction; the LQR's eᵀPe is the first block (h's weights 0), and a value that
    depends on where the reference is (the flagship's, where the heading error rotates the
    feed-forward torque) is within reach.

    Args:
        in_dim: n_z = n_e + n_r.
        error_dim: n_e, the leading error coordinates.
        size: F, the number of features h of x_r (N = n_e(n_e + 1)/2 · (1 + F)).
        widths: hidden-layer widths of h.
        activation: ``tanh``, ``softplus``, ``silu`` or ``sigmoid``.
        seed: seed of the random initialization.
        linear: also x_r itself among the features (a skip connection: (1, x_r, h(x_r)), so
            the span holds every coefficient linear in x_r, which random features alone do not).
    """

    def __init__(self, in_dim: int, error_dim: int, size: int = 6, widths: Sequence[int] = (16,),
                 activation: str = "tanh", seed: int = 0, linear: bool = False):
        super().__init__()
        if not 0 < error_dim < in_dim:
            raise ValueError(f"needs reference coordinates after the {error_dim} error coordinates; n_z = {in_dim}")
        self.h = random_mlp(in_dim - error_dim, widths, int(size), activation, seed)
        I, J = torch.triu_indices(error_dim, error_dim)
        self.register_buffer("pair_i", I)
        self.register_buffer("pair_j", J)
        self.error_dim, self.in_dim, self.linear = error_dim, in_dim, bool(linear)
        self.pairs = len(I)
        self.size = self.pairs * (1 + int(size) + (in_dim - error_dim if linear else 0))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """φ(z), feature-major: the e_i e_j block first, then the block times h_1, ….

        Args:
            z: ``(B, n_z)``.
        """
        e, xr = z[:, : self.error_dim], z[:, self.error_dim:]
        quad = e[:, self.pair_i] * e[:, self.pair_j]                          # (B, P)
        h = torch.cat((torch.ones_like(xr[:, :1]), *((xr,) if self.linear else ()), self.h(xr)), -1)  # (B, 1 [+ n_r] + F)
        return (h.unsqueeze(-1) * quad.unsqueeze(1)).reshape(z.shape[0], -1)

    def quadratic_index(self, i: int, j: int) -> tuple[int, float] | None:
        """Where the term e_i e_j (no other factor) is, and its coefficient.

        Args:
            i: error coordinate.
            j: error coordinate.
        """
        i, j = min(i, j), max(i, j)
        hit = torch.nonzero((self.pair_i == i) & (self.pair_j == j)).flatten()
        return (int(hit[0]), 1.0) if len(hit) else None
