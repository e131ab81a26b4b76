"""Gaussian radial basis functions with fixed centres, made to vanish at the origin.

    gᵢ(z) = exp(−‖z − cᵢ‖²/(2w²))          (normalized: gᵢ/Σⱼgⱼ)

A value function of a regulation problem is zero at the origin, and the policy
û = −½R⁻¹Gᵀ∇φᵀŴa must vanish there too or the origin stops being an equilibrium and the
cost grows without bound. ``vanish`` says how φ(0) = 0 is made:

* ``product`` (default): φᵢ = ‖z‖²·gᵢ(z). φ and ∇φ both vanish at 0, so û(0) = 0 for any
  weights; φ is then a Gaussian-windowed quadratic.
* ``subtract``: φᵢ = gᵢ(z) − gᵢ(0). φ(0) = 0 but ∇φ(0) ≠ 0: unless the weights cancel the
  gradient, û(0) ≠ 0 (the classic RBF network; kept to show why the product is the default).
"""
from __future__ import annotations

import torch

from ..core.config import param
from ..core.errors import ConfigError
from ..core.registry import BASES
from ..core.values import DTYPE, MAX_WIDTH, is_count, vector
from .base import Basis


class RBFBasis(Basis):
    """Gaussian RBFs over z ∈ R^n.

    Args:
        centres: ``(N, n)`` fixed centres cᵢ.
        width: w > 0 (one width for every centre).
        normalized: divide by Σⱼgⱼ (a normalized RBF network).
        vanish: ``product`` or ``subtract`` (see the module).
    """

    def __init__(self, centres, width: float = 1.0, normalized: bool = False, vanish: str = "product"):
        super().__init__()
        c = torch.as_tensor(centres, dtype=torch.float64)
        if c.ndim != 2 or c.shape[0] < 1:
            raise ValueError("centres must be an (N, n) matrix")
        if vanish not in ("product", "subtract"):
            raise ValueError(f"vanish must be product or subtract, got {vanish!r}")
        self.size, self.in_dim = c.shape
        self.register_buffer("centres", c)
        self.width, self.normalized, self.vanish = float(width), bool(normalized), vanish

    def _g(self, z: torch.Tensor) -> torch.Tensor:
        d2 = ((z.unsqueeze(1) - self.centres.to(z)) ** 2).sum(-1)   # (B, N)
        g = torch.exp(-d2 / (2 * self.width ** 2))
        return g / g.sum(-1, keepdim=True) if self.normalized else g

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """φ(z), ``(B, N)``.

        Args:
            z: ``(B, n)``.
        """
        g = self._g(z)
        if self.vanish == "product":
            return (z * z).sum(-1, keepdim=True) * g
        return g - self._g(torch.zeros_like(z[:1]))

    def value_and_jacobian(self, z: torch.Tensor, create_graph: bool = False):
        """φ(z) ``(B, N)`` and ∇φ(z) ``(B, N, n)`` in closed form (mode ``"auto"``):
        ∂gᵢ = −gᵢ(z − cᵢ)/w², normalized ∂ĝᵢ = ∂gᵢ/S − ĝᵢ Σⱼ∂gⱼ/S, and the product rule.

        Args:
            z: ``(B, n)``.
            create_graph: as :meth:`Basis.value_and_jacobian` (differentiable as it is).
        """
        if self.jacobian_mode != "auto":
            return super().value_and_jacobian(z, create_graph)
        diff = z.unsqueeze(1) - self.centres.to(z)                     # (B, N, n)
        g = torch.exp(-(diff * diff).sum(-1) / (2 * self.width ** 2))   # (B, N)
        dg = -g.unsqueeze(-1) * diff / self.width ** 2
        if self.normalized:
            S = g.sum(-1, keepdim=True)
            g = g / S
            dg = (dg - g.unsqueeze(-1) * dg.sum(1, keepdim=True)) / S.unsqueeze(-1)
        if self.vanish == "product":
            r = (z * z).sum(-1, keepdim=True)
            return r * g, r.unsqueeze(-1) * dg + 2 * g.unsqueeze(-1) * z.unsqueeze(1)
        return g - self._g(torch.zeros_like(z[:1])), dg


def grid_centres(n: int, per_axis: int, half_width) -> torch.Tensor:
    """A regular grid of ``per_axis``ⁿ centres in the box |z_j| ≤ b_j, ``(per_axis**n, n)``.

    Args:
        n: dimension.
        per_axis: points per axis (≥ 1; 1 puts the one centre at the origin).
        half_width: b, a number or ``(n,)``.
    """
    b = torch.as_tensor(half_width, dtype=torch.float64).expand(n)
    axis = torch.linspace(-1, 1, per_axis, dtype=torch.float64) if per_axis > 1 else torch.zeros(1, dtype=torch.float64)
    mesh = torch.stack(torch.meshgrid(*[axis] * n, indexing="ij"), -1).reshape(-1, n)
    return mesh * b


def random_centres(n: int, count: int, half_width, seed: int) -> torch.Tensor:
    """``count`` centres uniform in the box |z_j| ≤ b_j, drawn from ``seed``, ``(count, n)``.

    Args:
        n: dimension.
        count: number of centres.
        half_width: b, a number or ``(n,)``.
        seed: the draw's seed.
    """
    b = torch.as_tensor(half_width, dtype=torch.float64).expand(n)
    g = torch.Generator().manual_seed(int(seed))
    return (2 * torch.rand(count, n, generator=g, dtype=torch.float64) - 1) * b


# ---- registered for configs (the same way a plugin is used) ----

@BASES.register("rbf")
def rbf(z_dim, seed, centres=None, width=1.0, normalized=False, vanish="product") -> RBFBasis:
    """Gaussian RBFs, made to vanish at the origin (``vanish``).

    Args:
        z_dim: n_z.
        seed: the run's seed (for drawn centres).
        centres: a list of centres, ``{grid: k, box: b}`` (kⁿ grid points in |z_j| ≤ b) or
            ``{random: K, box: b}`` (K drawn uniform in the box) (required).
        width: w > 0.
        normalized: divide by the sum of the Gaussians.
        vanish: ``product`` (‖z‖²·g, value and gradient zero at 0) or ``subtract`` (g − g(0)).
    """
    key = "basis.centres"
    if isinstance(centres, dict):
        unknown = set(centres) - {"grid", "random", "box"}
        if unknown or len({"grid", "random"} & set(centres)) != 1:
            raise ConfigError(key, "a mapping must be {grid: k, box: b} or {random: K, box: b}")
        box = centres.get("box", 1.0)
        try:
            b = vector(box, z_dim, f"{key}.box")
        except ConfigError:
            raise
        if not bool((b > 0).all()):
            raise ConfigError(f"{key}.box", "half-widths must be positive")
        if "grid" in centres:
            k = centres["grid"]
            if not is_count(k) or k ** z_dim > MAX_WIDTH:
                raise ConfigError(f"{key}.grid", f"must be a positive integer with grid**{z_dim} ≤ {MAX_WIDTH}, got {k!r}")
            c = grid_centres(z_dim, int(k), b)
        else:
            k = centres["random"]
            if not is_count(k):
                raise ConfigError(f"{key}.random", f"must be an integer in [1, {MAX_WIDTH}], got {k!r}")
            c = random_centres(z_dim, int(k), b, seed)
    elif centres is None:
        raise ConfigError(key, "the rbf basis needs centres: a list, {grid: k, box: b} or {random: K, box: b}")
    else:
        try:
            c = torch.as_tensor(centres, dtype=DTYPE)
        except (ValueError, TypeError, RuntimeError):
            c = torch.zeros(0)
        if c.ndim != 2 or c.shape[1] != z_dim or not 1 <= c.shape[0] <= MAX_WIDTH:
            raise ConfigError(key, f"must be 1 to {MAX_WIDTH} rows of {z_dim} numbers")
    return RBFBasis(c, width, normalized, vanish)


rbf.schema = {"centres": param("numbers_or_mapping"), "width": param(bound="positive"), "normalized": param("bool"),
              "vanish": param("choice", "product", "subtract")}
