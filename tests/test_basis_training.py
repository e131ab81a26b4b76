"""The slow time scale: hidden layers of an MLP basis trained on the squared Bellman error."""
import pytest
import torch
from conftest import CONFIGS

from mwmr_torch.core.config import ConfigError, load
from mwmr_torch.engine.problem import build

MLP = ["basis.kind=mlp", "basis.degrees=null", "basis.size=6", "basis.widths=[8]", "basis.train.lr=0.01", "basis.train.every=0.5"]


def problem(*extra):
    return build(load(CONFIGS / "vl2010_nonlinear_extrapolation.yaml", [*MLP, *extra]))


def test_loss_gradient_through_the_autograd_jacobian_matches_finite_differences():
    p = problem()
    tr, y = p.trainer, p.y0.clone()
    tr.observe(torch.tensor([[0.3, -0.7]], dtype=torch.float64))
    params = tr.params
    for q in params:
        q.requires_grad_(True)
    with torch.enable_grad():
        grads = torch.autograd.grad(tr.loss(y), params)
    for q in params:
        q.requires_grad_(False)
    g = torch.Generator().manual_seed(0)
    v = [torch.randn(q.shape, dtype=q.dtype, generator=g) for q in params]
    eps = 1e-6

    def loss_at(s):
        with torch.no_grad():
            for q, d in zip(params, v):
                q.add_(s * eps * d)
            out = float(tr.loss(y))
            for q, d in zip(params, v):
                q.sub_(s * eps * d)
        return out

    fd = (loss_at(1) - loss_at(-1)) / (2 * eps)
    an = sum(float((gq * d).sum()) for gq, d in zip(grads, v))
    assert an == pytest.approx(fd, rel=1e-5)


def test_updates_lower_the_bellman_loss_and_restore_fixed_parameters():
    p = problem("basis.train.steps=50")
    tr, y = p.trainer, p.y0.clone()
    tr.observe(torch.tensor([[0.5, 0.5]], dtype=torch.float64))
    before = tr.update(0.5, y)
    tr.observe(torch.tensor([[0.5, 0.5]], dtype=torch.float64))
    with torch.no_grad():
        after = float(tr.loss(y))
    assert after < 0.5 * before
    assert not any(q.requires_grad for q in tr.params) and tr.next_update == pytest.approx(1.0)


def test_value_and_jacobian_with_graph_equals_without():
    basis = problem().learner.basis
    z = torch.randn(5, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    a = basis.value_and_jacobian(z)
    b = basis.value_and_jacobian(z, create_graph=True)
    assert torch.allclose(a[0], b[0]) and torch.allclose(a[1], b[1])


def test_trainer_state_round_trips():
    p = problem()
    p.trainer.observe(torch.tensor([[0.2, 0.1]], dtype=torch.float64))
    p.trainer.update(0.5, p.y0)
    saved = p.trainer.state_dict()
    q = problem()
    q.trainer.load_state_dict(saved)
    for a, b in zip(p.learner.basis.parameters(), q.learner.basis.parameters()):
        assert torch.equal(a, b)
    assert q.trainer.next_update == p.trainer.next_update
    assert q.trainer.opt.state_dict()["state"].keys() == p.trainer.opt.state_dict()["state"].keys()


def test_a_batch_cannot_share_trained_features():
    cfg = load(CONFIGS / "vl2010_nonlinear_extrapolation.yaml", MLP)
    with pytest.raises(ConfigError, match="basis.train.lr"):
        build([cfg, cfg])


def test_a_basis_without_parameters_cannot_be_trained():
    with pytest.raises(ConfigError, match="basis.train.lr"):
        build(load(CONFIGS / "vl2010_nonlinear_extrapolation.yaml", ["basis.train.lr=0.01"]))


def value_error(run_dir, cfg):
    """Relative L2 error of V̂ = Ŵcᵀφ against V* = 0.5x1² + x2² over a 41×41 grid of [−1, 1]²."""
    p = build(cfg)
    ck = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    if ck.get("extra"):
        p.learner.basis.load_state_dict(ck["extra"]["trainer"]["basis"])
    Wc = p.learner.unpack(ck["y"], "Wc")[0]
    g = torch.linspace(-1, 1, 41, dtype=torch.float64)
    X = torch.cartesian_prod(g, g)
    V, V_star = p.learner.basis(X) @ Wc, 0.5 * X[:, 0] ** 2 + X[:, 1] ** 2
    return float((V - V_star).norm() / V_star.norm())


@pytest.mark.slow
@pytest.mark.parametrize("lr", [0.003, 0.0])  # trained hidden layers (measured 1.1 %), fixed (1.9 %)
def test_mlp_basis_learns_the_vl2010_value_within_2_percent(tmp_path, lr):
    from mwmr_torch.apps.train import train

    cfg = load(CONFIGS / "vl2010_nonlinear_mlp.yaml", [f"basis.train.lr={lr}"])
    run = train(cfg, tmp_path, progress=False)
    assert value_error(run, cfg) < 0.02


def test_a_trained_runs_final_hidden_layers_are_what_a_frozen_policy_uses(tmp_path):
    from mwmr_torch.apps.compare import trained_basis
    from mwmr_torch.apps.train import train

    cfg = load(CONFIGS / "vl2010_nonlinear_extrapolation.yaml", [*MLP, "duration=1.0"])
    run = train(cfg, tmp_path, progress=False)
    fixed = build(load(CONFIGS / "vl2010_nonlinear_extrapolation.yaml", [*MLP[:4]])).learner.basis
    got = trained_basis(run, fixed)
    saved = torch.load(run / "checkpoint.pt", weights_only=True)["extra"]["trainer"]["basis"]
    assert got is not fixed and all(torch.equal(got.state_dict()[k], v) for k, v in saved.items())
    assert not torch.equal(got.state_dict()["net.0.weight"], fixed.state_dict()["net.0.weight"])  # it did train
    assert trained_basis(tmp_path / "nowhere", fixed) is fixed
