"""The literature's bases (StaF kernels, Gaussian RBFs), the StaF code's laws and samplers,
checked against independent formulas, autograd and finite differences."""
import math

import numpy as np
import pytest
import torch
from conftest import CONFIGS

from mwmr_torch import build, load
from mwmr_torch.bases import RBFBasis, StaFBasis, grid_centres
from mwmr_torch.core.config import ConfigError
from mwmr_torch.learning import Extrapolation, StaFActor, StaFCritic

S = 0.7
D = S * np.array([[0.0, 1.0], [0.8660, -0.5], [-0.8660, -0.5]])


def staf_matlab(x, D, v2, dbar):
    """ADPSEStaF1LEMK_Basis.m with normalize = 0, line by line (one state, numpy)."""
    nm = (x @ x + dbar) / (1 + v2 * (x @ x))
    sig, sig_p = np.zeros(len(D)), np.zeros((len(D), len(x)))
    for i, d in enumerate(D):
        sig[i] = math.exp(x @ (x + nm * d)) - 1
        sig_p[i] = (2 * x + nm * d + 2 * (1 - v2 * dbar) * x * (d @ x) / (1 + v2 * (x @ x)) ** 2) * math.exp(x @ (x + nm * d))
    return sig, sig_p


@pytest.mark.parametrize("v2, dbar", [(1.0, 1e-5), (0.5, 0.1), (0.0, 1.0)])
def test_staf_kernels_and_gradient_are_the_authors_formulas(v2, dbar):
    b = StaFBasis(D, dbar, v2)
    x = torch.tensor(np.random.default_rng(0).uniform(-1.5, 1.5, (50, 2)))
    phi, dphi = b.value_and_jacobian(x)
    for k in range(50):
        sig, sig_p = staf_matlab(x[k].numpy(), D, v2, dbar)
        assert np.allclose(phi[k].numpy(), sig, rtol=1e-13, atol=1e-15)
        assert np.allclose(dphi[k].numpy(), sig_p, rtol=1e-12, atol=1e-14)
    b.jacobian_mode = "reverse"  # autograd agrees with the closed form
    _, auto = b.value_and_jacobian(x)
    assert torch.allclose(auto, dphi, rtol=1e-12, atol=1e-14)


def test_staf_vanishes_at_the_origin_and_its_centres_follow_the_state():
    b = StaFBasis(D, 1e-5, 1.0)
    assert b(torch.zeros(1, 2)).abs().max() == 0
    x = torch.tensor([[2.0, -1.0]])
    nu = (5 + 1e-5) / (1 + 5)
    want = torch.exp((x * (x + nu * torch.tensor(D))).sum(-1)) - 1
    assert torch.allclose(b(x)[0], want, rtol=1e-14)


@pytest.mark.parametrize("vanish, normalized", [("product", False), ("product", True), ("subtract", False),
                                                ("subtract", True)])
def test_rbf_values_gradients_and_the_origin(vanish, normalized):
    c = grid_centres(2, 3, 1.0)
    b = RBFBasis(c, 0.7, normalized, vanish)
    z = torch.tensor(np.random.default_rng(1).uniform(-1, 1, (20, 2)))
    g = torch.exp(-((z[:, None] - c[None]) ** 2).sum(-1) / (2 * 0.49))
    g0 = torch.exp(-(c ** 2).sum(-1) / (2 * 0.49)).unsqueeze(0)
    if normalized:
        g, g0 = g / g.sum(-1, keepdim=True), g0 / g0.sum(-1, keepdim=True)
    want = (z * z).sum(-1, keepdim=True) * g if vanish == "product" else g - g0
    assert torch.allclose(b(z), want, rtol=1e-13)
    phi0, dphi0 = b.value_and_jacobian(torch.zeros(1, 2))
    assert phi0.abs().max() < 1e-15
    # product: ∇φ(0) = 0, so û(0) = 0 for any weights; subtract: it is not
    assert (dphi0.abs().max() < 1e-15) == (vanish == "product")
    _, dphi = b.value_and_jacobian(z)
    h = 1e-6
    for j in range(2):
        e = torch.zeros(2)
        e[j] = h
        fd = (b(z + e) - b(z - e)) / (2 * h)
        assert torch.allclose(dphi[..., j], fd, rtol=1e-7, atol=1e-9)


def test_rbf_centres_from_yaml():
    base = CONFIGS / "vl2010_nonlinear_extrapolation.yaml"
    p = build(load(base, ["basis={kind: rbf, centres: {grid: 4, box: 2.0}, width: 0.5}", "solver.compile=false"]))
    assert p.learner.basis.size == 16 and float(p.learner.basis.centres.abs().max()) == 2.0
    p = build(load(base, ["basis={kind: rbf, centres: {random: 7, box: [1.0, 3.0]}}", "seed=3"]))
    c = p.learner.basis.centres
    assert c.shape == (7, 2) and (c[:, 0].abs() <= 1).all() and (c[:, 1].abs() <= 3).all() and c[:, 1].abs().max() > 1
    for bad, key in (("basis={kind: rbf}", "basis.centres"), ("basis={kind: rbf, centres: {grid: 3, random: 2}}",
                                                              "basis.centres"),
                     ("basis={kind: rbf, centres: [[1.0, 2.0, 3.0]]}", "basis.centres"),
                     ("basis={kind: staf}", "basis.offsets"), ("basis={kind: staf, offsets: [[1.0]]}", "basis.offsets")):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            build(load(base, [bad]))


def test_a_quadratic_start_on_a_basis_without_its_terms_is_a_least_squares_fit():
    p = build(load(CONFIGS / "oscillator.yaml", ["basis={kind: rbf, centres: {grid: 5, box: 1.0}, width: 0.5}"]))
    L = p.learner
    z = torch.tensor(np.random.default_rng(2).uniform(-1, 1, (500, 2)))
    V0 = z[:, 0] ** 2 + 0.5 * z[:, 1] ** 2
    fit = L.basis(z) @ L.critic.W.reshape(-1)
    assert float(((fit - V0) ** 2).mean().sqrt() / (V0 ** 2).mean().sqrt()) < 0.02


def _random_law_inputs(B=3, K=4, N=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g, dtype=torch.float64)  # noqa: E731
    A = r(B, N, N)
    Gamma = A @ A.transpose(1, 2) + torch.eye(N)
    return r(B, N), r(B), Gamma, r(B, K, N), r(B, K), r(B, N), r(B, N), r(B, N), r(B, K, N)


@pytest.mark.parametrize("normalizer", ["plain", "gamma"])
def test_staf_critic_is_the_authors_law(normalizer):
    sigma, delta, Gamma, sk, dk, *_ = _random_law_inputs()
    law = StaFCritic(eta_c=0.3, beta=0.003, nu=0.05, normalizer=normalizer)
    Gs = (Gamma @ sigma.unsqueeze(-1)).squeeze(-1)
    rho = law.normalizer(sigma, Gs)
    for b in range(3):
        s, G = sigma[b], Gamma[b]
        want_rho = 1 + 0.05 * (s @ s if normalizer == "plain" else s @ G @ s)
        assert float(rho[b]) == pytest.approx(float(want_rho), rel=1e-14)
    dW, dG = law(sigma, delta, Gamma, Gs, rho)
    Gsk = sk @ Gamma.transpose(-1, -2)
    rk = law.normalizer(sk, Gsk)
    dWx, dGx = law.extrapolated(sk, dk, Gamma, Gsk, rk)
    for b in range(3):
        s, G, r = sigma[b], Gamma[b], rho[b]
        assert torch.allclose(dW[b], -0.3 * G @ s * delta[b] / r, rtol=1e-13)
        assert torch.allclose(dG[b], 0.003 * G - G @ torch.outer(s, s) @ G / r ** 2, rtol=1e-12)
        want_w = -sum(G @ sk[b, k] * dk[b, k] / rk[b, k] for k in range(4)) / 4
        want_g = -sum(G @ torch.outer(sk[b, k], sk[b, k]) @ G / rk[b, k] ** 2 for k in range(4)) / 4
        assert torch.allclose(dWx[b], want_w, rtol=1e-12) and torch.allclose(dGx[b], want_g, rtol=1e-12)
    assert StaFCritic(normalizer="gamma", gamma_points=False).extrapolated(sk, dk, Gamma, Gsk, rk)[1].abs().max() == 0


def test_gamma_bar_stops_gamma_growing_past_it():
    law = StaFCritic(gamma_bar=10.0)
    Gamma = torch.stack([torch.eye(2) * 5, torch.eye(2) * 20])
    dG = torch.ones(2, 2, 2)
    out = law.bound(Gamma, dG)
    assert (out[0] == 1).all() and (out[1] == 0).all()
    assert (StaFCritic().bound(Gamma, dG) == dG).all()


def test_staf_actor_is_the_authors_law():
    *_, Wa, Wc, D1, D1k = _random_law_inputs()
    sigma, _, _, sk, _, *_ = _random_law_inputs(seed=1)
    m2, mk = 1 + torch.rand(3, dtype=torch.float64), 1 + torch.rand(3, 4, dtype=torch.float64)
    for sign in (1, -1):
        law = StaFActor(eta_a1=1.2, eta_a2=0.01, eta_a=0.001, trajectory_sign=sign)
        out = law(Wa, Wc, D1, sigma, m2)
        x = law.extrapolated(Wa, Wc, D1k, sk, mk)
        for b in range(3):
            want = -1.2 * (Wa[b] - Wc[b]) - 0.01 * Wa[b] + sign * 0.001 * D1[b] * (sigma[b] @ Wc[b]) / (4 * m2[b])
            assert torch.allclose(out[b], want, rtol=1e-13)
            want_x = sum(D1k[b, k] * (sk[b, k] @ Wc[b]) / (4 * mk[b, k]) for k in range(4)) / 4
            assert torch.allclose(x[b], want_x, rtol=1e-13)


def test_state_sampler_follows_each_member_with_the_staf_spread():
    ex = Extrapolation(5, 2, torch.tensor([2.1, 2.1]), "state", spread=(1e-5, 1.0))
    z = torch.tensor([[0.5, -1.0], [0.0, 0.0]], dtype=torch.float64)
    pts = ex.points(z, 2)
    unit = ex.unit
    for b in range(2):
        r = float((z[b] ** 2).sum())
        want = z[b] + unit * 2.1 * (r + 1e-5) / (1 + r)
        assert torch.allclose(pts[b], want, rtol=1e-14)
    assert pts[1].abs().max() < 1e-4  # at the origin the points shrink to the d̄ scale
    grid = Extrapolation(25, 2, torch.tensor([2.0, 2.0]), "grid")
    assert sorted(set(grid.unit[:, 0].tolist())) == [-1.0, -0.5, 0.0, 0.5, 1.0]
    with pytest.raises(ConfigError, match="k\\*\\*2"):
        build(load(CONFIGS / "staf_vl2010_baseline.yaml", ["critic.extrapolation.points=24"]))


def test_the_staf_configs_build_with_the_authors_settings():
    p = build(load(CONFIGS / "staf_vl2010.yaml"))
    L = p.learner
    assert isinstance(L.critic.law, StaFCritic) and L.critic.law.gamma_bar == 1e5 and L.critic.law.plain
    assert torch.allclose(L.critic.W, torch.full((3,), 0.4)) and torch.allclose(L.actor.W, torch.full((3,), 0.28))
    assert torch.allclose(L.critic.Gamma, 250 * torch.eye(3, dtype=torch.float64))
    assert L.extrapolation.K == 1 and L.extrapolation.sampler == "state" and L.extrapolation.eta_c2 == 0.25
    b = build(load(CONFIGS / "staf_vl2010_baseline.yaml")).learner
    assert not b.critic.law.plain and not b.critic.law.gamma_points and b.actor.law.sign == -1
    assert b.extrapolation.K == 25
