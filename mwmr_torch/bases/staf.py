"""State-following (StaF) kernels of Kamalapurkar, Rosenfeld & Dixon, *Efficient model-based
reinforcement learning for approximate online optimal control*, Automatica 74 (2016) 247–258,
as the authors' ``Two-State-System/ADPSEStaF1LEMK_Basis.m`` with ``normalize = 0``:

    σᵢ(x) = exp(xᵀcᵢ(x)) − 1,   cᵢ(x) = x + ν(x)dᵢ,   ν(x) = (xᵀx + d̄)/(1 + v₂xᵀx)

Each kernel's centre cᵢ follows the state at an offset ν(x)dᵢ that shrinks to √d̄-scale as
x → 0, so a few weights suffice *near the current state*: the approximation is local, and the
weights track V* around x(t) as the state moves (the basis as a function is global, but a
single weight vector only fits V* near one state).
"""
from __future__ import annotations

import torch

from ..core.config import param
from ..core.errors import ConfigError
from ..core.registry import BASES
from ..core.values import DTYPE, MAX_WIDTH
from .base import Basis


class StaFBasis(Basis):
    """StaF exponential kernels over z ∈ R^n (term i from offset dᵢ, in the order given).

    ``jacobian_mode`` ``"auto"`` (default) uses the closed form of the authors' code,
    ∇σᵢ = (2x + νdᵢ + 2(1 − v₂d̄)(dᵢᵀx)x/(1 + v₂xᵀx)²)·exp(xᵀcᵢ) (ν's own gradient
    included); ``"forward"``/``"reverse"`` use autograd.

    Args:
        offsets: ``(L, n)`` offsets dᵢ.
        dbar: d̄ > 0 (the offsets' scale at the origin).
        v2: v₂ ≥ 0 (how fast the offsets' scale saturates at 1/v₂).
    """

    local = True  # one weight vector fits V* near the current state only (the bench scores it along the run)

    def __init__(self, offsets, dbar: float = 1e-5, v2: float = 1.0):
        super().__init__()
        d = torch.as_tensor(offsets, dtype=torch.float64)
        if d.ndim != 2 or d.shape[0] < 1:
            raise ValueError("offsets must be an (L, n) matrix")
        self.size, self.in_dim = d.shape
        self.register_buffer("offsets", d)
        self.dbar, self.v2 = float(dbar), float(v2)

    def _parts(self, z):
        s = (z * z).sum(-1, keepdim=True)                            # (B, 1) xᵀx
        nu = (s + self.dbar) / (1 + self.v2 * s)                     # (B, 1)
        xd = z @ self.offsets.T.to(z)                                # (B, L) dᵢᵀx
        return s, nu, xd, torch.exp(s + nu * xd)                    # exp(xᵀcᵢ)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """σ(z), ``(B, L)``.

        Args:
            z: ``(B, n)``.
        """
        return self._parts(z)[3] - 1

    def value_and_jacobian(self, z: torch.Tensor, create_graph: bool = False):
        """σ ``(B, L)`` and ∇σ ``(B, L, n)`` (closed form unless ``jacobian_mode`` asks for autograd).

        Args:
            z: ``(B, n)``.
            create_graph: autograd with a graph (no trained parameters here: same values).
        """
        if self.jacobian_mode != "auto" or create_graph:
            return super().value_and_jacobian(z, create_graph)
        s, nu, xd, ex = self._parts(z)
        dnu = 2 * (1 - self.v2 * self.dbar) / (1 + self.v2 * s) ** 2   # (B, 1): ∂ν/∂x = dnu·x
        grad = (2 * z.unsqueeze(1) + nu.unsqueeze(-1) * self.offsets.to(z).unsqueeze(0)
                + (dnu * xd).unsqueeze(-1) * z.unsqueeze(1))         # (B, L, n)
        return ex - 1, grad * ex.unsqueeze(-1)


# ---- registered for configs (the same way a plugin is used) ----

@BASES.register("staf")
def staf(z_dim, offsets=None, dbar=1e-5, v2=1.0) -> StaFBasis:
    """State-following kernels (Kamalapurkar, Rosenfeld & Dixon 2016), one per offset.

    Args:
        z_dim: n_z.
        offsets: ``(L, n_z)`` offsets dᵢ (required).
        dbar: d̄ > 0.
        v2: v₂ ≥ 0.
    """
    if offsets is None:
        raise ConfigError("basis.offsets", "the staf basis needs its offsets dᵢ, e.g. [[0, 0.7], [0.606, -0.35], ...]")
    try:
        d = torch.as_tensor(offsets, dtype=DTYPE)
    except (ValueError, TypeError, RuntimeError):
        d = torch.zeros(0)
    if d.ndim != 2 or d.shape[1] != z_dim or not 1 <= d.shape[0] <= MAX_WIDTH or not bool(torch.isfinite(d).all()):
        raise ConfigError("basis.offsets", f"must be 1 to {MAX_WIDTH} rows of {z_dim} finite numbers")
    return StaFBasis(d, dbar, v2)


staf.schema = {"dbar": param(bound="positive"), "v2": param(bound="non_negative")}
