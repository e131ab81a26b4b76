"""Polynomial bases φ_n(z) = c_n ∏_j z_j^{E_nj}, and the paper's 51-term basis."""
from __future__ import annotations

import itertools
from typing import Sequence

import torch

from .base import Basis


class PolynomialBasis(Basis):
    """Monomials from an exponent matrix with one coefficient per term.

    Args:
        exponents: ``(N, n_z)`` non-negative integers E.
        coefficients: ``(N,)`` coefficients c, or a scalar for all terms (default 1).
    """

    def __init__(self, exponents, coefficients=1.0):
        super().__init__()
        E = torch.as_tensor(exponents, dtype=torch.long)
        if E.ndim != 2 or (E < 0).any():
            raise ValueError("exponents must be an (N, n_z) matrix of non-negative integers")
        c = torch.as_tensor(coefficients, dtype=torch.float64)
        c = c.expand(E.shape[0]).clone() if c.ndim == 0 else c
        if c.shape != (E.shape[0],):
            raise ValueError(f"need {E.shape[0]} coefficients, got shape {tuple(c.shape)}")
        self.size, self.in_dim = E.shape
        self.register_buffer("exponents", E)
        self.register_buffer("coefficients", c)
        # Each term multiplies only its active factors z_j^k, gathered from a power
        # table [z⁰ | z¹ | … | z^K] (flattened as k·n_z + j); z⁰ = 1 pads short terms.
        self.max_degree = int(E.max()) if E.numel() else 0
        active = max(1, int((E > 0).sum(1).max()) if E.numel() else 1)
        index = torch.zeros(self.size, active, dtype=torch.long)
        for n in range(self.size):  # once, at construction
            cols = torch.nonzero(E[n]).flatten()
            index[n, : len(cols)] = E[n, cols] * self.in_dim + cols
        self.register_buffer("factor_index", index)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """φ(z).

        Args:
            z: ``(B, n_z)``.

        Returns:
            ``(B, N)``.
        """
        powers = [torch.ones_like(z), z]
        for _ in range(self.max_degree - 1):
            powers.append(powers[-1] * z)
        table = torch.cat(powers, -1)
        factors = table[:, self.factor_index]  # (B, N, active)
        return self.coefficients.to(z.dtype) * factors.prod(-1)


def monomials(dim: int, degrees: Sequence[int], coords: Sequence[int] | None = None, coefficient: float = 1.0) -> PolynomialBasis:
    """All monomials of the given total degrees over chosen coordinates.

    Terms come degree by degree, each in ``itertools.combinations_with_replacement``
    order (x1², x1x2, x1x3, x2², … for degree 2), the order of Vamvoudakis & Lewis (2010).

    Args:
        dim: n_z, the length of z.
        degrees: total degrees to include, e.g. ``[2]`` or ``[2, 4]``.
        coords: coordinates (0-based) the monomials run over; all by default.
        coefficient: coefficient of every term.
    """
    coords = list(range(dim)) if coords is None else list(coords)
    rows = []
    for d in degrees:
        for combo in itertools.combinations_with_replacement(coords, d):
            row = [0] * dim
            for j in combo:
                row[j] += 1
            rows.append(row)
    return PolynomialBasis(torch.tensor(rows, dtype=torch.long).reshape(-1, dim), coefficient)


def paper51_exponents() -> torch.Tensor:
    """The 51 exponent rows of Section IV in the order of ERRATA.md, ``(51, 12)``."""
    def term(*pairs):
        row = [0] * 12
        for j, k in pairs:
            row[j - 1] += k
        return row

    rows = [term((i, 2)) for i in (1, 2, 3)]
    rows += [term((i, 1), (j, 1)) for i in (1, 2, 3) for j in (4, 5, 6)]
    rows += [term((1, 2), (2, 2)), term((1, 2), (3, 2)), term((2, 2), (3, 2))]
    rows += [term((i, 2), (j, 2)) for i in range(1, 7) for j in range(7, 13)]
    return torch.tensor(rows, dtype=torch.long)


def paper51() -> PolynomialBasis:
    """The paper's basis φ(z) = ½[z1², …, z6²z12²] over z = (e, x_r) ∈ R¹² (no arguments)."""
    return PolynomialBasis(paper51_exponents(), 0.5)
