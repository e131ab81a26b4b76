"""The pieces that let a learner find the flagship's optimum: a product polynomial basis (the
quadratic form in e with weights that depend on x_r), quadratic starts (``W0: {P: …}`` and
``W0: lqr``) and the orbit sampler of Bellman-error extrapolation."""
import itertools

import numpy as np
import pytest
import scipy.linalg
import torch
from conftest import CONFIGS, cli

from mwmr_torch import build, load
from mwmr_torch.bases.polynomial import polynomial, quadratic_form_weights
from mwmr_torch.core.config import ConfigError
from mwmr_torch.engine.points import reference_orbit

E6 = [0, 1, 2, 3, 4, 5]
XR = [6, 7, 8, 9, 10, 11]
QUADX = ["basis.kind=polynomial", "basis.degrees=[2]", f"basis.coords={E6}", "basis.times.degrees=[0, 1]",
         f"basis.times.coords={XR}"]


def test_times_multiplies_every_base_term_by_every_factor_constant_first():
    b = polynomial(12, [2], E6, times={"degrees": [0, 1], "coords": XR})
    assert b.size == 21 * 7
    pairs = list(itertools.combinations_with_replacement(E6, 2))
    E = b.exponents.numpy()
    for f in range(7):  # factor f: 1, then z7 … z12
        for k, (i, j) in enumerate(pairs):
            want = np.zeros(12, int)
            want[i] += 1
            want[j] += 1
            if f:
                want[5 + f] += 1
            assert (E[21 * f + k] == want).all(), (f, k)
    z = torch.randn(5, 12, dtype=torch.float64)
    phi = b(z)
    assert torch.allclose(phi[:, 21:42], phi[:, :21] * z[:, 6:7])  # the x_r factor really multiplies


@pytest.mark.parametrize("times, key", [({"degrees": [9], "coords": XR}, "basis.times.degrees"),
                                        ({"degrees": [1], "coords": [12]}, "basis.times.coords"),
                                        ({"degrees": [0, 1]}, None)])
def test_times_is_checked(times, key):
    if key is None:
        assert polynomial(12, [2], E6, times=times).size == 21 * 13
        return
    with pytest.raises(ConfigError) as err:
        polynomial(12, [2], E6, times=times)
    assert key in str(err.value)


def test_quadratic_form_weights_give_e_transpose_P_e():
    b = polynomial(12, [2], E6, times={"degrees": [0, 1], "coords": XR}, coefficient=0.5)
    A = torch.randn(6, 6, dtype=torch.float64)
    P = A @ A.T
    W = quadratic_form_weights(b, P)
    z = torch.randn(20, 12, dtype=torch.float64)
    e = z[:, :6]
    assert torch.allclose(b(z) @ W, ((e @ P) * e).sum(-1), rtol=1e-12, atol=1e-12)
    assert (W[21:] == 0).all()


def test_quadratic_form_weights_refuse_a_basis_without_the_term():
    b = polynomial(12, [2], [0, 1, 2])  # no velocity errors
    P = torch.eye(6, dtype=torch.float64)
    with pytest.raises(ValueError, match="e4·e4"):
        quadratic_form_weights(b, P)


def test_lqr_start_is_the_riccati_solution_on_the_basis():
    cfg = load(CONFIGS / "repro_rho_pos.yaml", QUADX + ["critic.W0=lqr", "actor.W0=lqr", "cost.Q=100.0",
                                                          "cost.discount=0.0"])
    p = build(cfg)
    # the error system written out from (4)–(8) with Table I (θ = 0): ė = [0 I; 0 −μ/m1 I] e + [0; ḡ] u,
    # ḡ = r A⁻¹ M⁻¹, solved by SciPy, sharing nothing with the package's linearization
    m, l, r, I_th, I_ph = 10.0, 0.5, 0.05, 5.0, 0.1
    m1 = 4 * m * r**2 / 9 + I_th * r**2 / (9 * l**2) + I_ph
    alpha = np.array([1, 3, 5]) * np.pi / 3
    Aw = np.stack((np.sin(alpha), -np.cos(alpha), -l * np.ones(3)), -1)
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), -np.eye(3) / m1]])
    B = np.vstack((np.zeros((3, 3)), r * np.linalg.inv(Aw) / m1))
    P = scipy.linalg.solve_continuous_are(A, B, 100 * np.eye(6), np.eye(3))
    W = p.learner.critic.W.reshape(-1)
    pairs = list(itertools.combinations_with_replacement(E6, 2))
    want = [P[i, j] if i == j else 2 * P[i, j] for i, j in pairs]
    np.testing.assert_allclose(W[:21].numpy(), want, rtol=1e-8, atol=1e-8)
    assert (W[21:] == 0).all() and torch.equal(p.learner.actor.W, p.learner.critic.W)


def test_a_discounted_lqr_start_solves_the_discounted_riccati_equation():
    base = QUADX + ["critic.W0=lqr", "cost.discount=0.5"]
    W = build(load(CONFIGS / "repro_rho_pos.yaml", base)).learner.critic.W.reshape(-1)[:21]
    W0 = build(load(CONFIGS / "repro_rho_pos.yaml", base[:-1] + ["cost.discount=0.0"])).learner.critic.W.reshape(-1)[:21]
    assert W[0] < W0[0]  # discounting the future makes the same error cheaper


def test_a_matrix_start_places_P_on_the_terms():
    P = "[[10,0,0,1,0,0],[0,10,0,0,1,0],[0,0,10,0,0,1],[1,0,0,1,0,0],[0,1,0,0,1,0],[0,0,1,0,0,1]]"
    W = build(load(CONFIGS / "repro_rho_pos.yaml", QUADX + [f"critic.W0={{P: {P}}}"])).learner.critic.W.reshape(-1)
    assert W[:21].tolist() == [10, 0, 0, 2, 0, 0, 10, 0, 0, 2, 0, 10, 0, 0, 2, 1, 0, 0, 1, 0, 1]


@pytest.mark.parametrize("sets, key", [
    (["critic.W0=best"], "critic.W0"),
    (["actor.W0={Q: 1}"], "actor.W0"),
    (["critic.W0=lqr"], "critic.W0"),  # paper51 has no e4² term: it cannot hold the LQR's value
    (QUADX + ["critic.W0={P: [[1, 2], [3, 4]]}"], "critic.W0.P"),
    (["basis.kind=polynomial", "critic.extrapolation.points=5", "critic.extrapolation.sampler=orbit",
      "task.kind=regulation"],
     "critic.extrapolation.sampler"),
])
def test_bad_starts_are_one_line_exit_2(tmp_path, sets, key):
    args = ["train", str(CONFIGS / "repro_rho_pos.yaml"), "--out", str(tmp_path), "--no-progress"]
    for s in sets:
        args += ["--set", s]
    r = cli(*args)
    assert r.returncode == 2, r.stderr
    assert key in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not any(tmp_path.iterdir())


def test_the_orbit_is_the_reference_trajectory():
    p = build(load(CONFIGS / "repro_rho_pos.yaml"))
    orbit = reference_orbit(p.learner.task.reference, 20.0, every=0.01)
    t = torch.linspace(0, 20, orbit.shape[0], dtype=torch.float64)
    a, w = torch.tensor([0.5, 1.0, 1.0]), torch.tensor([2.0, 1.0, 0.5])
    want = torch.cat((a * torch.cos(w * t[:, None]), -a * w * torch.sin(w * t[:, None])), -1)  # ERRATA's q_r(t)
    assert (orbit - want).abs().max() < 1e-7


def test_orbit_points_sit_on_the_visited_reference_states_for_every_member():
    cfg = load(CONFIGS / "repro_rho_pos.yaml", ["critic.extrapolation.points=50", "critic.extrapolation.sampler=orbit",
                                                "critic.extrapolation.box=0.2", "critic.extrapolation.resample=true"])
    L = build(cfg).learner
    ex = L.extrapolation
    z = torch.zeros(3, 12, dtype=torch.float64)
    pts = ex.points(z, 6)
    assert pts.shape == (3, 50, 12) and torch.equal(pts[0], pts[2])
    assert pts[..., :6].abs().max() <= 0.2
    q, v = pts[0, :, 6:9], pts[0, :, 9:]
    a, w = torch.tensor([0.5, 1.0, 1.0], dtype=torch.float64), torch.tensor([2.0, 1.0, 0.5], dtype=torch.float64)
    radius = (q / a) ** 2 + (v / (a * w)) ** 2  # every harmonic channel stays on its ellipse
    assert (radius - 1).abs().max() < 1e-3
    before = pts.clone()
    assert ex.at_log_time(7) and not torch.equal(ex.points(z, 6), before)  # resampled …
    p7 = ex.points(z, 6).clone()
    ex.at_log_time(8)
    ex.at_log_time(7)
    assert torch.equal(ex.points(z, 6), p7)  # … from (seed, index): a resumed run draws the same points


def test_one_compiled_loop_serves_an_orbit_sampler_of_any_duration():
    """The orbit's table grows with the run (one row per 0.05 s); only the drawn rows reach the
    right-hand side, so its structure (the compiled loop's key) does not depend on the duration."""
    from mwmr_torch.solvers.compiled import SteppingLoop, rhs_tensors, structure_key

    keys, tensors = set(), set()
    for duration in (5.0, 150.0):
        p = build(load(CONFIGS / "optimal_q1.yaml", [f"duration={duration}"]))
        f = p.learner
        ex = f.extrapolation
        assert ex.orbit.shape == (round(duration / 0.05) + 1, 6)
        ex.at_log_time(3)
        assert torch.equal(ex.orbit_states, ex.orbit[ex.rows])  # the redrawn rows' states
        names, values = rhs_tensors(f)
        tensors.add(tuple((n, tuple(v.shape)) for n, v in zip(names, values)))
        keys.add(structure_key(f, SteppingLoop(f, p.solver.tableau, names, 12, p.solver.controller, unroll=True), p.y0))
    assert len(tensors) == 1 and len(keys) == 1


def test_quadratic_mlp_basis_is_a_quadratic_form_in_e_with_x_r_dependent_coefficients():
    from mwmr_torch.bases import QuadraticMLPBasis

    b = QuadraticMLPBasis(12, 6, size=4, widths=[8], seed=3)
    assert b.size == 21 * 5
    z = torch.randn(7, 12, dtype=torch.float64)
    phi = b(z)
    e, xr = z[:, :6], z[:, 6:]
    i, j = torch.triu_indices(6, 6)
    assert torch.allclose(phi[:, :21], e[:, i] * e[:, j])
    assert torch.allclose(phi[:, 21:42], e[:, i] * e[:, j] * b.h(xr)[:, :1])
    assert torch.equal(b(torch.cat((torch.zeros(7, 6, dtype=torch.float64), xr), -1)), torch.zeros(7, b.size))
    # ∇φ from autograd against central differences
    _, dphi = b.value_and_jacobian(z[:2])
    h = 1e-6
    for k in (0, 4, 9):
        dz = torch.zeros(12, dtype=torch.float64)
        dz[k] = h
        fd = (b(z[:2] + dz) - b(z[:2] - dz)) / (2 * h)
        assert torch.allclose(dphi[..., k], fd, atol=1e-8)
    A = torch.randn(6, 6, dtype=torch.float64)
    P = A @ A.T
    W = quadratic_form_weights(b, P)
    assert torch.allclose(phi @ W, ((e @ P) * e).sum(-1))


def test_the_points_own_forgetting_adds_eta_c2_beta2_gamma_to_the_gamma_rate():
    sets = ["critic.extrapolation.points=20", "critic.extrapolation.sampler=orbit", "critic.extrapolation.box=0.1",
            "critic.extrapolation.eta_c2=7.0", "critic.eta_c=0.0"]
    p0 = build(load(CONFIGS / "repro_rho_pos.yaml", sets))
    p1 = build(load(CONFIGS / "repro_rho_pos.yaml", sets + ["critic.extrapolation.forgetting=0.3"]))
    L0, L1 = p0.learner, p1.learner
    sl = L0.slices["Gamma"]
    d0, d1 = L0(0.3, p0.y0), L1(0.3, p1.y0)
    Gamma = p0.y0[:, sl]
    assert torch.allclose(d1[:, sl] - d0[:, sl], 7.0 * 0.3 * Gamma, rtol=1e-12, atol=1e-9)
    others = [i for i in range(d0.shape[1]) if not sl.start <= i < sl.stop]
    assert torch.equal(d1[:, others], d0[:, others])
    # with ηc = 0, (29)'s own βΓ is gone: without β₂ nothing grows Γ back
    assert (torch.diagonal(d0[:, sl].reshape(-1, 51, 51), dim1=1, dim2=2) <= 1e-12).all()


@pytest.mark.parametrize("sets, key", [
    (["critic.extrapolation.points=5", "critic.extrapolation.forgetting=1.0"], "critic.extrapolation.forgetting"),
    (["critic.extrapolation.points=5", "critic.extrapolation.forgetting=0.1", "critic.law=gradient", "critic.beta=null",
      "critic.nu=null"],
     "critic.extrapolation.forgetting"),
])
def test_bad_forgetting_is_refused(sets, key):
    with pytest.raises(ConfigError) as err:
        build(load(CONFIGS / "repro_rho_pos.yaml", sets))
    assert key in str(err.value)


def test_offline_policy_iteration_on_a_linear_plant_is_kleinman_and_ends_at_the_riccati_solution():
    from mwmr_torch.analysis.policy_iteration import policy_iteration, sample_points

    A = np.array([[0.0, 1.0], [-1.0, -0.5]])  # stable: Ŵa = 0 is admissible
    B = np.array([[0.0], [1.0]])
    cfg = load(CONFIGS / "vl2010_linear_f16.yaml", ["plant.kind=linear", f"plant.A={A.tolist()}", f"plant.B={B.tolist()}",
                                                    "plant.x0=[1.0, 0.0]", "basis.kind=polynomial", "basis.degrees=[2]",
                                                    "cost.Q=[3.0, 1.0]", "cost.R=2.0", "critic.W0=0.0", "actor.W0=0.0",
                                                    "critic.extrapolation.points=10", "critic.extrapolation.box=1.0",
                                                    "critic.extrapolation.sampler=box"])
    L = build(cfg).learner
    pts = sample_points(L, 200)
    steps = policy_iteration(L, pts, torch.zeros(3, dtype=torch.float64), 8)
    P = scipy.linalg.solve_continuous_are(A, B, np.diag([3.0, 1.0]), np.array([[2.0]]))
    want = [P[0, 0], 2 * P[0, 1], P[1, 1]]  # x1², x1x2, x2²
    assert steps[0]["residual"] < 1e-10  # a linear plant's policy value is exactly quadratic
    np.testing.assert_allclose(steps[-1]["W"].numpy(), want, rtol=1e-9)
    first = np.abs(steps[0]["W"].numpy() - want).max()
    assert first > 1e-3  # the first evaluation is of the zero policy, not yet the optimum


@pytest.mark.slow
def test_iterate_scores_each_policy_and_improves_on_the_initial_one(tmp_path):
    out = tmp_path / "rows.json"
    # over the full 150 s (shorter runs rank the policies by their transients)
    r = cli("iterate", str(CONFIGS / "optimal_q1.yaml"), "--iterations", "1", "--points", "1500", "--out", str(out))
    assert r.returncode == 0, r.stderr
    rows = __import__("json").loads(out.read_text())
    assert [row["iteration"] for row in rows["rows"]] == [0, 1]
    assert rows["rows"][0]["residual"] is None and 0 < rows["rows"][1]["residual"] < 1
    # one policy-improvement step helps (1.58 → 1.29 at 4,000 points)
    assert rows["rows"][1]["cost"] < 0.9 * rows["rows"][0]["cost"]
    for row in rows["rows"]:
        assert row["ratio"] == pytest.approx(row["cost"] / rows["lqr"]["cost"])
    assert "iteration  1" in r.stdout and "LQR" in r.stdout


def test_iterate_needs_extrapolation_points(tmp_path):
    r = cli("iterate", str(CONFIGS / "repro_rho_pos.yaml"))
    assert r.returncode == 2 and "critic.extrapolation.points" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_optimal_q1_learns_online_a_controller_within_5_percent_of_the_lqr(tmp_path):
    import json

    # the stage body: its compile is about a third of the whole step's, and the two bodies
    # take the same steps (tests/test_loop.py); what is claimed here is what the run learns
    r = cli("train", str(CONFIGS / "optimal_q1.yaml"), "--set", "solver.loop=stage", "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 0, r.stderr
    (run,) = tmp_path.iterdir()
    assert json.loads((run / "summary.json").read_text())["loop_body"] == "stage"
    # against the LQR only: the robot's computed optimum over 150 s takes minutes (docs/RESEARCH.md
    # gives it); tests/test_evaluate.py checks it over 4 s
    r = cli("evaluate", str(run), "--no-optimum", "--no-progress")
    assert r.returncode == 0, r.stderr
    ev = json.loads((run / "evaluation.json").read_text())
    assert ev["lqr_ratio"] <= 1.05, ev
    s = json.loads((run / "summary.json").read_text())
    assert len(s["basis_exponents"]) == 147 and len(s["basis_coefficients"]) == 147
    W = torch.tensor(s["critic_weights"], dtype=torch.float64).reshape(-1)
    W0 = build(load(CONFIGS / "optimal_q1.yaml")).learner.critic.W.reshape(-1)
    assert (W - W0).norm() > 0.5 * W0.norm()  # learned, far from where it started
    assert (W[21:] != 0).any()  # and the x_r-dependent terms (0 at the start) carry weight


@pytest.mark.parametrize("sets, key", [
    (["basis.kind=quadratic_mlp", "basis.size=200"], "basis.size"),  # 21 · 201 terms > 4096
    (["basis.kind=quadratic_mlp", "basis.params.linear=1"], "basis.params.linear"),
    (["basis.kind=quadratic_mlp", "task.kind=regulation"], "basis.kind"),
])
def test_quadratic_mlp_is_checked(sets, key):
    with pytest.raises(ConfigError) as err:
        build(load(CONFIGS / "repro_rho_pos.yaml", sets))
    assert key in str(err.value)
    assert build(load(CONFIGS / "repro_rho_pos.yaml", ["basis.kind=quadratic_mlp", "basis.size=4",
                                                       "basis.params.linear=true"])).learner.basis.size == 21 * 11
