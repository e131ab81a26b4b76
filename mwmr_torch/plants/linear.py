"""Linear plant ẋ = A x + B u (any sizes), for checks against Riccati solutions."""
from __future__ import annotations

import torch

from .base import ControlAffinePlant


class LinearPlant(ControlAffinePlant):
    """ẋ = A x + B u.

    Args:
        A: ``(n, n)`` state matrix.
        B: ``(n, m)`` input matrix.
    """

    def __init__(self, A: torch.Tensor, B: torch.Tensor):
        super().__init__()
        A = torch.as_tensor(A)
        B = torch.as_tensor(B, dtype=A.dtype)
        if B.ndim == 1:
            B = B.unsqueeze(-1)
        self.register_buffer("A", A)
        self.register_buffer("B", B)
        self.state_dim, self.input_dim = B.shape

    def f(self, x: torch.Tensor) -> torch.Tensor:
        """A x.

        Args:
            x: state, ``(B, n)``.
        """
        return x @ self.A.T

    def g(self, x: torch.Tensor) -> torch.Tensor:
        """B, broadcast over the batch.

        Args:
            x: state, ``(B, n)``.
        """
        return self.B.expand(x.shape[0], -1, -1)
