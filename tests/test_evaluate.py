"""mwmr-torch evaluate: a run's frozen actor and the LQR, scored by (14), against
independent closed-loop computations (NumPy/SciPy code that shares nothing with the package)."""
import json
import math
import sys

import numpy as np
import pytest
import scipy.linalg
from conftest import CONFIGS, ROOT, cli
from scipy.integrate import solve_ivp

from mwmr_torch.core.config import load

T = 4.0


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A short learning run of the robot (ρ = +0.1); evaluated over T = 4 s."""
    out = tmp_path_factory.mktemp("runs")
    r = cli("train", str(CONFIGS / "repro_rho_pos.yaml"), "--set", "duration=1.0", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    (run,) = out.iterdir()
    r = cli("evaluate", str(run), "--duration", str(T), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "ratio" in r.stdout and "J*_T(x0)" in r.stdout
    return run, json.loads((run / "evaluation.json").read_text())


def mecanum_by_hand(slip):
    """(4)–(8) in NumPy at Table I: f̄v and ḡ at a state."""
    m, l, rw, I_th, I_ph, mu = 10.0, 0.5, 0.05, 5.0, 0.1, 1.0
    m1 = 4 * m * rw**2 / 9 + I_th * rw**2 / (9 * l**2) + I_ph
    m2 = I_th * rw**2 / (9 * l**2) - 2 * m * rw**2 / 9
    M = np.full((3, 3), m2) + (m1 - m2) * np.eye(3)

    def H_inv(th):
        return np.array([[np.sin(th + np.pi / 3), -np.cos(th + np.pi / 3), -l], [-np.sin(th), np.cos(th), -l],
                         [np.sin(th - np.pi / 3), -np.cos(th - np.pi / 3), -l]])

    def fv_g(s):
        th, v = s[2], s[3:]
        Hi = H_inv(th)
        H = np.linalg.inv(Hi)
        dHi = np.array([[np.cos(th + np.pi / 3), np.sin(th + np.pi / 3), 0], [-np.cos(th), -np.sin(th), 0],
                        [np.cos(th - np.pi / 3), np.sin(th - np.pi / 3), 0]]) * v[2]
        Hdot = -H @ dHi @ H  # d(H)/dt = −H (dH⁻¹/dt) H
        fbar = Hdot @ Hi - mu * H @ np.linalg.solve(M, Hi)
        return fbar @ v, rw * H @ np.linalg.inv(M)

    return fv_g, M


def lqr_cost_by_hand(cfg):
    """The LQR of the linearized error system (SciPy's CARE), rolled out with solve_ivp on the
    slipping robot from the config's x0; returns ∫e^{−γt}(eᵀQe + uᵀRu) dt over T (Q = I, R = I)."""
    slip = cfg["plant"]["slip"]
    fv_g, M = mecanum_by_hand(slip)
    _, g0 = fv_g(np.zeros(6))
    Hi0 = np.array([[np.sin(np.pi / 3), -np.cos(np.pi / 3), -0.5], [0, 1, -0.5], [-np.sin(np.pi / 3), -np.cos(np.pi / 3), -0.5]])
    friction = -1.0 * np.linalg.inv(Hi0) @ np.linalg.solve(M, Hi0)  # −μ H M⁻¹ H⁻¹ at θ = 0 (μ = 1)
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), friction]])
    B = np.vstack((np.zeros((3, 3)), g0))
    P = scipy.linalg.solve_continuous_are(A, B, np.eye(6), np.eye(3))
    a, w = np.array(cfg["task"]["reference"]["amplitude"]), np.array(cfg["task"]["reference"]["omega"])
    gamma = cfg["cost"]["discount"]

    def rhs(t, y):
        x = y[:6]
        xr = np.r_[a * np.cos(w * t), -a * w * np.sin(w * t)]
        hr_v = -w**2 * xr[:3]
        fv_r, g_r = fv_g(xr)
        tau_r = np.linalg.solve(g_r, hr_v - fv_r)  # (11)
        fv, g = fv_g(x)
        e = x - xr
        u = -g.T @ (P @ e)[3:]  # R = I: u = −R⁻¹ gᵀ P e, g = (0; ḡ)
        acc = (1 - slip) * (fv + g @ (u + tau_r))
        return np.r_[x[3:], acc, np.exp(-gamma * t) * (e @ e + u @ u)]

    sol = solve_ivp(rhs, (0, T), np.r_[cfg["plant"]["x0"], 0.0], rtol=1e-10, atol=1e-12)
    return float(sol.y[6, -1]), P


def test_lqr_cost_matches_a_hand_built_rollout(finished):
    run, ev = finished
    cfg = load(run / "config.yaml")
    J, P = lqr_cost_by_hand(cfg)
    np.testing.assert_allclose(np.array(ev["lqr"]["P"]), P, rtol=1e-8, atol=1e-8)
    assert ev["lqr"]["cost"] == pytest.approx(J, rel=1e-6)
    assert ev["duration"] == T and ev["lqr"]["status"] == "completed"


def test_learned_cost_matches_the_numpy_loop_with_learning_switched_off(finished):
    """The frozen actor = the paper's loop (benchmarks/numpy_baseline.py, NumPy + SciPy) with
    every gain zero, no probing and the run's final weights: its J(T) is the learned cost."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from numpy_baseline import simulate

    run, ev = finished
    s = json.loads((run / "summary.json").read_text())
    sets = [f"duration={T}", "probing.kind=none", "critic.eta_c=0", "actor.eta_a1=0", "actor.eta_a2=0", "actor.eta_a=0",
            f"critic.W0={s['critic_weights']}", f"actor.W0={s['actor_weights']}", "solver.rtol=1e-10", "solver.atol=1e-12"]
    cfg = load(run / "config.yaml", sets)
    t = np.linspace(0.0, T, 4001)
    sol, _ = simulate(cfg, t)
    J = sol.y[-1]  # the loop's undiscounted ∫U dt; by parts, ∫e^{−γt}dJ = e^{−γT}J(T) + γ∫e^{−γt}J dt
    g = cfg["cost"]["discount"]
    trap = getattr(np, "trapezoid", None) or np.trapz
    discounted = np.exp(-g * T) * J[-1] + g * trap(np.exp(-g * t) * J, t)
    assert ev["learned"]["cost"] == pytest.approx(discounted, rel=1e-6)
    assert ev["learned"]["status"] == "completed" and math.isfinite(ev["ratio"])
    assert ev["lqr_ratio"] == pytest.approx(ev["learned"]["cost"] / ev["lqr"]["cost"])
    assert ev["ratio"] == pytest.approx(ev["learned"]["cost"] / ev["optimal"]["cost"])


def test_the_computed_optimum_is_below_the_lqr_and_the_learned_policy(finished):
    """J*_T(x0) over the same 4 s: no input costs less, the LQR's and the frozen actor's included."""
    _, ev = finished
    opt = ev["optimal"]
    assert opt["source"] == "computed" and opt["horizon"] == T and opt["converged"]
    assert opt["cost"] <= ev["lqr"]["cost"] * (1 + 1e-9) and ev["ratio"] >= 1 - 1e-3


def test_evaluate_is_attached_to_tensorboard(finished):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run, ev = finished
    acc = EventAccumulator(str(run))
    acc.Reload()
    assert {"evaluate/ratio", "evaluate/lqr_ratio", "evaluate/learned_cost", "evaluate/lqr_cost",
            "evaluate/optimal_cost"} <= set(acc.Tags()["scalars"])
    assert acc.Scalars("evaluate/ratio")[-1].value == pytest.approx(ev["ratio"], rel=1e-6)


def test_evaluate_refuses_unfinished_runs_and_an_lqr_that_does_not_exist(tmp_path, finished):
    run, _ = finished
    s = json.loads((run / "summary.json").read_text())
    half = tmp_path / "half"
    half.mkdir()
    (half / "config.yaml").write_text((run / "config.yaml").read_text())
    (half / "summary.json").write_text(json.dumps(dict(s, status="interrupted")))
    r = cli("evaluate", str(half))
    assert r.returncode == 2 and "is interrupted" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (half / "evaluation.json").exists()
    r = cli("train", str(CONFIGS / "vl2010_nonlinear.yaml"), "--set", "duration=0.5", "--out", str(tmp_path / "vl"),
            "--no-progress")
    assert r.returncode == 0
    (vl,) = (tmp_path / "vl").iterdir()
    r = cli("evaluate", str(vl), "--lqr")
    assert r.returncode == 2 and "not a tracking run of the Mecanum robot" in r.stderr
    r = cli("evaluate", str(vl))  # a regulation run: the learned policy alone
    assert r.returncode == 0, r.stderr
    assert "late max |x|" in r.stdout and "peak |u|" in r.stdout and "band" not in r.stdout
    out = json.loads((vl / "evaluation.json").read_text())
    assert "lqr" not in out and out["learned"]["status"] == "completed" and out["learned"]["cost"] > 0


def test_a_diverging_frozen_actor_stops_at_once_and_is_reported_in_one_line(tmp_path):
    """ẋ = 2x with a zero actor (conftest's UNSTABLE_PLANT, trained 1 s): the frozen rollout
    stops where the state passes 100 times its start, at t = ln(100)/2, not at solver.blowup."""
    from conftest import UNSTABLE_PLANT

    args = [a if a != "duration=20" else "duration=1" for a in UNSTABLE_PLANT]
    r = cli("train", *args, "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 0, r.stderr
    (run,) = tmp_path.iterdir()
    r = cli("evaluate", str(run), "--duration", "1000")
    assert r.returncode == 0, r.stderr
    ev = json.loads((run / "evaluation.json").read_text())
    learned = ev["learned"]
    assert learned["status"] == "diverged" and learned["cost"] == math.inf
    assert math.log(100) / 2 <= learned["t_diverged"] <= math.log(100) / 2 + 0.25  # the step that passes it
    assert learned["reason"].startswith("plant state magnitude") and "exceeded 100× the start's (100)" in learned["reason"]
    line = next(ln for ln in r.stdout.splitlines() if "learned" in ln)
    assert "(diverged: " in line


def test_ctrl_c_in_evaluate_is_one_line_and_exit_130(tmp_path, monkeypatch):
    import mwmr_torch.apps.evaluate as ev

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(ev, "evaluate", interrupted)
    r = cli("evaluate", str(tmp_path))
    assert r.returncode == 130
    assert r.stderr.strip() == "mwmr-torch: interrupted; evaluate wrote nothing more"


def test_frozen_actors_rolled_out_together_score_as_each_alone():
    """The bench scores a cell's start and its learned actor as one batch of rollouts (each row
    its own steps): every row's scores are those of the actor rolled out alone — an actor near
    V*'s, the config's start, one whose rollout diverges, and one stopped by a cost cap — and
    each row's horizon doubles on its own (5 s is short for two of them), integrating on from the
    last horizon with the steps of one rollout to the longer one."""
    import torch

    from mwmr_torch.apps.evaluate import (
        COST_CAP,
        optimal_scores,
        optimal_scores_of,
        policy_scores,
        policy_scores_of,
    )
    from mwmr_torch.engine.problem import build
    from mwmr_torch.engine.rollout import batched_rollouts

    p = build(load(CONFIGS / "vl2010_nonlinear.yaml", ["duration=5"]))
    assert batched_rollouts(p)
    Was = [torch.tensor([0.5, 0.0, 1.0]), torch.tensor([1.0, 1.0, 1.0]), torch.tensor([-5.0, 0.0, -5.0]),
           torch.tensor([0.2, 0.0, 0.3])]
    alone = [policy_scores(p, w, 5.0) for w in Was[:3]]  # no cap: the third diverges in its state
    assert [s["status"] for s in alone] == ["completed", "completed", "diverged"]
    assert alone[2]["reason"].startswith("plant state magnitude")
    assert policy_scores_of(p, Was[:3], 5.0) == alone
    alone = [policy_scores(p, w, 5.0, cost_cap=3.0) for w in (Was[0], Was[3])]  # the second passes the cap
    assert [s["status"] for s in alone] == ["completed", "diverged"] and "cost passed 3" in alone[1]["reason"]
    assert policy_scores_of(p, [Was[0], Was[3]], 5.0, cost_cap=3.0) == alone
    alone = [optimal_scores(p, w, 5.0) for w in Was[:2]]
    together = optimal_scores_of(p, Was[:2], 5.0)
    assert alone == together
    assert {a["horizon"] for a in alone} != {5.0}  # some horizon doubled
    for w, a in zip(Was[:2], alone):  # going on from the last horizon: the steps of one rollout to the last
        assert a["learned"] == policy_scores(p, w, a["horizon"], cost_cap=COST_CAP * a["optimal"]["cost"])
