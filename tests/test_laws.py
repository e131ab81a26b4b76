"""The laws and the Bellman error against known answers (HJB solutions, explicit formulas)."""
import numpy as np
import pytest
import torch
from conftest import CONFIGS

from mwmr_torch import GradientCritic, ModifiedActor, NormalizedLeastSquares, VL2010Actor
from mwmr_torch.core.config import load
from mwmr_torch.engine.problem import build

scipy_linalg = pytest.importorskip("scipy.linalg")

F16_A = np.array([[-1.01887, 0.90506, -0.00215], [0.82225, -1.07741, -0.17555], [0.0, 0.0, -1.0]])
F16_B = np.array([[0.0], [0.0], [1.0]])


def riccati_weights(A, B, Q, R):
    P = scipy_linalg.solve_continuous_are(A, B, Q, R)
    n = A.shape[0]
    return P, np.array([P[i, j] * (1 if i == j else 2) for i in range(n) for j in range(i, n)])


def problem_at(config, states, W, **over):
    sets = [f"critic.W0={list(map(float, W))}", f"actor.W0={list(map(float, W))}"] + [f"{k}={v}" for k, v in over.items()]
    p = build(load(CONFIGS / config, sets))
    L = p.learner
    y = p.y0.expand(len(states), -1).clone()
    y[:, L.slices["x"]] = states
    return L, y


def test_bellman_error_vanishes_at_vl2010_optimum():
    torch.manual_seed(0)
    x = 2 * torch.rand(64, 2) - 1
    L, y = problem_at("vl2010_nonlinear.yaml", x, [0.5, 0.0, 1.0], **{"probing.kind": "none"})
    ev = L.evaluate(0.0, y)
    assert ev.delta.abs().max() < 1e-12
    torch.testing.assert_close(ev.u_hat[:, 0], -(torch.cos(2 * x[:, 0]) + 2) * x[:, 1])
    # at δ = 0 with ηa2 = ηa = 0 nothing moves
    d = ev.dy
    assert d[:, L.slices["Wc"]].abs().max() < 1e-12 and d[:, L.slices["Wa"]].abs().max() < 1e-12


def test_bellman_error_vanishes_at_riccati_weights():
    P, W = riccati_weights(F16_A, F16_B, np.eye(3), np.eye(1))
    torch.manual_seed(1)
    x = torch.randn(32, 3)
    L, y = problem_at("vl2010_linear_f16.yaml", x, W, **{"probing.kind": "none"})
    ev = L.evaluate(0.0, y)
    assert ev.delta.abs().max() < 1e-10
    torch.testing.assert_close(ev.u_hat, -(x @ torch.tensor(P @ F16_B)), rtol=1e-10, atol=1e-12)


def test_discounted_bellman_error_on_a_scalar_system():
    """ẋ = a x + b u, U = q x² + r u², discount γ: V = p x² with
    2ap − γp − b²p²/r + q = 0 (the discounted Riccati equation)."""
    a, b, q, r, g = 0.5, 2.0, 3.0, 0.5, 0.1
    p = ((2 * a - g) + np.sqrt((2 * a - g) ** 2 + 4 * b * b * q / r)) / (2 * b * b / r)
    cfg = {"plant": {"kind": "linear", "A": [[a]], "B": [b]}, "task": {"kind": "regulation"},
           "basis": {"kind": "polynomial", "degrees": [2]}, "cost": {"Q": q, "R": r, "discount": g},
           "critic": {"W0": p}, "actor": {"W0": p}, "probing": {"kind": "none"}}
    from mwmr_torch.core.config import resolve
    L = build(resolve(cfg)).learner
    y = L.initial_state(torch.tensor([[0.7], [-1.3]]), torch.zeros(2, 0))
    assert L.evaluate(0.0, y).delta.abs().max() < 1e-12


def test_normalized_least_squares_rates_eq29():
    torch.manual_seed(2)
    N = 4
    sigma, delta = torch.randn(2, N), torch.randn(2)
    A = torch.randn(2, N, N)
    Gamma = A @ A.transpose(-1, -2) + torch.eye(N)
    law = NormalizedLeastSquares(eta_c=torch.tensor([2.0, 0.5]), beta=0.01, nu=0.3)
    Gs = (Gamma @ sigma.unsqueeze(-1)).squeeze(-1)
    m2 = law.normalizer(sigma, Gs)
    dW, dG = law(sigma, delta, Gamma, Gs, m2)
    for b, eta in enumerate((2.0, 0.5)):
        s = sigma[b]
        m2b = 1 + 0.3 * s @ Gamma[b] @ s
        torch.testing.assert_close(m2[b], m2b)
        torch.testing.assert_close(dW[b], -eta * Gamma[b] @ s * delta[b] / m2b)
        torch.testing.assert_close(dG[b], -eta * (-0.01 * Gamma[b] + Gamma[b] @ torch.outer(s, s) @ Gamma[b] / m2b))
        torch.testing.assert_close(dG[b], dG[b].T)


def test_actor_laws_eq34_and_vl2010():
    torch.manual_seed(3)
    N = 5
    Wa, Wc, sigma = torch.randn(1, N), torch.randn(1, N), torch.randn(1, N)
    D1 = torch.randn(N, N)
    D1 = D1 @ D1.T
    D1Wa = (D1 @ Wa[0])[None]
    m2 = torch.tensor([1.7])
    got = ModifiedActor(0.8, 0.01, 0.2)(Wa, Wc, D1Wa, sigma, m2)[0]
    expected = -0.8 * (Wa[0] - Wc[0]) - 0.01 * Wa[0] + 0.2 / 4 * D1 @ Wa[0] * (sigma[0] @ Wc[0]) / 1.7
    torch.testing.assert_close(got, expected)
    got = VL2010Actor(3.0, 0.5)(Wa, Wc, D1Wa, sigma, m2)[0]
    torch.testing.assert_close(got, -3.0 * (0.5 * (Wa[0] - Wc[0]) - D1 @ Wa[0] * (sigma[0] @ Wc[0]) / 1.7 / 4))
    law = GradientCritic(2.0)
    m2 = law.normalizer(sigma, None)
    torch.testing.assert_close(m2[0], (1 + sigma[0] @ sigma[0]) ** 2)
    dW, dG = law(sigma, torch.tensor([0.3]), None, None, m2)
    assert dG is None
    torch.testing.assert_close(dW[0], -2.0 * sigma[0] * 0.3 / m2[0])


def test_learner_D1Wa_matches_explicit_D1():
    """D₁Ŵa = ∇φ G R⁻¹ Gᵀ ∇φᵀ Ŵa, here checked through the actor law with ηa1 = ηa2 = 0."""
    cfg_over = {"probing.kind": "none", "actor.eta_a1": 0.0, "actor.eta_a": 4.0, "cost.R": 2.0}
    torch.manual_seed(4)
    x = torch.randn(3, 3)
    W = torch.randn(6).tolist()
    L, y = problem_at("vl2010_linear_f16.yaml", x, W, **cfg_over)
    ev = L.evaluate(0.0, y)
    _, dphi = L.basis.value_and_jacobian(ev.z)
    _, G, _ = L.task.model(ev.z)
    D1 = dphi @ G @ G.transpose(-1, -2) @ dphi.transpose(-1, -2) / 2.0
    Wv = torch.tensor(W)
    gs = L.critic.law.normalizer(ev.sigma, (L.unpack(y, "Gamma") @ ev.sigma.unsqueeze(-1)).squeeze(-1))
    expected = (D1 @ Wv) * ((ev.sigma @ Wv) / gs).unsqueeze(-1)
    torch.testing.assert_close(ev.dy[:, L.slices["Wa"]], expected)
