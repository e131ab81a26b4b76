"""Linear plant ẋ = A x + B u (any sizes), for checks against Riccati solutions."""
from __future__ import annotations

import torch

from ..core.config import param
from ..core.errors import ConfigError
from ..core.registry import PLANTS
from ..core.values import DTYPE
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

    def error_linearization(self, tracking: bool):
        """(A, B) themselves for regulation (the plant is linear); None for tracking.

        Args:
            tracking: the task tracks a reference.
        """
        return None if tracking else (self.A.cpu().numpy(), self.B.cpu().numpy())


# ---- registered for configs (the same way a plugin is used) ----

@PLANTS.register("linear")
def linear(A=None, B=None) -> LinearPlant:
    """ẋ = Ax + Bu (``plant.A``, ``plant.B``).

    Args:
        A: ``(n, n)``.
        B: ``(n, m)`` (a list: one input).
    """
    if A is None or B is None:
        raise ConfigError("plant.A" if A is None else "plant.B", "the linear plant needs both A and B")
    A = torch.as_tensor(A, dtype=DTYPE)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ConfigError("plant.A", f"must be a square matrix, got shape {list(A.shape)}")
    B = torch.as_tensor(B, dtype=DTYPE)
    B = B.unsqueeze(-1) if B.ndim == 1 else B
    if B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise ConfigError("plant.B", f"must have {A.shape[0]} rows, got shape {list(B.shape)}")
    return LinearPlant(A, B)


linear.schema = {"A": param(), "B": param()}
