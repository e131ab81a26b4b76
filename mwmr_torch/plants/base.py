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
        return spd_solve(gT @ g, gT)

    def dynamics(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """ẋ of the simulated plant (the nominal model unless overridden).

        Args:
            x: state, ``(B, n)``.
            u: input, ``(B, m)``.
        """
        return self.f(x) + (self.g(x) @ u.unsqueeze(-1)).squeeze(-1)

    def error_linearization(self, tracking: bool):
        """(A, B) of the task's error system about e = 0 in closed form, as NumPy arrays, where
        the plant has one (the LQR start and controller use it); None (the default): the
        framework linearizes the task by autograd.

        Args:
            tracking: the task tracks a reference (else it regulates to the origin).
        """
        return None


def spd_solve(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """A⁻¹B for a symmetric positive-definite A, by Gauss–Jordan elimination without pivoting
    (stable for such A), unrolled over A's m rows: plain elementwise operations, so that it
    compiles inside the compiled loop's ``while_loop`` (``torch.linalg.solve`` has no
    AOTInductor C shim: its fallback there failed the two-link example's compile).

    Args:
        A: ``(..., m, m)``, symmetric positive definite (gᵀg of a full-column-rank g).
        B: ``(..., m, k)``.
    """
    a, b = list(A.unbind(-2)), list(B.unbind(-2))
    for i in range(A.shape[-1]):  # over the input dimension m (2 or 3), not over data
        pivot = a[i][..., i:i + 1]
        a[i], b[i] = a[i] / pivot, b[i] / pivot
        for j in range(len(a)):
            if j != i:
                factor = a[j][..., i:i + 1]
                a[j], b[j] = a[j] - factor * a[i], b[j] - factor * b[i]
    return torch.stack(b, -2)
