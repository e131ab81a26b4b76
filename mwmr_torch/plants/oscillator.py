"""The converse-HJB nonlinear oscillator (Primbs, *Nonlinear optimal control: a receding
horizon approach*, Caltech 1999; FSimZoo.jl ``TwoDimensionalNonlinearOscillator``):

    ẋ1 = x2
    ẋ2 = −x1 (π/2 + atan 5x1) − 5x1² / (2(1 + 25x1²)) + 4x2 + 3u

With running cost x2² + u² (Q = diag(0, 1), R = 1) its optimal value is
V*(x) = x1²(π/2 + atan 5x1) + x2² and u*(x) = −3x2. V* is not a polynomial, so this is the
problem where bases differ. The drift is open-loop unstable (+4x2): a learner must start
from a stabilizing policy (u = −kx2 with k > 4/3).
"""
from __future__ import annotations

import math

import torch

from ..core.registry import PLANTS
from .base import ControlAffinePlant


class OscillatorPlant(ControlAffinePlant):
    """The converse-HJB oscillator (no arguments)."""

    state_dim = 2
    input_dim = 1
    #: the cost V* is optimal for: U = xᵀQx + uᵀRu
    optimal_cost = {"Q": [[0.0, 0.0], [0.0, 1.0]], "R": [[1.0]]}

    def __init__(self):
        super().__init__()
        self.register_buffer("G", torch.tensor([[0.0], [3.0]], dtype=torch.float64))

    def f(self, x: torch.Tensor) -> torch.Tensor:
        """Drift.

        Args:
            x: state, ``(B, 2)``.
        """
        x1, x2 = x[..., 0], x[..., 1]
        a = math.pi / 2 + torch.atan(5 * x1)
        return torch.stack((x2, -x1 * a - 5 * x1 * x1 / (2 * (1 + 25 * x1 * x1)) + 4 * x2), -1)

    def g(self, x: torch.Tensor) -> torch.Tensor:
        """Input matrix (0, 3)ᵀ.

        Args:
            x: state, ``(B, 2)``.
        """
        return self.G.expand(x.shape[0], -1, -1)

    @staticmethod
    def optimal_value(x: torch.Tensor) -> torch.Tensor:
        """V*(x) = x1²(π/2 + atan 5x1) + x2².

        Args:
            x: state, ``(..., 2)``.
        """
        x1 = x[..., 0]
        return x1 * x1 * (math.pi / 2 + torch.atan(5 * x1)) + x[..., 1] ** 2

    @staticmethod
    def optimal_control(x: torch.Tensor) -> torch.Tensor:
        """u*(x) = −3 x2, ``(..., 1)``.

        Args:
            x: state, ``(..., 2)``.
        """
        return (-3 * x[..., 1]).unsqueeze(-1)


# ---- registered for configs (the same way a plugin is used) ----

PLANTS.register("oscillator", OscillatorPlant)
