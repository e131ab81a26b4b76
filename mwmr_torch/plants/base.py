"""Abstract control-affine plant  ẋ = f(x) + g(x) u."""
from __future__ import annotations

import abc

import torch
from torch import nn


class ControlAffinePlant(nn.Module, abc.ABC):
    """A batched control-affine plant.

    Subclasses give the learner's (nominal) model ``f`` and ``g`` and may override
    ``dynamics`` with the simulated robot, which can differ from the model (slip).

    Shapes: ``x`` is ``(B, n)``, ``u`` is ``(B, m)``, ``f(x)`` is ``(B, n)`` and
    ``g(x)`` is ``(B, n, m)``.
    """

    state_dim: int
    input_dim: int

    @abc.abstractmethod
    def f(self, x: torch.Tensor) -> torch.Tensor:
        """Drift of the nominal model.

        Args:
            x: state, ``(B, n)``.
        """

    @abc.abstractmethod
    def g(self, x: torch.Tensor) -> torch.Tensor:
        """Input matrix of the nominal model.

        Args:
            x: state, ``(B, n)``.
        """

    def f_and_g(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(f(x), g(x))`` together (subclasses may share work between them).

        Args:
            x: state, ``(B, n)``.
        """
        return self.f(x), self.g(x)

    def g_pinv(self, x: torch.Tensor, g: torch.Tensor | None = None) -> torch.Tensor:
        """Left pseudo-inverse g⁺ = (gᵀg)⁻¹gᵀ of the nominal input matrix, ``(B, m, n)``
        (subclasses with a closed form override it: a batched solve is slow to call).

        Args:
            x: state, ``(B, n)``.
            g: g(x) if already at hand, ``(B, n, m)``.
        """
        g = self.g(x) if g is None else g
        gT = g.transpose(-1, -2)
        return torch.linalg.solve(gT @ g, gT)

    def dynamics(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """ẋ of the simulated plant (the nominal model unless overridden).

        Args:
            x: state, ``(B, n)``.
            u: input, ``(B, m)``.
        """
        return self.f(x) + (self.g(x) @ u.unsqueeze(-1)).squeeze(-1)
