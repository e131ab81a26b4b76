"""The two-link robot manipulator of Kamalapurkar, Dinh, Bhasin & Dixon, "Approximate optimal
trajectory tracking for continuous-time nonlinear systems", Automatica 51 (2015) — the
paper's [29] — written as a mwmr_torch plugin: a plant, a reference, a basis and a probing
signal, each named in ``two_link.yaml`` as ``two_link:Name``.

Nothing here is registered or installed: the YAML names these classes by import path and
the config's folder is searched first. Equations follow [29]'s Section 6 and the lab's
published simulation (scc-lab/publications-code, 2015-Automatica-RL-Tracking).
"""
from __future__ import annotations

import math

import torch
from torch import nn

from mwmr_torch.plants import ControlAffinePlant

F64 = torch.float64


class TwoLinkRobot(ControlAffinePlant):
    """M(q)q̈ + V_m(q, q̇)q̇ + F_d q̇ + F_s(q̇) = u, state x = (q₁, q₂, q̇₁, q̇₂):

        M  = [[p₁ + 2p₃c₂, p₂ + p₃c₂], [p₂ + p₃c₂, p₂]],
        V_m = [[−p₃s₂q̇₂, −p₃s₂(q̇₁ + q̇₂)], [p₃s₂q̇₁, 0]],
        F_d = diag(f_d1, f_d2),   F_s = (f_s1 tanh q̇₁, f_s2 tanh q̇₂),

    so f(x) = (q̇, M⁻¹(−V_m q̇ − F_d q̇ − F_s)) and g(x) = (0, M⁻¹).

    Args:
        p1: inertia parameter p₁.
        p2: inertia parameter p₂.
        p3: inertia parameter p₃.
        fd1: viscous friction of joint 1.
        fd2: viscous friction of joint 2.
        fs1: static friction of joint 1.
        fs2: static friction of joint 2.
    """

    state_dim = 4
    input_dim = 2

    def __init__(self, p1=3.473, p2=0.196, p3=0.242, fd1=5.3, fd2=1.1, fs1=8.45, fs2=2.35):
        super().__init__()
        self.register_buffer("p", torch.tensor([p1, p2, p3], dtype=F64))
        self.register_buffer("fd", torch.tensor([fd1, fd2], dtype=F64))
        self.register_buffer("fs", torch.tensor([fs1, fs2], dtype=F64))

    def _inverse_inertia(self, q2: torch.Tensor) -> torch.Tensor:
        """M(q)⁻¹ in closed form, ``(B, 2, 2)``."""
        p1, p2, p3 = self.p
        c = torch.cos(q2)
        a, b = p1 + 2 * p3 * c, p2 + p3 * c
        det = a * p2 - b * b
        return torch.stack((p2.expand_as(a), -b, -b, a), -1).reshape(-1, 2, 2) / det.reshape(-1, 1, 1)

    def f(self, x: torch.Tensor) -> torch.Tensor:
        """Drift, ``(B, 4)``.

        Args:
            x: ``(B, 4)``.
        """
        p3 = self.p[2]
        q2, v1, v2 = x[:, 1], x[:, 2], x[:, 3]
        s = torch.sin(q2)
        coriolis = torch.stack((-p3 * s * v2 * v1 - p3 * s * (v1 + v2) * v2, p3 * s * v1 * v1), -1)
        v = x[:, 2:]
        rhs = -coriolis - self.fd * v - self.fs * torch.tanh(v)
        acc = (self._inverse_inertia(q2) @ rhs.unsqueeze(-1)).squeeze(-1)
        return torch.cat((v, acc), -1)

    def g(self, x: torch.Tensor) -> torch.Tensor:
        """Input matrix (0; M⁻¹), ``(B, 4, 2)``.

        Args:
            x: ``(B, 4)``.
        """
        Minv = self._inverse_inertia(x[:, 1])
        return torch.cat((torch.zeros_like(Minv), Minv), -2)


class Oscillator(nn.Module):
    """q_d,i = aᵢ cos(ωᵢt), the reference of [29] (a = (1/2, 1/3), ω = (2, 3)), as the
    autonomous system ẋ_d = h(x_d) = (v_d, −Ω²q_d) that the tracking task needs. (The
    built-in ``harmonic`` reference is the same system; this one shows the contract.)

    Args:
        amplitude: aᵢ.
        omega: ωᵢ (rad/s).
    """

    def __init__(self, amplitude=(0.5, 1 / 3), omega=(2.0, 3.0)):
        super().__init__()
        self.register_buffer("amplitude", torch.tensor(amplitude, dtype=F64))
        self.register_buffer("omega", torch.tensor(omega, dtype=F64))
        self.dim = 2 * len(amplitude)

    def h(self, xr: torch.Tensor) -> torch.Tensor:
        """ẋ_d, ``(B, 4)``.

        Args:
            xr: ``(B, 4)``.
        """
        k = self.dim // 2
        return torch.cat((xr[:, k:], -(self.omega ** 2) * xr[:, :k]), -1)

    def initial_state(self) -> torch.Tensor:
        """x_d(0) = (a, 0), ``(4,)``."""
        return torch.cat((self.amplitude, torch.zeros_like(self.amplitude)))


class Basis23(nn.Module):
    """The 23 terms of [29]'s value-function basis over ζ = (e, x_d) ∈ R⁸ (the order of the
    lab's weight vector): ½e₁², ½e₂², e₁e₃, e₁e₄, e₂e₃, e₂e₄, ½e₁²e₂², then ½eᵢ²x_d,j² for
    i = 1…4, j = 1…4. ∇φ comes from autograd.
    """

    size = 23

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """φ(ζ), ``(B, 23)``.

        Args:
            z: ``(B, 8)``.
        """
        e, xd = z[:, :4], z[:, 4:]
        e1, e2, e3, e4 = e.unbind(-1)
        head = torch.stack((e1 * e1 / 2, e2 * e2 / 2, e1 * e3, e1 * e4, e2 * e3, e2 * e4, e1 * e1 * e2 * e2 / 2), -1)
        cross = (e * e).unsqueeze(-1) * (xd * xd).unsqueeze(-2) / 2  # (B, 4, 4): ½eᵢ²x_d,j²
        return torch.cat((head, cross.reshape(-1, 16)), -1)


class LabProbing(nn.Module):
    """The probing signal of the lab's simulation, added to the input until ``until``:

        n₁ = 2.55 tanh(2t)(20 sin(√232 πt) cos(√20 πt) + 6 sin(18e²t) + 20 cos(40t) cos(21t)),
        n₂ = 0.01 tanh(2t)(20 sin(√132 πt) cos(√10 πt) + 6 sin(8e t) + 20 cos(10t) cos(11t)).

    Branch-free in t (a float, or a ``(B, 1)`` tensor when members step on their own).

    Args:
        until: switch-off time (s).
    """

    def __init__(self, until=30.0):
        super().__init__()
        self.until = float(until)
        self.register_buffer("zero", torch.zeros((), dtype=F64))

    def forward(self, t) -> torch.Tensor:
        """Noise on both inputs, ``(1 or B, 2)``.

        Args:
            t: time (s).
        """
        t = torch.as_tensor(t, dtype=self.zero.dtype, device=self.zero.device).reshape(-1, 1)
        pi, e = math.pi, math.e
        ramp = torch.tanh(2 * t)
        n1 = 2.55 * ramp * (20 * torch.sin(math.sqrt(232) * pi * t) * torch.cos(math.sqrt(20) * pi * t)
                            + 6 * torch.sin(18 * e ** 2 * t) + 20 * torch.cos(40 * t) * torch.cos(21 * t))
        n2 = 0.01 * ramp * (20 * torch.sin(math.sqrt(132) * pi * t) * torch.cos(math.sqrt(10) * pi * t)
                            + 6 * torch.sin(8 * e * t) + 20 * torch.cos(10 * t) * torch.cos(11 * t))
        return torch.where(t <= self.until, torch.cat((n1, n2), -1), self.zero)
