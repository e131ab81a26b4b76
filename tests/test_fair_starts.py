"""Fair starts, W0: {fit: lqr} and {fit: module:Name}: the LQR's start on any basis (today's
quadratic start where the basis holds the quadratics), a plugin policy's, one-line refusals;
and the bench's start score."""
import pytest
import torch
from conftest import CONFIGS

from mwmr_torch import build, load
from mwmr_torch.apps.evaluate import optimal_scores
from mwmr_torch.core.config import ConfigError
from mwmr_torch.engine.starts import fit_points, lqr_value

EAGER = ["solver.compile=false"]
FIT = ["critic.W0={fit: lqr}", "actor.W0={fit: lqr}"]
RBF = "basis={kind: rbf, centres: {grid: 3, box: 1.0}, width: 0.75}"


@pytest.mark.parametrize("config", ["vl2010_linear_f16.yaml", "optimal_q1.yaml", "oscillator.yaml"])
def test_on_a_basis_holding_the_quadratics_it_is_the_lqr_start(config):
    a = build(load(CONFIGS / config, EAGER + ["critic.W0=lqr", "actor.W0=lqr"])).learner
    b = build(load(CONFIGS / config, EAGER + FIT)).learner
    assert torch.equal(a.critic.W, b.critic.W) and torch.equal(a.actor.W, b.actor.W)


def test_the_lqr_start_of_a_linear_plant_is_its_riccati_solution():
    L = build(load(CONFIGS / "vl2010_linear_f16.yaml", EAGER + FIT)).learner
    p = build(load(CONFIGS / "vl2010_linear_f16.yaml", EAGER))
    x = torch.randn(50, 3, dtype=torch.float64)
    V = L.basis(x) @ L.critic.W[0]
    assert torch.allclose(V, p.optimum.value(x), rtol=1e-9)  # V₀ = xᵀPx = V* here


def test_on_an_rbf_basis_the_actor_is_fitted_to_the_lqr_policy_and_the_start_settles():
    """The oscillator's plain start diverges on an RBF basis (docs/BASES.md); fitted to the
    LQR of the linearization, the frozen start settles near the optimum."""
    cfg = load(CONFIGS / "oscillator.yaml", EAGER + FIT + [RBF, "duration=20", "solver.blowup=100"])
    p = build(cfg)
    L = p.learner
    z, e = fit_points(L.task, cfg)
    _, G, _ = L.task.model(z)
    _, dphi_G = L.basis.value_and_jacobian_product(z, G)
    P = torch.as_tensor(lqr_value(L.task, L.cost, cfg, "k"))
    u0 = -(G.transpose(-1, -2) @ (e @ P).unsqueeze(-1)).squeeze(-1) @ L.cost.R_inv.T  # V₀'s policy
    W = L.actor.W.detach().clone().requires_grad_(True)
    r = L.actor.control(dphi_G, W) - u0
    (grad,) = torch.autograd.grad((r * r).sum(), W)
    # the least-squares fit: its residual is orthogonal to every weight's column (normal equations)
    assert grad.abs().max() <= 1e-9 * float((r.detach() ** 2).sum()), grad
    assert r.norm() / u0.norm() < 0.1  # 5.4 %: nine Gaussians hold a linear policy on the box this well
    start = optimal_scores(p, L.actor.W[0], 20.0)
    assert start["learned"]["status"] == "completed" and 1 <= start["ratio"] < 1.05, start["ratio"]
    plain = build(load(CONFIGS / "oscillator.yaml", EAGER + [RBF, "duration=20", "solver.blowup=100"]))
    assert optimal_scores(plain, plain.learner.actor.W[0], 20.0)["learned"]["status"] == "diverged"


PLUGIN = '''
import torch


class Half:
    """u = −0.5 x, whose value on ẋ = −x − x³ + u with U = 3x² + 2x⁴ + u² is not needed here:
    the fit is told V = 2x² and u = −0.5x."""

    def value(self, z):
        return 2 * z[..., 0] ** 2

    def control(self, z):
        return -0.5 * z[..., :1]


class WrongShape:
    def value(self, z):
        return z

    def control(self, z):
        return z
'''


def test_a_plugin_start_is_fitted_to_its_value_and_its_control(tmp_path):
    (tmp_path / "halfstart.py").write_text(PLUGIN)
    sets = EAGER + ["plant.A=[[-1.0]]", "plant.B=[1.0]", "plant.x0=[1.0]", f"plugin_path=[{tmp_path}]"]
    L = build(load(CONFIGS / "vl2010_linear_f16.yaml", sets + ["critic.W0={fit: 'halfstart:Half'}",
                                                                "actor.W0={fit: 'halfstart:Half'}"])).learner
    # basis x²: V = 2x² → Ŵc = 2; û = −½R⁻¹ g ∂(W x²)/∂x = −W x = −0.5x → Ŵa = 0.5
    assert L.critic.W[0].tolist() == pytest.approx([2.0], rel=1e-12)
    assert L.actor.W[0].tolist() == pytest.approx([0.5], rel=1e-12)
    with pytest.raises(ConfigError, match=r"critic\.W0\.fit.*shape"):
        build(load(CONFIGS / "vl2010_linear_f16.yaml", sets + ["critic.W0={fit: 'halfstart:WrongShape'}"]))


@pytest.mark.parametrize("value, words", [("{fit: 3}", "critic.W0.fit"), ("{fit: nowhere:X}", "cannot import 'nowhere'"),
                                          ("{fit: lqr, P: 1}", "critic.W0"), ("{fit: nocolon}", "lqr or 'module:Name'")])
def test_a_bad_fitted_start_is_one_clear_message(value, words):
    with pytest.raises(ConfigError, match=words.replace(".", r"\.").replace("(", r"\(")) as err:
        build(load(CONFIGS / "vl2010_linear_f16.yaml", EAGER + [f"critic.W0={value}"]))
    assert "\n" not in str(err.value)
