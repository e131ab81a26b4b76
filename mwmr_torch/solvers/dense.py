"""Dense output: the state inside an accepted step from its stages, so that logging times
need not be landed on. Dormand–Prince 5(4)'s continuous extension is the 4th-order
interpolant that SciPy's RK45 and MATLAB's ode45 sample with (Hairer, Nørsett & Wanner,
Solving ODEs I, §II.6; the coefficients as SciPy writes them)."""
from __future__ import annotations

from dataclasses import dataclass

import torch

#: y(t₀ + θh) = y₀ + h Σ_s k_s Σ_m P[s][m] θ^(m+1), one row per stage of Dormand–Prince 5(4)
DOPRI5_DENSE = (
    (1.0, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432),
    (0.0, 0.0, 0.0, 0.0),
    (0.0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799),
    (0.0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072),
    (0.0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632),
    (0.0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844),
    (0.0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423),
)


def weights(theta: torch.Tensor, h, P: torch.Tensor) -> torch.Tensor:
    """h·b_s(θ) of every stage, ``(..., S)``: the interpolant's weights of the stages at the
    fractions ``theta`` of a step of size ``h`` (a float, or a tensor broadcasting against
    ``theta[..., None]``).

    Args:
        theta: ``(...)``.
        h: the step's size.
        P: the dense-output matrix as a tensor, transposed: ``(powers, S)``.
    """
    return h * torch.stack([theta ** (m + 1) for m in range(P.shape[0])], -1) @ P


@dataclass
class DenseStep:
    """One accepted step's interpolant over ``[t0, t0 + h]``, from its stages:
    y(t0 + θh) = y0 + h Σ_s b_s(θ) k_s with b_s(θ) = Σ_m P[s][m] θ^(m+1).

    Attributes:
        t0: the step's start, a float or ``(B, 1)`` per row.
        h: its size, as ``t0``.
        y0: the state at its start ``(B, D)``.
        K: the step's stages ``(S, B, D)``.
        P: the method's dense-output matrix (S rows of M; dopri5's by default).
    """

    t0: float | torch.Tensor
    h: float | torch.Tensor
    y0: torch.Tensor
    K: torch.Tensor
    P: tuple = DOPRI5_DENSE

    def __call__(self, t: float | torch.Tensor) -> torch.Tensor:
        """The state at ``t`` (a float, or ``(B, 1)`` per row), ``(B, D)``.

        Args:
            t: a time inside the step.
        """
        if not torch.is_tensor(t) and not torch.is_tensor(self.t0):
            return self.at([t])[0]
        theta = (t - self.t0) / self.h  # (B, 1)
        w = weights(theta[..., 0], self.h, torch.tensor(self.P, dtype=self.y0.dtype, device=self.y0.device).T)  # (B, S)
        return self.y0 + torch.einsum("bs,sbd->bd", w, self.K)

    def at(self, times) -> torch.Tensor:
        """The states at several times of one step (``t0`` and ``h`` floats), ``(T, B, D)``:
        one matrix product for all of them.

        Args:
            times: the times, a sequence of floats inside the step.
        """
        S, B, D = self.K.shape
        W = []
        for t in times:
            theta = (t - self.t0) / self.h
            pw = [self.h * theta ** (m + 1) for m in range(len(self.P[0]))]
            W.append([sum(p * q for p, q in zip(row, pw)) for row in self.P])
        W = torch.tensor(W, dtype=self.y0.dtype, device=self.y0.device)  # (T, S)
        return torch.addmm(self.y0.reshape(1, -1), W, self.K.reshape(S, -1)).reshape(len(times), B, D)

    def rows(self, idx: torch.Tensor) -> DenseStep:
        """The interpolant of some rows (per-row ``t0`` and ``h``).

        Args:
            idx: row indices ``(n,)``.
        """
        def pick(v):
            return v[idx] if torch.is_tensor(v) else v
        return DenseStep(pick(self.t0), pick(self.h), self.y0[idx], self.K[:, idx], self.P)


@dataclass
class KeptSamples:
    """States already interpolated at some times: what a checkpoint keeps of the step past
    its sample (the samples still inside that step), so that a resumed run takes exactly the
    samples the uninterrupted one takes, at the cost of those states only.

    Attributes:
        times: the times, increasing.
        ys: the states at them ``(T, B, D)``.
    """

    times: list
    ys: torch.Tensor

    def at(self, times) -> torch.Tensor:
        """The kept states at ``times`` (each one of :attr:`times`), ``(T, B, D)``.

        Args:
            times: a sequence of kept times.
        """
        return self.ys[[self.times.index(t) for t in times]]
