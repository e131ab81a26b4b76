"""Example 1 of Vrabie & Lewis, *Neural network approach to continuous-time direct adaptive
optimal control for partially unknown nonlinear systems*, Neural Networks 22 (2009) (as in
OpenControl's ``examples/vrabie2009.py``):

    ẋ1 = −x1 + x2
    ẋ2 = −0.5 (x1 + x2) + 0.5 x2 sin² x1 + sin(x1) u

With Q = I and R = 1 its optimal value is V*(x) = 0.5 x1² + x2² and u*(x) = −x2 sin x1.
The input vanishes where sin x1 = 0: the state can be steered only while x1 ≠ 0.
"""
from __future__ import annotations

import torch

from ..core.registry import PLANTS
from .base import ControlAffinePlant


class Vrabie2009Plant(ControlAffinePlant):
    """The two-state plant of Vrabie & Lewis (2009), example 1 (no arguments)."""

    state_dim = 2
    input_dim = 1
    #: the cost V* is optimal for: U = xᵀQx + uᵀRu
    optimal_cost = {"Q": [[1.0, 0.0], [0.0, 1.0]], "R": [[1.0]]}

    def f(self, x: torch.Tensor) -> torch.Tensor:
        """Drift.

        Args:
            x: state, ``(B, 2)``.
        """
        x1, x2 = x[..., 0], x[..., 1]
        s = torch.sin(x1)
        return torch.stack((-x1 + x2, -0.5 * (x1 + x2) + 0.5 * x2 * s * s), -1)

    def g(self, x: torch.Tensor) -> torch.Tensor:
        """Input matrix (0, sin x1)ᵀ.

        Args:
            x: state, ``(B, 2)``.
        """
        s = torch.sin(x[..., 0])
        return torch.stack((torch.zeros_like(s), s), -1).unsqueeze(-1)

    @staticmethod
    def optimal_value(x: torch.Tensor) -> torch.Tensor:
        """V*(x) = 0.5 x1² + x2².

        Args:
            x: state, ``(..., 2)``.
        """
        return 0.5 * x[..., 0] ** 2 + x[..., 1] ** 2

    @staticmethod
    def optimal_control(x: torch.Tensor) -> torch.Tensor:
        """u*(x) = −x2 sin x1, ``(..., 1)``.

        Args:
            x: state, ``(..., 2)``.
        """
        return (-x[..., 1] * torch.sin(x[..., 0])).unsqueeze(-1)


# ---- registered for configs (the same way a plugin is used) ----

PLANTS.register("vrabie2009", Vrabie2009Plant)
