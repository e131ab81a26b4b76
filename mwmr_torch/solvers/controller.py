"""The step-size controller of the adaptive methods, apart from the tableau and the stepping
(as torchode's and diffrax's step-size controllers): one formula, used by the shared step on
Python floats and by per-member stepping on ``(n, 1)`` tensors."""
from __future__ import annotations

import math

import torch
from torch import nn

#: an error norm below this counts as this (so that 0 needs no branch: the factor saturates)
TINY = 1e-300


class _Floats:
    """Python-float operations (the shared step: one host read per trial, then floats)."""

    @staticmethod
    def where(cond, a, b):
        return a if cond else b

    @staticmethod
    def clip(x, lo=-math.inf, hi=math.inf):
        return min(max(x, lo), hi)

    @staticmethod
    def maximum(a, b):
        return max(a, b)

    @staticmethod
    def finite_or_inf(x):
        return x if math.isfinite(x) else math.inf


class _Tensors:
    """Elementwise tensor operations (per-member stepping: branch-free, compiles as one graph)."""

    where = staticmethod(torch.where)

    @staticmethod
    def clip(x, lo=None, hi=None):
        return x.clamp(min=lo, max=hi)

    @staticmethod
    def maximum(a, b):
        return torch.maximum(a, b) if torch.is_tensor(b) else a.clamp(min=b)

    @staticmethod
    def finite_or_inf(x):
        return torch.where(torch.isfinite(x), x, torch.full_like(x, math.inf))


FLOATS, TENSORS = _Floats(), _Tensors()


def scaled_rms(err: torch.Tensor, y0: torch.Tensor, y1: torch.Tensor, rtol, atol) -> torch.Tensor:
    """Each row's scaled RMS error, ``(B,)``: the norm every adaptive stepper judges a trial on.

    Args:
        err: local error estimate ``(B, D)``.
        y0: state at the start of the step ``(B, D)``.
        y1: state at its end ``(B, D)``.
        rtol: relative tolerance (a float, or a 0-d tensor: the compiled loop's input).
        atol: absolute tolerance (likewise).
    """
    return (err / (atol + rtol * torch.maximum(y0.abs(), y1.abs()))).pow(2).mean(-1).sqrt()


class IntegralController(nn.Module):
    """Error-per-step ("integral", I) control (Hairer, Nørsett & Wanner, Solving ODEs I, II.4):
    the next step is h·clip(safety·err^(−1/order), min_factor, max_factor); after a rejection
    the step does not grow; a step shortened to land on a time does not shrink the next one.

    Args:
        order: the order of the error estimate's lower solution plus one (5 for dopri5).
        safety: safety factor.
        min_factor: smallest ratio per step (also after a non-finite error).
        max_factor: largest ratio per step (also after a zero error).
        max_step: largest step.
    """

    def __init__(self, order: int = 5, safety: float = 0.9, min_factor: float = 0.2, max_factor: float = 10.0,
                 max_step: float = math.inf):
        super().__init__()
        self.order, self.safety = order, float(safety)
        self.min_factor, self.max_factor, self.max_step = float(min_factor), float(max_factor), float(max_step)

    def accept(self, err, h, h_wish, rejected, xp=FLOATS):
        """Judge a trial: ``(accepted, the next step to try)``, the one acceptance rule of every
        stepper (the shared step on floats; per-member stepping and the compiled loop on
        ``(n, 1)`` tensors). A non-finite error rejects the trial with the smallest factor.

        Args:
            err: scaled RMS error of the trial (:func:`scaled_rms`); float or ``(n, 1)``.
            h: the step just tried.
            h_wish: the step the controller had asked for.
            rejected: whether the previous trial of this step was rejected.
            xp: :data:`FLOATS` or :data:`TENSORS`.
        """
        err = xp.finite_or_inf(err)
        return err <= 1, self.propose(err, h, h_wish, rejected, xp)

    def propose(self, err, h, h_wish, rejected, xp=FLOATS):
        """The next step size to try, accepted or not.

        Args:
            err: scaled RMS error of the trial (inf where non-finite); float or ``(n, 1)``.
            h: the step just tried (may be shorter than ``h_wish`` to land on a time).
            h_wish: the step the controller had asked for.
            rejected: whether the previous trial of this step was rejected.
            xp: :data:`FLOATS` or :data:`TENSORS`.

        Returns:
            The next step: after an accepted trial (``err ≤ 1``) the next step's size, after a
            rejected one the smaller step to retry.
        """
        f = xp.clip(self.safety * xp.maximum(err, TINY) ** (-1 / self.order), self.min_factor, self.max_factor)
        grow = xp.where(rejected, xp.clip(f, hi=1.0), f)
        h_ok = xp.clip(xp.where(h < h_wish, xp.maximum(h * grow, h_wish), h * grow), hi=self.max_step)
        return xp.where(err <= 1, h_ok, h * f)
