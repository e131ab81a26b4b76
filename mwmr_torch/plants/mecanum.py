"""Three-wheel 90° Mecanum robot with slip: eqs. (1)–(8) of Zhang, Wang & Wu (2022).

State x = (q, v_q) ∈ R⁶ with q = (x, y, θ) and v_q = q̇ (inertial frame); input τ ∈ R³,
the wheel torques.

With the wheel-placement matrix A (rows (sin αᵢ, −cos αᵢ, −l), αᵢ = (2i−1)π/3, βᵢ = 0),
H⁻¹(θ) = A R(θ)ᵀ (5), so H(θ) = R(θ) A⁻¹ and Ḣ H⁻¹ = θ̇ S with S the planar rotation
generator. The nominal model (8) is

    q̇ = v_q,   v̇_q = f̄(q) v_q + ḡ(q) τ,
    f̄ = Ḣ H⁻¹ − μ H M⁻¹ H⁻¹,   ḡ = r H M⁻¹,

and the simulated robot adds the slip torque d = ḡ⁻¹ f̄_d with f̄_d = −ρ (f̄ v_q + ḡ τ),
i.e. v̇_q = (1 − ρ)(f̄ v_q + ḡ τ), exactly as the paper writes (8).
"""
from __future__ import annotations

import math
from typing import Mapping

import torch

from ..core.config import param
from ..core.errors import ConfigError
from ..core.registry import PLANTS
from ..core.values import DTYPE, is_number
from .base import ControlAffinePlant

#: Table I of the paper.
TABLE_I = {"m": 10.0, "l": 0.5, "r": 0.05, "I_theta": 5.0, "I_phi": 0.1, "mu": 1.0}


def small_matmul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b`` for the robot's 3×3 (and 3×1) products, batched: eagerly a matmul (one
    operation); traced for the compiled loop a broadcast product summed, which the compiler fuses
    into the loops around it (a matmul there is a BLAS call and a buffer of its own: 8 of them an
    evaluation).

    Args:
        a: ``(..., m, k)``.
        b: ``(..., k, n)``.
    """
    if torch.compiler.is_compiling():
        return (a.unsqueeze(-1) * b.unsqueeze(-3)).sum(-2)
    return a @ b


def rotation(theta: torch.Tensor, S: torch.Tensor | None = None) -> torch.Tensor:
    """R(θ) of eq. (1), body frame to inertial frame.

    Args:
        theta: heading, ``(B,)``.
        S: the planar rotation generator (the plant's ``S``). Given, and traced for the compiled
            loop, R = cos θ·(−S²) + sin θ·S + (I + S²): the same entries exactly (S² = diag(−1, −1,
            0)), without a stack of nine pieces, each of which AOTInductor writes through a tensor
            handle of its own, made and freed at every stage (the main job's whole step 0.83×).

    Returns:
        ``(B, 3, 3)``.
    """
    c, s = torch.cos(theta), torch.sin(theta)
    if S is not None and torch.compiler.is_compiling():
        S2 = small_matmul(S, S)
        eye = torch.eye(3, dtype=S.dtype, device=S.device)
        return c[..., None, None] * -S2 + s[..., None, None] * S + (eye + S2)
    o, z = torch.ones_like(c), torch.zeros_like(c)
    return torch.stack((c, -s, z, s, c, z, z, z, o), -1).reshape(*theta.shape, 3, 3)


class Mecanum3(ControlAffinePlant):
    """The three-wheel Mecanum robot of the paper, batched.

    Args:
        params: any of ``m, l, r, I_theta, I_phi, mu`` (Table I values by default).
        slip: slippage ρ ∈ (−1, 1) of the simulated robot; a float or a ``(B,)`` tensor
            (one value per batch member). The learner's model ``f, g`` is always ρ = 0.
    """

    state_dim = 6
    input_dim = 3
    per_member = ("slip",)

    def __init__(self, params: Mapping[str, float] | None = None, slip: float | torch.Tensor = 0.0):
        super().__init__()
        p = dict(TABLE_I)
        p.update(params or {})
        self.params = p
        alpha = torch.tensor([(2 * i - 1) * math.pi / 3 for i in (1, 2, 3)], dtype=torch.float64)
        A = torch.stack((torch.sin(alpha), -torch.cos(alpha), torch.full_like(alpha, -p["l"])), -1)
        m1, m2 = self.inertia_terms(p)
        M = torch.full((3, 3), m2, dtype=torch.float64) + (m1 - m2) * torch.eye(3, dtype=torch.float64)
        A_inv = torch.linalg.inv(A)
        M_inv = torch.linalg.inv(M)
        self.register_buffer("A", A)
        self.register_buffer("M", M)
        # body-frame pieces of f̄ and ḡ: H M⁻¹ H⁻¹ = R (A⁻¹M⁻¹A) Rᵀ,  ḡ = R (r A⁻¹M⁻¹)
        self.register_buffer("friction_body", p["mu"] * A_inv @ M_inv @ A)
        self.register_buffer("input_body", p["r"] * A_inv @ M_inv)
        self.register_buffer("input_body_inv", M @ A / p["r"])
        S = torch.zeros(3, 3, dtype=torch.float64)
        S[0, 1], S[1, 0] = -1.0, 1.0
        self.register_buffer("S", S)
        self.register_buffer("slip", torch.as_tensor(slip, dtype=torch.float64))

    @staticmethod
    def inertia_terms(p: Mapping[str, float]) -> tuple[float, float]:
        """m1, m2 of the inertia matrix M in (6).

        Args:
            p: parameters with ``m, l, r, I_theta, I_phi``.
        """
        m, l, r = p["m"], p["l"], p["r"]
        m1 = 4 * m * r**2 / 9 + p["I_theta"] * r**2 / (9 * l**2) + p["I_phi"]
        m2 = p["I_theta"] * r**2 / (9 * l**2) - 2 * m * r**2 / 9
        return m1, m2

    def H_inv(self, theta: torch.Tensor) -> torch.Tensor:
        """H⁻¹(θ) of (5), rows (sin(θ+αᵢ), −cos(θ+αᵢ), −l).

        Args:
            theta: heading, ``(B,)``.
        """
        return small_matmul(self.A, rotation(theta, self.S).transpose(-1, -2))

    def f_bar_v(self, q: torch.Tensor, v: torch.Tensor, R: torch.Tensor | None = None) -> torch.Tensor:
        """f̄(q) v_q of (8).

        Args:
            q: pose, ``(B, 3)``.
            v: inertial velocity, ``(B, 3)``.
            R: R(θ) if already at hand, ``(B, 3, 3)``.
        """
        R = rotation(q[..., 2], self.S) if R is None else R
        body_v = small_matmul(R.transpose(-1, -2), v.unsqueeze(-1))
        friction = small_matmul(R, small_matmul(self.friction_body, body_v)).squeeze(-1)
        # θ̇ S v with S the rotation generator: (−θ̇ v_y, θ̇ v_x, 0)
        return v[..., 2:3] * small_matmul(v.unsqueeze(-2), self.S.T).squeeze(-2) - friction

    def g_bar(self, q: torch.Tensor, R: torch.Tensor | None = None) -> torch.Tensor:
        """ḡ(q) = r H M⁻¹ of (8).

        Args:
            q: pose, ``(B, 3)``.
            R: R(θ) if already at hand, ``(B, 3, 3)``.
        """
        return small_matmul(rotation(q[..., 2], self.S) if R is None else R, self.input_body)

    def f(self, x: torch.Tensor) -> torch.Tensor:
        """Nominal drift (v_q, f̄ v_q).

        Args:
            x: state ``(B, 6)``.
        """
        return torch.cat((x[..., 3:], self.f_bar_v(x[..., :3], x[..., 3:])), -1)

    def g(self, x: torch.Tensor) -> torch.Tensor:
        """Nominal input matrix (0₃ₓ₃; ḡ).

        Args:
            x: state ``(B, 6)``.
        """
        gb = self.g_bar(x[..., :3])
        return torch.cat((torch.zeros_like(gb), gb), -2)

    def f_and_g(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Nominal f(x) and g(x) sharing one R(θ).

        Args:
            x: state ``(B, 6)``.
        """
        q, v = x[..., :3], x[..., 3:]
        R = rotation(q[..., 2], self.S)
        gb = self.g_bar(q, R)
        return torch.cat((v, self.f_bar_v(q, v, R)), -1), torch.cat((torch.zeros_like(gb), gb), -2)

    def g_pinv(self, x: torch.Tensor, g: torch.Tensor | None = None) -> torch.Tensor:
        """g⁺ = (0₃ₓ₃, ḡ⁻¹) with ḡ⁻¹ = (1/r) M A R(θ)ᵀ in closed form, ``(B, 3, 6)``.

        Args:
            x: state, ``(B, 6)``.
            g: unused (the closed form needs only θ).
        """
        gb_inv = small_matmul(self.input_body_inv, rotation(x[..., 2], self.S).transpose(-1, -2))
        return torch.cat((torch.zeros_like(gb_inv), gb_inv), -1)

    def dynamics(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """The slipping robot (8): v̇_q = f̄v_q + ḡτ + ḡd = (1 − ρ)(f̄ v_q + ḡ τ).

        Args:
            x: state ``(B, 6)``.
            u: wheel torques τ, ``(B, 3)``.
        """
        q, v = x[..., :3], x[..., 3:]
        R = rotation(q[..., 2], self.S)
        acc = self.f_bar_v(q, v, R) + small_matmul(self.g_bar(q, R), u.unsqueeze(-1)).squeeze(-1)
        return torch.cat((v, (1 - self.slip).unsqueeze(-1) * acc), -1)

    def error_linearization(self, tracking: bool):
        """(A, B) of the tracking error dynamics about e = 0 at θ = 0, dropping the θ̇S v term:
        ė = [[0, I], [0, −μ H M⁻¹ H⁻¹]] e + [[0], [ḡ]] u. With Table I values the friction block
        is (μ/m1)·I and ḡḡᵀ is constant, so the LQR value eᵀPe does not depend on θ. None for
        regulation (autograd's linearization).

        Args:
            tracking: the task tracks a reference.
        """
        if not tracking:
            return None
        import numpy as np

        q0 = torch.zeros(1, 3, dtype=torch.float64)
        eye = torch.eye(3, dtype=torch.float64)
        friction = -self.f_bar_v(q0.expand(3, -1), eye).T  # columns: −f̄ e_j with θ̇ = 0 rows
        A = np.zeros((6, 6))
        A[:3, 3:] = np.eye(3)
        A[3:, 3:] = -friction.numpy()
        B = np.zeros((6, 3))
        B[3:] = self.g_bar(q0)[0].numpy()
        return A, B


# ---- registered for configs (the same way a plugin is used) ----

@PLANTS.register("mecanum3")
def mecanum3(slip=0.0, m=TABLE_I["m"], l=TABLE_I["l"], r=TABLE_I["r"], I_theta=TABLE_I["I_theta"],  # noqa: E741
             I_phi=TABLE_I["I_phi"], mu=TABLE_I["mu"]) -> Mecanum3:
    """The paper's robot (1)–(8); Table I values by default (``plant.params``).

    Args:
        slip: slippage ρ ∈ (−1, 1), ``(B,)`` (``plant.slip``).
        m: mass (kg).
        l: wheel distance from the centre (m).
        r: wheel radius (m).
        I_theta: moment of inertia of the body.
        I_phi: moment of inertia of a wheel.
        mu: friction coefficient.
    """
    params = {"m": m, "l": l, "r": r, "I_theta": I_theta, "I_phi": I_phi, "mu": mu}
    for k, v in params.items():
        if not is_number(v) or not v > 0:
            raise ConfigError(f"plant.params.{k}", f"must be a positive number, got {v!r}")
    slip = torch.as_tensor(slip, dtype=DTYPE)
    if not bool(((slip > -1) & (slip < 1)).all()):
        raise ConfigError("plant.slip", "the slippage ρ must lie in (−1, 1)")
    return Mecanum3(params, slip)


mecanum3.per_member = ("slip",)
mecanum3.schema = {"slip": param("scalar")}
