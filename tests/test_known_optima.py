"""Known optima: every built-in V* solves its HJB equation and gives its u*; the cost they are
optimal for is checked against the config's; λ_M² as a component; evaluate against V*."""
import json
import math

import numpy as np
import pytest
import scipy.linalg
import torch
from conftest import CONFIGS, cli

from mwmr_torch import build, load
from mwmr_torch.core.config import ConfigError
from mwmr_torch.optimal.known import hjb_control, hjb_residual, known_optimum, quadratic_state_cost

EAGER = ["solver.compile=false"]  # these tests are about the optimum, not the compiled loop

OPTIMA = [("vl2010_nonlinear_extrapolation.yaml", "plant"), ("vrabie2009.yaml", "plant"), ("oscillator.yaml", "plant"),
          ("vl2010_linear_f16_extrapolation.yaml", "care")]


def _points(n, seed=0, b=2.0):
    g = torch.Generator().manual_seed(seed)
    return (2 * torch.rand(200, n, generator=g, dtype=torch.float64) - 1) * b


@pytest.mark.parametrize("config, source", OPTIMA)
def test_every_built_in_optimum_solves_its_hjb_equation_and_gives_its_control(config, source):
    p = build(load(CONFIGS / config, EAGER))
    L = p.learner
    opt, note = known_optimum(L.task, L.cost)
    assert opt is not None and opt.source == source, note
    x = _points(L.plant.state_dim)
    V = opt.value(x)
    res = hjb_residual(L.plant, L.cost, opt.value, x)
    # q + ∇V*ᵀf − ¼∇V*ᵀgR⁻¹gᵀ∇V* = 0, relative to the size of its terms
    assert res.abs().max() <= 1e-10 * (1 + V.abs().max()), float(res.abs().max())
    u_star = hjb_control(L.plant, L.cost.R_inv, opt.value, x)   # −½R⁻¹gᵀ∇V*
    assert torch.allclose(opt.control(x), u_star, rtol=1e-10, atol=1e-12)
    assert (V[x.abs().sum(-1) > 0] > 0).all()  # V* is positive definite


def test_hjb_residual_is_not_zero_for_a_wrong_value():
    L = build(load(CONFIGS / "oscillator.yaml", EAGER)).learner
    x = _points(2)
    wrong = lambda x: 1.1 * x[..., 0] ** 2 * (math.pi / 2 + torch.atan(5 * x[..., 0])) + x[..., 1] ** 2  # noqa: E731
    assert hjb_residual(L.plant, L.cost, wrong, x).abs().max() > 1e-2


def test_the_oscillator_closed_form_by_hand():
    from mwmr_torch.plants import OscillatorPlant

    x = torch.tensor([[0.3, -0.7]], dtype=torch.float64)
    x1, x2 = 0.3, -0.7
    f2 = -x1 * (math.pi / 2 + math.atan(1.5)) - 5 * x1**2 / (2 * (1 + 25 * x1**2)) + 4 * x2
    p = OscillatorPlant()
    assert p.f(x)[0].tolist() == pytest.approx([x2, f2], rel=1e-14)
    assert float(p.optimal_value(x)) == pytest.approx(x1**2 * (math.pi / 2 + math.atan(1.5)) + x2**2, rel=1e-14)
    assert float(p.optimal_control(x)) == pytest.approx(2.1, rel=1e-14)


def test_linear_optimum_is_scipys_riccati_solution():
    cfg = load(CONFIGS / "vl2010_linear_f16_extrapolation.yaml", EAGER)
    L = build(cfg).learner
    opt, _ = known_optimum(L.task, L.cost)
    A, B = np.array(cfg["plant"]["A"]), np.array(cfg["plant"]["B"]).reshape(3, -1)
    P = scipy.linalg.solve_continuous_are(A, B, np.eye(3), np.eye(1))
    assert np.allclose(np.array(opt.P), P, rtol=1e-9, atol=1e-12)


def test_a_cost_that_differs_from_the_optimums_has_none():
    for sets, why in ((["cost.Q=2.0"], "differs"), (["cost.discount=0.1"], "discounted"),
                      (["cost.lambda_m.kind=quadratic", "cost.lambda_m.k=1.0"], "differs")):
        L = build(load(CONFIGS / "vrabie2009.yaml", EAGER + sets)).learner
        opt, note = known_optimum(L.task, L.cost)
        assert opt is None and why in note, (sets, note)
    # a linear plant with λ_M² = κ‖x‖²: still quadratic, the CARE of Q + κI
    L = build(load(CONFIGS / "vl2010_linear_f16.yaml", EAGER + ["cost.lambda_m.kind=quadratic",
                                                                "cost.lambda_m.k=2.0"])).learner
    assert torch.allclose(quadratic_state_cost(L.cost, 3), 3 * torch.eye(3, dtype=torch.float64))
    opt, _ = known_optimum(L.task, L.cost)
    A, B = L.plant.A.numpy(), L.plant.B.numpy()
    assert np.allclose(np.array(opt.P), scipy.linalg.solve_continuous_are(A, B, 3 * np.eye(3), np.eye(1)), rtol=1e-9)
    assert known_optimum(build(load(CONFIGS / "repro_rho_pos.yaml", EAGER)).learner.task, L.cost)[0] is None


PLUGIN = '''
import torch
from torch import nn
from mwmr_torch.plants import ControlAffinePlant


class Cubic(ControlAffinePlant):
    """ẋ = −x − x³ + u with U = 3x² + 2x⁴ + u²: V* = x², u* = −x (a converse-HJB problem)."""

    state_dim = 1
    input_dim = 1
    optimal_cost = {"q": lambda x: 3 * x[..., 0] ** 2 + 2 * x[..., 0] ** 4, "R": [[1.0]]}

    def f(self, x):
        return -x - x ** 3

    def g(self, x):
        return torch.ones_like(x).unsqueeze(-1)

    def optimal_value(self, x):
        return x[..., 0] ** 2


class Quartic(nn.Module):
    """λ_M²(z) = c·z₁⁴."""

    def __init__(self, c=1.0):
        super().__init__()
        self.c = float(c)

    def forward(self, z):
        return self.c * z[..., 0] ** 4


class Negative(nn.Module):
    def forward(self, z):
        return -z[..., 0] ** 2
'''

PLUGIN_CONFIG = """
name: cubic
duration: 20.0
plant: {kind: 'cubic:Cubic', x0: [1.0]}
task: {kind: regulation}
cost: {Q: 3.0, R: 1.0, lambda_m: {kind: 'cubic:Quartic', params: {c: 2.0}}}
basis: {kind: polynomial, degrees: [2]}
critic: {law: normalized_ls, W0: 3.0, Gamma0: 10.0, eta_c: 10.0, beta: 0.1, nu: 1.0,
         extrapolation: {points: 10, sampler: box, box: 1.0, eta_c2: 50.0}}
actor: {law: modified, W0: 3.0, eta_a1: 5.0}
probing: {kind: none}
solver: {method: dopri5, rtol: 1.0e-8, atol: 1.0e-10, compile: false}
logging: {every: 0.1}
"""


@pytest.fixture
def plugin_problem(tmp_path):
    (tmp_path / "cubic.py").write_text(PLUGIN)
    (tmp_path / "cubic.yaml").write_text(PLUGIN_CONFIG)
    return tmp_path


def test_a_plugin_plant_and_a_plugin_lambda_m_learn_and_are_scored_against_v_star(plugin_problem):
    d = plugin_problem
    r = cli("train", str(d / "cubic.yaml"), "--out", str(d / "runs"), "--no-progress")
    assert r.returncode == 0, r.stderr
    (run,) = (d / "runs").iterdir()
    s = json.loads((run / "summary.json").read_text())
    assert s["critic_weights"] == pytest.approx([1.0], abs=1e-6)  # V* = x²
    traj = np.load(run / "trajectory.npz")
    assert abs(traj["value_error"][0, 0]) == pytest.approx(2.0, rel=1e-12)  # V̂ − V* = 3x² − x² at x0 = 1
    assert abs(traj["value_error"][-1, 0]) < 1e-9
    events = b"".join(p.read_bytes() for p in run.glob("events.out.tfevents.*"))
    for tag in (b"critic/value_error", b"actor/control_error1", b"V\xcc\x82(x(t)) \xe2\x88\x92 V*(x(t))"):
        assert tag in events, tag  # the scalars and their chart in the custom-scalars layout
    r = cli("evaluate", str(run))
    assert r.returncode == 0, r.stderr
    ev = json.loads((run / "evaluation.json").read_text())
    assert ev["optimal"]["cost"] == pytest.approx(1.0) and ev["optimal"]["source"] == "known"
    assert ev["optimal"]["of"] == "plant"
    assert 0.999 <= ev["ratio"] <= 1.0 + 1e-6, ev["ratio"]
    # the same plant under a cost it is not optimal for: scored against a computed optimum
    r = cli("train", str(d / "cubic.yaml"), "--set", "cost.lambda_m.params.c=1.0", "--set", "duration=1.0",
            "--out", str(d / "other"), "--no-progress")
    (other,) = (d / "other").iterdir()
    cli("evaluate", str(other), "--no-progress")
    assert json.loads((other / "evaluation.json").read_text())["optimal"]["source"] == "computed"


def test_a_lambda_m_that_breaks_its_contract_is_one_line(plugin_problem):
    d = plugin_problem
    r = cli("train", str(d / "cubic.yaml"), "--set", "cost.lambda_m.kind=cubic:Negative",
            "--set", "cost.lambda_m.params={}", "--out", str(d / "x"))
    assert r.returncode == 2 and "cost.lambda_m.kind" in r.stderr and "≥ 0" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (d / "x").exists()


def test_quadratic_lambda_m_is_q_plus_kappa_i():
    a = build(load(CONFIGS / "vl2010_nonlinear.yaml", EAGER + ["cost.lambda_m.kind=quadratic",
                                                               "cost.lambda_m.k=0.5"])).learner.cost
    b = build(load(CONFIGS / "vl2010_nonlinear.yaml", EAGER + ["cost.Q=1.5"])).learner.cost
    z = _points(2)
    assert torch.allclose(a.state_cost(z), b.state_cost(z), rtol=1e-14)
    with pytest.raises(ConfigError, match="cost.lambda_m.kind"):
        build(load(CONFIGS / "vl2010_nonlinear.yaml", ["cost.lambda_m.kind=cubic_nowhere"]))
