import math

import pytest
import torch

from mwmr_torch import LinearPlant, Mecanum3, VL2010Plant
from mwmr_torch.plants import TABLE_I


def test_table_i_inertia():
    p = Mecanum3()
    m1, m2 = Mecanum3.inertia_terms(TABLE_I)
    assert m2 == pytest.approx(0.0, abs=1e-15)  # ERRATA: m2 = 0 exactly with Table I
    assert m1 == pytest.approx(4 * 10 * 0.05**2 / 9 + 5 * 0.05**2 / (9 * 0.25) + 0.1)
    torch.testing.assert_close(p.M, p.M.T)
    assert torch.linalg.eigvalsh(p.M).min() > 0


def test_mass_matrix_symmetric_positive_definite_for_other_parameters():
    p = Mecanum3({"m": 30.0, "I_theta": 1.0, "I_phi": 0.01})
    assert p.M[0, 1] != 0
    torch.testing.assert_close(p.M, p.M.T)
    assert torch.linalg.eigvalsh(p.M).min() > 0


def paper_H(theta, l=0.5):
    """H(θ) as the inverse of the printed H⁻¹(θ) of (5)."""
    a = math.pi / 3
    Hinv = torch.stack([
        torch.stack([torch.sin(theta + a), -torch.cos(theta + a), -l * torch.ones_like(theta)]),
        torch.stack([-torch.sin(theta), torch.cos(theta), -l * torch.ones_like(theta)]),
        torch.stack([torch.sin(theta - a), -torch.cos(theta - a), -l * torch.ones_like(theta)]),
    ])
    return torch.linalg.inv(Hinv), Hinv


@pytest.mark.parametrize("params", [{}, {"m": 30.0, "I_theta": 1.0}])
def test_nominal_dynamics_equal_paper_fbar_gbar(params):
    """With ρ = 0 the simulated v̇ equals f̄v + ḡτ built from the printed formulas (8)."""
    torch.manual_seed(1)
    plant = Mecanum3(params, slip=0.0)
    p = plant.params
    m1, m2 = Mecanum3.inertia_terms(p)
    M = torch.full((3, 3), m2) + (m1 - m2) * torch.eye(3)
    for _ in range(5):
        x = torch.randn(6)
        tau = torch.randn(3)
        theta = x[2].clone().requires_grad_(True)
        H, Hinv = paper_H(theta, p["l"])
        dH = torch.stack([torch.autograd.grad(H.flatten()[k], theta, retain_graph=True)[0] for k in range(9)]).reshape(3, 3)
        H, Hinv = H.detach(), Hinv.detach()
        Hdot = dH * x[5]
        fbar = Hdot @ Hinv - p["mu"] * H @ torch.linalg.inv(M) @ Hinv
        gbar = p["r"] * H @ torch.linalg.inv(M)
        expected = fbar @ x[3:] + gbar @ tau
        got = plant.dynamics(x[None], tau[None])[0]
        torch.testing.assert_close(got[:3], x[3:])
        torch.testing.assert_close(got[3:], expected)
        # and the learner's model f + g τ is the same
        torch.testing.assert_close(plant.f(x[None])[0] + plant.g(x[None])[0] @ tau, got)


def test_wheel_space_equations():
    """q̈ from (8) equals d/dt of (5) with Φ̈ from (6) when ρ = 0 (C = 0)."""
    plant = Mecanum3()
    p = plant.params
    x = torch.tensor([0.2, -0.1, 0.7, 0.3, -0.4, 0.9])
    tau = torch.tensor([0.5, -1.0, 0.25])
    H, Hinv = paper_H(x[2])
    phidot = Hinv @ x[3:] / p["r"]                                  # (5)
    phiddot = torch.linalg.solve(plant.M, tau - p["mu"] * phidot)     # (6)
    h = 1e-6
    Hp, _ = paper_H(x[2] + h * x[5])
    Hm, _ = paper_H(x[2] - h * x[5])
    Hdot = (Hp - Hm) / (2 * h)
    qddot = p["r"] * (Hdot @ phidot + H @ phiddot)                    # (7) with ρ = 0
    torch.testing.assert_close(plant.dynamics(x[None], tau[None])[0, 3:], qddot, rtol=1e-7, atol=1e-9)


def test_slip_scales_the_acceleration_per_member():
    slip = torch.tensor([0.1, -0.1, 0.0])
    plant = Mecanum3(slip=slip)
    x = torch.randn(1, 6).expand(3, -1)
    tau = torch.randn(1, 3).expand(3, -1)
    nominal = Mecanum3().dynamics(x[:1], tau[:1])[0]
    got = plant.dynamics(x, tau)
    for b in range(3):
        torch.testing.assert_close(got[b, 3:], (1 - slip[b]) * nominal[3:])
        torch.testing.assert_close(got[b, :3], x[b, 3:])


def test_equal_wheel_torques_only_rotate():
    plant = Mecanum3()
    x = torch.zeros(1, 6)
    x[0, 2] = 0.4
    acc = plant.dynamics(x, torch.ones(1, 3))[0, 3:]
    assert acc[:2].abs().max() < 1e-14 and abs(acc[2]) > 0


def test_gbar_gram_is_constant():
    plant = Mecanum3()
    m1 = plant.M[0, 0]
    for theta in (0.0, 1.0, -2.5):
        g = plant.g_bar(torch.tensor([[0.0, 0.0, theta]]))[0]
        torch.testing.assert_close(g @ g.T, (0.05 / m1) ** 2 * torch.diag(torch.tensor([2 / 3, 2 / 3, 4 / 3])))


def test_viscous_damping_rate():
    """f̄v = θ̇Sv − (μ/m1)v with Table I values (ERRATA)."""
    plant = Mecanum3()
    v = torch.tensor([[0.3, -0.2, 0.0]])
    fv = plant.f_bar_v(torch.tensor([[0.0, 0.0, 0.9]]), v)
    torch.testing.assert_close(fv, -(1.0 / plant.M[0, 0]) * v)


def test_linear_and_vl2010():
    A = torch.tensor([[0.0, 1.0], [-2.0, -3.0]])
    B = torch.tensor([0.0, 1.0])
    lin = LinearPlant(A, B)
    x, u = torch.tensor([[1.0, 2.0]]), torch.tensor([[0.5]])
    torch.testing.assert_close(lin.dynamics(x, u), (A @ x[0] + B * 0.5)[None])
    vl = VL2010Plant()
    x = torch.tensor([[0.3, -0.7]])
    c = math.cos(0.6) + 2
    expected = torch.tensor([[-0.3 - 0.7, -0.15 + 0.35 * (1 - c * c) + c * 2.0]])
    torch.testing.assert_close(vl.dynamics(x, torch.tensor([[2.0]])), expected)


def test_mecanum_closed_form_pseudo_inverse_matches_the_generic_solve():
    from mwmr_torch.plants import ControlAffinePlant
    plant = Mecanum3()
    x = torch.randn(5, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(3)) * 3
    closed = plant.g_pinv(x)
    generic = ControlAffinePlant.g_pinv(plant, x)
    assert torch.allclose(closed, generic, rtol=1e-12, atol=1e-12)
    assert torch.allclose(closed @ plant.g(x), torch.eye(3, dtype=torch.float64).expand(5, 3, 3), atol=1e-12)


@pytest.mark.parametrize("m", [1, 2, 3, 5])
def test_the_generic_pseudo_inverse_is_the_moore_penrose_one(m):
    """plants.base.spd_solve (Gauss–Jordan on gᵀg, plain operations that compile inside the
    loop) against LAPACK's pseudo-inverse, including an ill-conditioned g (cond ~1e4)."""
    from mwmr_torch.plants.base import spd_solve

    gen = torch.Generator().manual_seed(m)
    g = torch.randn(7, 2 * m + 1, m, dtype=torch.float64, generator=gen)
    g[0, :, -1] = g[0, :, 0] + 1e-4 * g[0, :, -1]  # nearly dependent columns
    gT = g.transpose(-1, -2)
    got = spd_solve(gT @ g, gT)
    want = torch.linalg.pinv(g)
    rel = (got - want).abs().amax((-1, -2)) / want.abs().amax((-1, -2))
    assert rel[1:].max() < 1e-12 and rel[0] < 1e-6, rel
    torch.testing.assert_close(spd_solve(torch.eye(m, dtype=torch.float64) * 4, torch.ones(m, 1, dtype=torch.float64)),
                               torch.full((m, 1), 0.25, dtype=torch.float64), rtol=0, atol=0)


def test_the_traced_robot_equals_the_eager_one():
    """Traced for the compiled loop, R(θ) is built from S without a stack (mecanum.rotation):
    exported, it gives the eager entries bit for bit, and the robot's f, g, g⁺ and dynamics the
    eager values to rounding (their small products are summed by the compiler, not by BLAS)."""
    from mwmr_torch.plants.mecanum import rotation

    class All(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.plant = Mecanum3(slip=0.1)

        def forward(self, x, u):
            p = self.plant
            f, g = p.f_and_g(x)
            return rotation(x[..., 2], p.S), f, g, p.g_pinv(x), p.dynamics(x, u), p.H_inv(x[..., 2])

    m = All()
    x = torch.tensor([[0.3, -0.2, 2.1, 0.5, -1.1, 0.7], [1.0, 2.0, -4.0, 0.0, 0.3, -0.2]], dtype=torch.float64)
    u = torch.tensor([[1.5, -0.5, 0.2], [0.0, 2.0, -1.0]], dtype=torch.float64)
    exported = torch.export.export(m, (x, u), strict=True)
    assert not any(n.target == torch.ops.aten.stack.default for n in exported.graph.nodes)  # the traced form
    got, want = exported.module()(x, u), m(x, u)
    assert torch.equal(got[0], want[0])
    for a, b in zip(got[1:], want[1:]):
        torch.testing.assert_close(a, b, rtol=1e-14, atol=1e-15)
    R = want[0]
    assert torch.equal(R[:, 2], torch.tensor([[0.0, 0.0, 1.0]] * 2, dtype=torch.float64))
    torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(2, 3, 3),
                               rtol=0, atol=1e-15)
