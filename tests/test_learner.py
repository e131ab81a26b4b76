"""The closed loop ODE: batching, dtypes, and its pieces against the paper's definitions."""
import pytest
import torch
from conftest import CONFIGS

from mwmr_torch import RK4
from mwmr_torch.core.config import ConfigError, load
from mwmr_torch.engine.problem import build


def integrate(problem, T, solver=None):
    solver = solver or RK4(0.01)
    with torch.no_grad():
        st = solver.init(problem.learner, 0.0, problem.y0)
        return solver.advance(problem.learner, st, T).y


def test_batch_equals_members_run_one_by_one():
    base = CONFIGS / "paper_rho_pos.yaml"
    sets = [["plant.slip=0.1"], ["plant.slip=-0.1", "critic.eta_c=2.0", "actor.eta_a1=1.2"],
            ["plant.slip=0.2", "plant.x0=[1.0, 1.0, 1.0, 0.1, 0.0, 0.0]", "critic.W0=150.0", "probing.scale=0.5"]]
    cfgs = [load(base, s + ["duration=0.3"]) for s in sets]
    yb = integrate(build(cfgs), 0.3)
    for i, c in enumerate(cfgs):
        torch.testing.assert_close(yb[i], integrate(build(c), 0.3)[0], rtol=1e-11, atol=1e-11)


PER_MEMBER_SETS = [["plant.slip=0.1"], ["plant.slip=-0.1", "critic.eta_c=2.0", "actor.eta_a1=1.2"],
                   ["plant.slip=0.2", "cost.discount=0.01", "critic.beta=0.1", "critic.nu=0.5", "actor.eta_a=0.1",
                    "actor.eta_a2=0.01", "probing.scale=0.5"]]


def test_member_tensors_select_rows_of_the_right_hand_side():
    from torch.func import functional_call

    cfgs = [load(CONFIGS / "paper_rho_pos.yaml", s) for s in PER_MEMBER_SETS]
    L, y0 = build(cfgs).learner, build(cfgs).y0
    tensors = L.member_tensors()
    assert set(tensors) == {"plant.slip", "cost.discount", "critic.law.eta_c", "critic.law.beta", "critic.law.nu",
                            "actor.law.eta_a1", "actor.law.eta_a2", "actor.law.eta_a", "probing.scale"}
    y = y0 + 0.01 * torch.randn_like(y0)
    t = torch.tensor([[0.3], [1.1], [2.0]], dtype=y.dtype)
    with torch.no_grad():
        full = torch.cat([L(float(t[b]), y)[b:b + 1] for b in range(3)])  # each member at its own time
        rows = torch.tensor([2, 0])
        picked = functional_call(L, {n: v[rows] for n, v in tensors.items()}, (t[rows], y[rows]))
    torch.testing.assert_close(picked, full[rows], rtol=1e-14, atol=1e-14)
    assert build(cfgs[0]).learner.member_tensors() == {}  # a batch of one has nothing to select


def test_batch_members_must_share_structure():
    a = load(CONFIGS / "paper_rho_pos.yaml")
    b = load(CONFIGS / "paper_rho_pos.yaml", ["solver.rtol=1e-3"])
    with pytest.raises(ConfigError, match="solver.rtol"):
        build([a, b])


@pytest.mark.parametrize("config", ["paper_rho_pos.yaml", "vl2010_nonlinear.yaml"])
def test_float32_closed_loop(config):
    p64 = build(load(CONFIGS / config, ["duration=0.2"]))
    p32 = build(load(CONFIGS / config, ["duration=0.2"]))
    p32.learner.to(torch.float32)
    p32.y0 = p32.y0.float()
    y32 = integrate(p32, 0.2, RK4(0.005))
    y64 = integrate(p64, 0.2, RK4(0.005))
    assert y32.dtype == torch.float32 and torch.isfinite(y32).all()
    torch.testing.assert_close(y32.double(), y64, rtol=1e-4, atol=1e-3)


def test_initial_torque_and_bellman_error_by_hand():
    """At t = 0 of the paper run: û from (26) and δ from (28) computed without the learner."""
    p = build(load(CONFIGS / "paper_rho_pos.yaml"))
    L = p.learner
    ev = L.evaluate(0.0, p.y0)
    z = ev.z[0]
    e = torch.tensor([1.8, 1.6, 1.4, 0, 0, 0]) - torch.tensor([0.5, 1.0, 1.0, 0, 0, 0])
    torch.testing.assert_close(z[:6], e)
    J = torch.autograd.functional.jacobian(lambda zz: L.basis(zz[None])[0], z)   # (51, 12)
    F, G, tau_r = L.task.model(z[None])
    u = -0.5 * G[0].T @ J.T @ torch.full((51,), 6.0)
    torch.testing.assert_close(ev.u_hat[0], u)
    sigma = J @ (F[0] + G[0] @ u) - 1e-4 * L.basis(z[None])[0]
    delta = e @ e + u @ u + sigma @ torch.full((51,), 200.0)
    torch.testing.assert_close(ev.delta[0], delta)
    torch.testing.assert_close(ev.tau[0], u + tau_r[0] + ev.u[0] - ev.u_hat[0])


def test_probing_enters_the_plant_until_its_switch_off_and_not_a_moment_later():
    p = build(load(CONFIGS / "paper_rho_pos.yaml", ["probing.until=2.0"]))
    L = p.learner
    with torch.no_grad():
        for t, on in ((0.5, True), (1.999, True), (2.0, False), (2.001, False), (3.0, False)):
            ev = L.evaluate(t, p.y0)
            noise = (ev.u - ev.u_hat).abs().max()
            assert (noise > 1e-3) if on else (noise == 0), (t, float(noise))
        # members stepping on their own pass their times as a (B, 1) column
        noise = L.probing(torch.tensor([[1.5], [2.5]], dtype=torch.float64))
        assert noise.shape == (2, 3) and bool((noise[0] != 0).all()) and bool((noise[1] == 0).all())


@pytest.mark.parametrize("config", ["optimal_q1.yaml", "optimal_q1_deep.yaml"])
def test_a_product_basis_factored_gives_the_rates_of_its_whole_product(config, monkeypatch):
    """σ, û and D₁Ŵa from the factors' contractions (FactoredJacobianProduct) against the same
    learner taking the whole ∇φ·[F | G]: the right-hand side of every block at a perturbed state,
    with a discount so that −γφ enters σ."""
    from mwmr_torch.bases import FactoredJacobianProduct, JacobianProduct

    problem = build(load(CONFIGS / config, ["cost.discount=0.05"]))
    L, basis = problem.learner, problem.learner.basis
    y = problem.y0 + 0.01 * torch.randn(problem.y0.shape, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    assert isinstance(basis.jacobian_product(y[:, :12], torch.ones(12, 4, dtype=torch.float64)), FactoredJacobianProduct)
    with torch.no_grad():
        factored = L(0.7, y)
        monkeypatch.setattr(type(basis), "jacobian_product",
                            lambda self, z, V, create_graph=False: JacobianProduct(*self.value_and_jacobian_product(z, V)))
        whole = L(0.7, y)
    assert factored.abs().max() > 0
    torch.testing.assert_close(factored, whole, rtol=1e-12, atol=1e-12 * float(whole.abs().max()))
