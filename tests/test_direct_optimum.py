"""The computed optimum J*_T(x0) (direct shooting): against the finite-horizon Riccati solution
of scalar LQ problems (stable, unstable, discounted), against known V* at a long horizon, the
`optimum` command, and evaluate scoring a plugin problem without a V* against it."""
import json
import math

import pytest
import torch
from conftest import CONFIGS, cli

from mwmr_torch import build, load
from mwmr_torch.optimal.direct import direct_optimum, stabilizing_gain


def scalar(a: float, gamma: float = 0.0, T: float = 3.0):
    """ẋ = a x + u, U = x² + u², discount γ, x0 = 1."""
    sets = [f"plant.A=[[{a}]]", "plant.B=[1.0]", "plant.x0=[1.0]", "cost.Q=1.0", "cost.R=1.0",
            f"cost.discount={gamma}", f"duration={T}", "solver.compile=false", "probing.kind=none"]
    return build(load(CONFIGS / "vl2010_linear_f16.yaml", sets))


def riccati_cost(a: float, gamma: float, T: float) -> float:
    """p(0)·x0² of −ṗ = 2a'p + 1 − p², p(T) = 0, a' = a − γ/2 (the discounted problem in
    e^{−γt/2}-scaled variables): p(τ) = sinh(βτ) / (β cosh(βτ) − a' sinh(βτ)), β = √(a'² + 1)."""
    a = a - gamma / 2
    b = math.sqrt(a * a + 1)
    return math.sinh(b * T) / (b * math.cosh(b * T) - a * math.sinh(b * T))


@pytest.mark.parametrize("a, gamma", [(-0.5, 0.0), (1.0, 0.0), (2.0, 0.5)], ids=["stable", "unstable", "discounted"])
def test_a_scalar_lq_problem_gives_the_finite_horizon_riccati_cost(a, gamma):
    p = scalar(a, gamma)
    L = p.learner
    r = direct_optimum(L.plant, L.task, L.cost, p.y0[:1, :1], 3.0)
    want = riccati_cost(a, gamma, 3.0)
    assert r.converged, r.note
    assert r.cost == pytest.approx(want, rel=2e-5), (r.cost, want)
    assert r.cost >= want * (1 - 1e-6)  # a feasible input's cost: not below the optimum
    assert r.refinement < 1e-3 and r.integration < 1e-4
    # the stabilizer is the LQR of ẋ = (a − γ/2)x + u: K = a' + √(a'² + 1)
    ap = a - gamma / 2
    assert r.K[0][0] == pytest.approx(ap + math.sqrt(ap * ap + 1), rel=1e-10)


def test_the_stabilizer_is_the_care_of_the_linearization_and_its_rate_sets_the_step():
    p = build(load(CONFIGS / "vl2010_linear_f16.yaml", ["solver.compile=false"]))
    L = p.learner
    K, how, rate = stabilizing_gain(L.task, L.cost)
    A, B = L.plant.A, L.plant.B
    P = torch.as_tensor(p.optimum.P, dtype=torch.float64)
    assert torch.allclose(K, B.T @ P, rtol=1e-9, atol=1e-12) and "LQR" in how  # u* = −R⁻¹BᵀPx, R = 1
    assert rate == pytest.approx(max(float(torch.linalg.eigvals(M).abs().max()) for M in (A, A - B @ K)))


SCALAR = ["--set", "plant.A=[[1.0]]", "--set", "plant.B=[1.0]", "--set", "plant.x0=[1.0]"]


def test_the_optimum_command_prints_json_and_is_cached(tmp_path, monkeypatch):
    """ẋ = x + u, U = x² + u² (the F-16 config's cost): J*_3(1) of the Riccati ODE, and V* = 1 + √2
    of the CARE beside it as ``known``."""
    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path))
    args = ("optimum", str(CONFIGS / "vl2010_linear_f16.yaml"), *SCALAR, "--horizon", "3", "--json")
    r = cli(*args)
    assert r.returncode == 0, r.stderr
    assert "dt " in r.stderr  # the L-BFGS progress lines
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["horizon"] == 3.0 and out["converged"] is True and out["cached"] is False
    assert out["known"] == pytest.approx(1 + math.sqrt(2), rel=1e-12)
    assert out["cost"] == pytest.approx(riccati_cost(1.0, 0.0, 3.0), rel=2e-5) and out["cost"] < out["known"]
    assert "J*_T(x0) = " in r.stdout and "known V*(x0)" in r.stdout
    assert len(list((tmp_path / "optima").glob("*.json"))) == 1
    again = cli(*args, "--no-progress")
    cached = json.loads(again.stdout.strip().splitlines()[-1])
    assert cached["cached"] is True and cached["cost"] == out["cost"] and again.stderr == ""
    # another horizon is another problem; --no-cache computes and stores nothing
    r = cli("optimum", str(CONFIGS / "vl2010_linear_f16.yaml"), *SCALAR, "--horizon", "1", "--json", "--no-progress",
            "--no-cache")
    assert json.loads(r.stdout.strip().splitlines()[-1])["cost"] < out["cost"]
    assert len(list((tmp_path / "optima").glob("*.json"))) == 1


@pytest.mark.parametrize("args, words", [(["--horizon", "-1"], "--horizon must be positive"),
                                         (["--dt", "0"], "--dt must be positive"),
                                         (["--set", "cost.R=-1"], "cost.R")])
def test_the_optimum_command_refuses_bad_input_in_one_line(args, words, tmp_path, monkeypatch):
    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path))
    r = cli("optimum", str(CONFIGS / "vl2010_linear_f16.yaml"), *args)
    assert r.returncode == 2 and words in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "optima").exists()


PLUGIN = '''
import torch
from mwmr_torch.plants import ControlAffinePlant


class Hidden(ControlAffinePlant):
    """ẋ = −x − x³ + u: with U = 3x² + 2x⁴ + u², V* = x² (not told to the framework)."""

    state_dim = 1
    input_dim = 1

    def f(self, x):
        return -x - x ** 3

    def g(self, x):
        return torch.ones_like(x).unsqueeze(-1)
'''

CONFIG = """
name: hidden
duration: 8.0
plant: {kind: 'hidden:Hidden', x0: [1.0]}
task: {kind: regulation}
cost: {Q: 3.0, R: 1.0, lambda_m: {kind: quartic}}
basis: {kind: polynomial, degrees: [2, 4]}
critic: {law: normalized_ls, W0: [3.0, 0.0], Gamma0: 10.0, eta_c: 10.0, beta: 0.1, nu: 1.0,
         extrapolation: {points: 10, sampler: box, box: 1.0, eta_c2: 50.0}}
actor: {law: modified, W0: [3.0, 0.0], eta_a1: 5.0}
probing: {kind: none}
solver: {method: dopri5, rtol: 1.0e-8, atol: 1.0e-10, compile: false}
logging: {every: 0.1}
"""

QUARTIC = '''
from torch import nn


class Quartic(nn.Module):
    """λ_M²(z) = 2 z₁⁴."""

    def forward(self, z):
        return 2 * z[..., 0] ** 4
'''


@pytest.mark.slow  # a plugin problem's optimum and bench (~10-15 s); the default suite keeps the command's own tests
def test_a_plugin_problem_without_a_v_star_is_scored_against_its_computed_optimum(tmp_path, monkeypatch):
    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path / "cache"))
    (tmp_path / "hidden.py").write_text(PLUGIN)
    (tmp_path / "quartic_cost.py").write_text(QUARTIC)
    (tmp_path / "hidden.yaml").write_text(CONFIG.replace("{kind: quartic}", "{kind: 'quartic_cost:Quartic'}"))
    r = cli("train", str(tmp_path / "hidden.yaml"), "--out", str(tmp_path / "runs"), "--no-progress")
    assert r.returncode == 0, r.stderr
    (run,) = (tmp_path / "runs").iterdir()
    r = cli("evaluate", str(run), "--no-progress")
    assert r.returncode == 0, r.stderr
    ev = json.loads((run / "evaluation.json").read_text())
    opt = ev["optimal"]
    assert opt["source"] == "computed" and opt["horizon"] == 8.0 and opt["converged"]
    # J*_8(1) = V*(1) − V*(x*(8)) = 1 − (≈ e^{−16}): the true optimum, which the framework was not told
    assert opt["cost"] == pytest.approx(1.0, rel=5e-3)
    assert ev["ratio"] == pytest.approx(ev["learned"]["cost"] / opt["cost"]) and ev["ratio"] >= 1 - 1e-3
    assert "J*_T(x0)" in r.stdout


@pytest.mark.slow
@pytest.mark.parametrize("config, T", [("vrabie2009.yaml", 20), ("oscillator.yaml", 12), ("vl2010_nonlinear.yaml", 12),
                                       ("vl2010_linear_f16.yaml", 40)])
def test_the_computed_optimum_matches_every_known_v_star(config, T, tmp_path, monkeypatch):
    """At these horizons the tail V*(x*(T)) is negligible: J*_T(x0) within 0.3 % of V*(x0)."""
    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path))
    r = cli("optimum", str(CONFIGS / config), "--horizon", str(T), "--json", "--no-progress")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["converged"] and abs(out["cost"] / out["known"] - 1) < 3e-3, out


@pytest.mark.slow
def test_a_seeded_bench_scores_a_problem_without_v_star_against_its_computed_optimum(tmp_path, monkeypatch):
    """A tiny bench: the plugin problem above (no V* told; the true V* = x² is in poly24's span)
    and VL2010 (a known V*), × poly24 and an MLP over two seeds: the unknown problem's cells are
    scored against J*_T (within 0.5 % of the true V*(x0) = 1), the seeds summarized."""
    import csv

    monkeypatch.setenv("MWMR_TORCH_CACHE", str(tmp_path / "cache"))
    (tmp_path / "hidden.py").write_text(PLUGIN)
    (tmp_path / "quartic_cost.py").write_text(QUARTIC)
    (tmp_path / "hidden.yaml").write_text(CONFIG.replace("{kind: quartic}", "{kind: 'quartic_cost:Quartic'}"))
    (tmp_path / "suite.yaml").write_text(f"""
name: seeded
problems:
  hidden: hidden.yaml
  vl2010: {{config: {CONFIGS / 'vl2010_nonlinear_extrapolation.yaml'}, set: {{duration: 8.0}}}}
bases:
  poly24: {{basis: {{kind: polynomial, degrees: [2, 4]}}, critic: {{W0: {{fit: lqr}}}}, actor: {{W0: {{fit: lqr}}}}}}
  mlp: {{basis: {{kind: mlp, size: 4, widths: [8]}}, critic: {{W0: {{fit: lqr}}}}, actor: {{W0: {{fit: lqr}}}}, seeds: [0, 1]}}
set: {{solver.compile: false, solver.blowup: 100.0}}
""")
    r = cli("bench", str(tmp_path / "suite.yaml"), "--out", str(tmp_path / "out"), "--no-progress")
    assert r.returncode == 0, r.stderr
    (bench_dir,) = (tmp_path / "out").iterdir()
    rows = json.loads((bench_dir / "bench.json").read_text())["rows"]
    assert len(rows) == 6
    cell = next(x for x in rows if (x["problem"], x["basis"]) == ("hidden", "poly24"))
    ev = json.loads((bench_dir / cell["run_dir"] / "evaluation.json").read_text())
    assert ev["optimal"]["source"] == "computed" and ev["optimal"]["cost"] == pytest.approx(1.0, rel=5e-3)
    assert cell["status"] == "completed" and 0.999 <= cell["cost_ratio"] <= 1.01, cell
    with open(bench_dir / "bench_summary.csv") as fh:
        summary = {(x["problem"], x["basis"]): x for x in csv.DictReader(fh)}
    assert summary[("hidden", "mlp")]["seeds"] == "2" and summary[("vl2010", "mlp")]["seeds"] == "2"
    assert "## Ranking" in (bench_dir / "bench.md").read_text()
