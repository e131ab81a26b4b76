"""Control tasks: what the learner's state z is, and its nominal dynamics F(z), G(z).

* ``RegulationTask``: z = x, F = f, G = g.
* ``TrackingTask``: the augmented system of (12)–(13), z = (e, x_r) with e = x − x_r.
"""
from __future__ import annotations

import torch
from torch import nn

from ..plants import ControlAffinePlant
from .reference import HarmonicReference


def _matvec(M: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return (M @ v.unsqueeze(-1)).squeeze(-1)


class RegulationTask(nn.Module):
    """Drive x to 0: the learner's state is the plant state.

    Args:
        plant: the plant; its ``f``, ``g`` are the learner's model.
    """

    reference_dim = 0

    def __init__(self, plant: ControlAffinePlant):
        super().__init__()
        self.plant = plant
        self.z_dim = plant.state_dim
        self.error_dim = plant.state_dim

    def z(self, x: torch.Tensor, xr: torch.Tensor) -> torch.Tensor:
        """z = x.

        Args:
            x: plant state ``(B, n)``.
            xr: empty reference state ``(B, 0)``.
        """
        return x

    def model(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Nominal F(z) ``(B, n)``, G(z) ``(B, n, m)`` and the feed-forward input (zero).

        The plant input is τ = u + feed-forward.

        Args:
            z: learner state ``(B, n)``.
        """
        f, G = self.plant.f_and_g(z)
        return f, G, G.new_zeros(G.shape[0], G.shape[-1])

    def forward(self, z: torch.Tensor):
        """The model (so that ``torch.func.functional_call`` can evaluate it with other buffers).

        Args:
            z: learner state ``(B, n)``.
        """
        return self.model(z)

    def reference_rhs(self, xr: torch.Tensor) -> torch.Tensor:
        """ẋ_r (empty).

        Args:
            xr: reference state ``(B, 0)``.
        """
        return xr


class TrackingTask(nn.Module):
    """Track x_r: the augmented system (12)–(13) with z = (e, x_r) ∈ R^{2n}.

        F(z) = (f(e + x_r) − h_r(x_r) + g(e + x_r) τ_r(x_r),  h_r(x_r))
        G(z) = (g(e + x_r),  0)
        τ   = u + τ_r(x_r),   τ_r = g⁺(x_r)(h_r(x_r) − f(x_r))   (11)

    Args:
        plant: the plant; its nominal ``f``, ``g`` define F and G.
        reference: the reference system, with ``reference.dim == plant.state_dim``.
    """

    def __init__(self, plant: ControlAffinePlant, reference: HarmonicReference):
        super().__init__()
        if reference.dim != plant.state_dim:
            raise ValueError(f"reference state has {reference.dim} entries, the plant {plant.state_dim}")
        self.plant = plant
        self.reference = reference
        self.reference_dim = reference.dim
        self.z_dim = 2 * plant.state_dim
        self.error_dim = plant.state_dim

    def z(self, x: torch.Tensor, xr: torch.Tensor) -> torch.Tensor:
        """z = (x − x_r, x_r).

        Args:
            x: plant state ``(B, n)``.
            xr: reference state ``(B, n)``.
        """
        return torch.cat((x - xr, xr), -1)

    def steady_state_control(self, xr: torch.Tensor, hr: torch.Tensor | None = None) -> torch.Tensor:
        """τ_r(x_r) = g⁺(x_r)(h_r(x_r) − f(x_r)), g⁺ = (gᵀg)⁻¹gᵀ  (11).

        Args:
            xr: reference state ``(B, n)``.
            hr: h_r(x_r) if already at hand.
        """
        f, g = self.plant.f_and_g(xr)
        hr = self.reference.h(xr) if hr is None else hr
        return _matvec(self.plant.g_pinv(xr, g), hr - f)

    def model(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Nominal F(z) ``(B, 2n)``, G(z) ``(B, 2n, m)`` of (12)–(13) and τ_r ``(B, m)``.

        The plant input is τ = u + τ_r.

        Args:
            z: learner state ``(B, 2n)``.
        """
        n = self.plant.state_dim
        e, xr = z[..., :n], z[..., n:]
        x = e + xr
        hr = self.reference.h(xr)
        f, g = self.plant.f_and_g(x)
        tau_r = self.steady_state_control(xr, hr)
        F = torch.cat((f - hr + _matvec(g, tau_r), hr), -1)
        G = torch.cat((g, torch.zeros_like(g)), -2)
        return F, G, tau_r

    def forward(self, z: torch.Tensor):
        """The model (so that ``torch.func.functional_call`` can evaluate it with other buffers).

        Args:
            z: learner state ``(B, 2n)``.
        """
        return self.model(z)

    def reference_rhs(self, xr: torch.Tensor) -> torch.Tensor:
        """ẋ_r = h_r(x_r)  (9).

        Args:
            xr: reference state ``(B, n)``.
        """
        return self.reference.h(xr)
