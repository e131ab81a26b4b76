"""The nonlinear example of Vamvoudakis & Lewis, Automatica 46 (2010), Section 6.2.

    ẋ1 = −x1 + x2
    ẋ2 = −0.5 x1 − 0.5 x2 (1 − (cos 2x1 + 2)²) + (cos 2x1 + 2) u

With Q = I and R = 1 its optimal value is V*(x) = 0.5 x1² + x2² and
u*(x) = −(cos 2x1 + 2) x2.
"""
from __future__ import annotations

import torch

from ..core.registry import PLANTS
from .base import ControlAffinePlant


class VL2010Plant(ControlAffinePlant):
    """The two-state nonlinear plant with a known optimal value (no arguments)."""

    state_dim = 2
    input_dim = 1

    def f(self, x: torch.Tensor) -> torch.Tensor:
        """Drift.

        Args:
            x: state, ``(B, 2)``.
        """
        x1, x2 = x[..., 0], x[..., 1]
        c = torch.cos(2 * x1) + 2
        return torch.stack((-x1 + x2, -0.5 * x1 - 0.5 * x2 * (1 - c * c)), -1)

    def g(self, x: torch.Tensor) -> torch.Tensor:
        """Input matrix (0, cos 2x1 + 2)ᵀ.

        Args:
            x: state, ``(B, 2)``.
        """
        c = torch.cos(2 * x[..., 0]) + 2
        return torch.stack((torch.zeros_like(c), c), -1).unsqueeze(-1)

    #: the cost V* is optimal for: U = xᵀQx + uᵀRu
    optimal_cost = {"Q": [[1.0, 0.0], [0.0, 1.0]], "R": [[1.0]]}

    @staticmethod
    def optimal_value(x: torch.Tensor) -> torch.Tensor:
        """V*(x) = 0.5 x1² + x2².

        Args:
            x: state, ``(..., 2)``.
        """
        return 0.5 * x[..., 0] ** 2 + x[..., 1] ** 2

    @staticmethod
    def optimal_control(x: torch.Tensor) -> torch.Tensor:
        """u*(x) = −(cos 2x1 + 2) x2, ``(..., 1)``.

        Args:
            x: state, ``(..., 2)``.
        """
        return (-(torch.cos(2 * x[..., 0]) + 2) * x[..., 1]).unsqueeze(-1)


# ---- registered for configs (the same way a plugin is used) ----

PLANTS.register("vl2010", VL2010Plant)
