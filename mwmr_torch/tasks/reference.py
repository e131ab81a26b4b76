"""Reference systems ẋ_r = h_r(x_r) (9)."""
from __future__ import annotations

import torch
from torch import nn

from ..core.config import param
from ..core.registry import REFERENCES
from ..core.values import vector


class HarmonicReference(nn.Module):
    """q_r,i(t) = aᵢ cos(ωᵢ t + φᵢ) per axis, as the autonomous oscillator of
    docs/REPRODUCTION.md ("The paper's text, corrected"):

        x_r = (q_r, v_r),   h_r(x_r) = (v_r, −Ω² q_r),   Ω = diag(ω).

    The paper's reference is a = (0.5, 1, 1), ω = (2, 1, 0.5), φ = 0.

    Args:
        amplitude: ``(k,)`` amplitudes aᵢ.
        omega: ``(k,)`` angular frequencies ωᵢ (rad/s).
        phase: ``(k,)`` phases φᵢ (rad).
    """

    def __init__(self, amplitude, omega, phase):
        super().__init__()
        self.register_buffer("amplitude", torch.as_tensor(amplitude, dtype=torch.float64))
        self.register_buffer("omega", torch.as_tensor(omega, dtype=torch.float64))
        self.register_buffer("phase", torch.as_tensor(phase, dtype=torch.float64))
        self.dim = 2 * self.amplitude.shape[0]

    def h(self, xr: torch.Tensor) -> torch.Tensor:
        """h_r(x_r) = (v_r, −Ω² q_r).

        Args:
            xr: reference state, ``(B, 2k)``.
        """
        k = self.dim // 2
        return torch.cat((xr[..., k:], -(self.omega**2) * xr[..., :k]), -1)

    def initial_state(self) -> torch.Tensor:
        """x_r(0) = (a cos φ, −a ω sin φ), ``(2k,)``."""
        return self.at(torch.zeros((), dtype=self.amplitude.dtype))

    def at(self, t: torch.Tensor) -> torch.Tensor:
        """Closed-form x_r(t).

        Args:
            t: times, any shape ``(...)``; returns ``(..., 2k)``.
        """
        arg = self.omega * torch.as_tensor(t, dtype=self.omega.dtype).unsqueeze(-1) + self.phase
        return torch.cat((self.amplitude * torch.cos(arg), -self.amplitude * self.omega * torch.sin(arg)), -1)


# ---- registered for configs (the same way a plugin is used) ----

@REFERENCES.register("harmonic")
def harmonic(dim, amplitude=(0.5, 1.0, 1.0), omega=(2.0, 1.0, 0.5), phase=(0.0, 0.0, 0.0)) -> HarmonicReference:
    """q_r,i = aᵢ cos(ωᵢt + φᵢ) (9), as docs/REPRODUCTION.md corrects it.

    Args:
        dim: the plant's state size (positions and velocities).
        amplitude: aᵢ (a number or one per axis).
        omega: ωᵢ (rad/s).
        phase: φᵢ (rad).
    """
    k = dim // 2
    return HarmonicReference(vector(amplitude, k, "task.reference.amplitude"),
                             vector(omega, k, "task.reference.omega"), vector(phase, k, "task.reference.phase"))


harmonic.schema = {"amplitude": param(), "omega": param(), "phase": param()}
