"""Tracking controllers behind one interface: (t, x, x_r, internal state) → (τ, its rate).

Every controller knows only the nominal model (ρ = 0), like the learner; adaptive ones carry
internal states (e.g. network weights) that are integrated with the plant.
"""
from __future__ import annotations

import abc

import torch
from torch import nn

from ..tasks.task import TrackingTask


def col(gain) -> torch.Tensor:
    """A float or ``(B,)`` gain as a ``(B or 1, 1)`` column.

    Args:
        gain: float or tensor.
    """
    return torch.as_tensor(gain, dtype=torch.float64).reshape(-1, 1)


class TrackingController(nn.Module, abc.ABC):
    """Base of tracking controllers for a :class:`~mwmr_torch.tasks.task.TrackingTask`.

    Args:
        task: the tracking task (nominal model and reference).
    """

    name: str = "controller"
    internal_dim: int = 0

    def __init__(self, task: TrackingTask):
        super().__init__()
        self.task = task

    def initial_state(self, batch: int) -> torch.Tensor:
        """Internal state at t = 0, ``(B, k)`` (empty by default).

        Args:
            batch: B.
        """
        return torch.zeros(batch, self.internal_dim, dtype=torch.float64)

    @abc.abstractmethod
    def forward(self, t: float, x: torch.Tensor, xr: torch.Tensor, c: torch.Tensor):
        """(τ ``(B, m)``, ċ ``(B, k)``).

        Args:
            t: time.
            x: plant state ``(B, n)``.
            xr: reference state ``(B, n)``.
            c: internal state ``(B, k)``.
        """

    def split(self, x: torch.Tensor, xr: torch.Tensor):
        """Common pieces: e_q, e_v, v, v_r, v̇_r, f̄v, ḡ (nominal, at x).

        Args:
            x: plant state ``(B, n)``.
            xr: reference state ``(B, n)``.
        """
        k = x.shape[-1] // 2
        f, g = self.task.plant.f_and_g(x)
        hr = self.task.reference.h(xr)
        return x[:, :k] - xr[:, :k], x[:, k:] - xr[:, k:], x[:, k:], xr[:, k:], hr[:, k:], f[:, k:], g[:, k:]


def solve_input(gbar: torch.Tensor, accel: torch.Tensor) -> torch.Tensor:
    """τ with ḡ τ = accel (ḡ square and invertible on the Mecanum robot).

    Args:
        gbar: ``(B, k, m)``.
        accel: desired acceleration ``(B, k)``.
    """
    return torch.linalg.solve(gbar, accel)
