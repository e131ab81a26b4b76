"""Bellman-error extrapolation [24]: the batched terms, and learning without probing noise."""
import numpy as np
import pytest
import torch
from conftest import CONFIGS
from test_laws import F16_A, F16_B, riccati_weights
from test_learning import learn, rel

from mwmr_torch.core.config import ConfigError, load
from mwmr_torch.engine.problem import build
from mwmr_torch.learning.laws import GradientCritic, ModifiedActor, NormalizedLeastSquares

G = torch.Generator().manual_seed(5)


def rand(*shape):
    return torch.randn(*shape, dtype=torch.float64, generator=G)


def test_critic_terms_are_the_point_average_of_29():
    B, K, N = 2, 4, 5
    sigma, delta = rand(B, K, N), rand(B, K)
    A = rand(B, N, N)
    Gamma = A @ A.transpose(-1, -2) + torch.eye(N, dtype=torch.float64)
    law = NormalizedLeastSquares(eta_c=3.0, beta=0.2, nu=torch.tensor([0.5, 2.0], dtype=torch.float64))
    Gs = sigma @ Gamma.transpose(-1, -2)
    m2 = law.normalizer(sigma, Gs)
    dW, dGamma = law.extrapolated(sigma, delta, Gamma, Gs, m2)
    for b in range(B):
        nu = float(law.nu[b])
        ref_W = sum(-Gamma[b] @ sigma[b, k] * delta[b, k] / (1 + nu * sigma[b, k] @ Gamma[b] @ sigma[b, k])
                    for k in range(K)) / K
        ref_G = sum(-torch.outer(Gamma[b] @ sigma[b, k], Gamma[b] @ sigma[b, k]) / (1 + nu * sigma[b, k] @ Gamma[b] @ sigma[b, k])
                    for k in range(K)) / K
        assert torch.allclose(dW[b], ref_W, rtol=1e-12) and torch.allclose(dGamma[b], ref_G, rtol=1e-12)


def test_gradient_critic_and_actor_terms():
    B, K, N = 3, 2, 4
    sigma, delta, Wa, Wc, D1 = rand(B, K, N), rand(B, K), rand(B, N), rand(B, N), rand(B, K, N)
    law = GradientCritic(eta_c=2.0)
    m2 = law.normalizer(sigma, None)
    assert torch.allclose(m2, (1 + (sigma**2).sum(-1)) ** 2)
    dW, dG = law.extrapolated(sigma, delta, None, None, m2)
    assert dG is None and torch.allclose(dW, -(sigma * (delta / m2).unsqueeze(-1)).mean(1))
    actor = ModifiedActor(eta_a1=1.0, eta_a2=0.0, eta_a=0.8)
    ref = 0.8 / 4 * torch.stack([sum(D1[b, k] * (sigma[b, k] @ Wc[b]) / m2[b, k] for k in range(K)) / K for b in range(B)])
    assert torch.allclose(actor.extrapolated(Wa, Wc, D1, sigma, m2), ref, rtol=1e-12)


@pytest.mark.parametrize("config,members", [
    ("optimal_q1.yaml", 1),                       # (29), ν = 0, the points' forgetting β₂
    ("vl2010_nonlinear_extrapolation.yaml", 1),
    ("vl2010_linear_f16_extrapolation.yaml", 2),  # two members with their own ηc and β
    ("staf_vl2010.yaml", 1),                      # StaF: ρ², the points' Γ̇ not scaled by η_c2
    ("staf_vl2010_baseline.yaml", 1),             # StaF without the points' Γ̇
])
def test_the_rows_weighted_product_equals_the_trajectorys_and_the_points_terms_added(config, members, monkeypatch):
    """A law's row weights (Ŵ̇c and Γ̇ of the trajectory and the K points as one product over
    the rows of ΓS) give the derivative its forward and extrapolated rates give, added as
    before, to rounding, block by block, at a state away from the start (Γ not diagonal)."""
    cfg = load(CONFIGS / config)
    cfgs = [cfg] if members == 1 else [
        dict(cfg, critic=dict(cfg["critic"], eta_c=cfg["critic"]["eta_c"] * (1 + k), beta=0.05 * k)) for k in range(members)]
    p = build(cfgs)
    L, y = p.learner, p.y0.clone()
    N = L.basis.size
    g = torch.Generator().manual_seed(5)
    y[:, L.slices["Wc"]] += torch.randn(y.shape[0], N, dtype=y.dtype, generator=g)
    G = torch.randn(y.shape[0], N, N, dtype=y.dtype, generator=g)
    y[:, L.slices["Gamma"]] += 0.1 * (G @ G.transpose(1, 2)).reshape(y.shape[0], -1)
    law = L.critic.law
    assert law.row_weights(torch.ones(y.shape[0], 3, dtype=y.dtype), 1.0) is not None
    with torch.no_grad():
        joint = L(0.3, y)
        monkeypatch.setattr(type(law), "row_weights", lambda self, m2, eta2: None)
        added = L(0.3, y)
    for key in ("Wc", "Wa", "Gamma"):
        a, b = joint[:, L.slices[key]], added[:, L.slices[key]]
        assert float((a - b).abs().max()) <= 1e-12 * float(b.abs().max()), key


def test_points_fixed_or_redrawn_per_logging_index():
    cfg = load(CONFIGS / "vl2010_nonlinear_extrapolation.yaml", ["critic.extrapolation.box=[0.5, 2.0]"])
    ex = build(cfg).learner.extrapolation
    pts = ex.points(torch.zeros(1, 2, dtype=torch.float64), 2)[0]
    assert pts.shape == (30, 2) and pts[:, 0].abs().max() <= 0.5 and pts[:, 1].abs().max() <= 2.0
    assert pts[:, 1].abs().max() > 1.5  # the box is used, not the unit cube
    assert not ex.at_log_time(7)  # fixed points
    ex.resample = True
    assert ex.at_log_time(7)
    a = ex.unit.clone()
    ex.at_log_time(8)
    assert not torch.equal(a, ex.unit)
    ex.at_log_time(7)
    assert torch.equal(a, ex.unit)  # the same draw for the same index (resume-safe)


def test_points_drawn_ahead_are_each_index_s_own_draw():
    """at_log_time draws DRAWS_AHEAD indices at once: in order, across a block's end and after
    a jump back (a resume), every index gets exactly its own draw (the orbit's rows too)."""
    from mwmr_torch.learning.extrapolation import DRAWS_AHEAD

    ex = build(load(CONFIGS / "optimal_q1.yaml", ["duration=2"])).learner.extrapolation
    assert ex.sampler == "orbit" and ex.redraws
    for index in [*range(1, DRAWS_AHEAD + 3), 5, 6, 3 * DRAWS_AHEAD]:
        assert ex.at_log_time(index)
        unit, rows = ex.draw(index)
        assert torch.equal(ex.unit, unit) and torch.equal(ex.rows, rows), index
        assert torch.equal(ex.orbit_states, ex.orbit[rows]), index


def test_reference_sampler_moves_with_each_members_reference():
    cfg = load(CONFIGS / "paper_rho_pos.yaml", ["critic.extrapolation.points=5", "critic.extrapolation.sampler=reference",
                                                "critic.extrapolation.box=0.1"])
    L = build(cfg).learner
    z = rand(3, 12)
    pts = L.extrapolation.points(z, 6)
    assert pts.shape == (3, 5, 12)
    assert torch.equal(pts[:, :, 6:], z[:, None, 6:].expand(-1, 5, -1)) and pts[:, :, :6].abs().max() <= 0.1


@pytest.mark.parametrize("over, key", [(["critic.extrapolation.points=-1"], "critic.extrapolation.points"),
                                       (["critic.extrapolation.points=2.5"], "critic.extrapolation.points"),
                                       (["critic.extrapolation.sampler=lattice"], "critic.extrapolation.sampler"),
                                       (["critic.extrapolation.eta_c2=-1"], "critic.extrapolation.eta_c2"),
                                       (["critic.extrapolation.box=[1, 2, 3]"], "critic.extrapolation.box"),
                                       (["critic.extrapolation.box=0"], "critic.extrapolation.box")])
def test_bad_extrapolation_settings_name_the_key(over, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        build(load(CONFIGS / "vl2010_nonlinear_extrapolation.yaml", over))


def test_vl2010_nonlinear_learns_without_probing():
    Wc, Wa = learn("vl2010_nonlinear_extrapolation.yaml", 20.0)
    assert rel(Wc, [0.5, 0.0, 1.0]) < 0.01 and rel(Wa, [0.5, 0.0, 1.0]) < 0.01, (Wc, Wa)


def test_f16_learns_riccati_weights_from_extrapolation_alone_and_not_without_it():
    """A pair on one setup with no probing: extrapolation at 30 points converges; without the
    points (the only change) the weights stay off."""
    _, W = riccati_weights(F16_A, F16_B, np.eye(3), np.eye(1))
    Wc, Wa = learn("vl2010_linear_f16_extrapolation.yaml", 20.0)
    assert rel(Wc, W) < 0.01 and rel(Wa, W) < 0.01, (Wc, W)
    Wc_none, _ = learn("vl2010_linear_f16_extrapolation.yaml", 20.0, ["critic.extrapolation.points=0"])
    assert rel(Wc_none, W) > 0.1, Wc_none


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_random_stabilizable_linear_systems_learn_riccati_weights(seed):
    rng = np.random.default_rng(seed)
    n, m = 3, 1 + seed % 2
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    assert np.linalg.matrix_rank(np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(n)])) == n
    _, W = riccati_weights(A, B, np.eye(n), np.eye(m))
    _, W0 = riccati_weights(A, B, 5 * np.eye(n), np.eye(m))  # an admissible, non-optimal start
    cfg = load(CONFIGS / "vl2010_linear_f16_extrapolation.yaml",
               [f"plant.A={A.tolist()}", f"plant.B={B.tolist()}", f"critic.W0={W0.tolist()}", f"actor.W0={W0.tolist()}"])
    p = build(cfg)
    with torch.no_grad():
        st = p.solver.advance(p.learner, p.solver.init(p.learner, 0.0, p.y0), 30.0)
    Wc = p.learner.unpack(st.y, "Wc")[0].numpy()
    assert rel(Wc, W) < 0.01, (Wc, W)
