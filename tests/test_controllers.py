"""Baseline controllers track on the nominal robot; compare's tables hold every controller."""
import json

import numpy as np
import pytest
import torch
from conftest import CONFIGS, cli

from mwmr_torch.apps.compare import ac29_config, metrics
from mwmr_torch.controllers import (
    BacksteppingController,
    FrozenPolicyController,
    LQRController,
    PDController,
    RobustNNPDController,
)
from mwmr_torch.core.config import load
from mwmr_torch.engine.problem import build
from mwmr_torch.engine.rollout import run_controller


@pytest.fixture(scope="module")
def nominal():
    torch.set_default_dtype(torch.float64)
    return build(load(CONFIGS / "compare_rho_pos.yaml", ["plant.slip=0.0"]))


def make(name, task):
    return {"PD": lambda: PDController(task, kp=torch.tensor([25.0]), kd=torch.tensor([10.0])),
            "backstepping": lambda: BacksteppingController(task, k1=torch.tensor([2.0]), k2=torch.tensor([5.0])),
            "LQR": lambda: LQRController(task, np.eye(6), np.eye(3), scale=torch.tensor([1.0])),
            "NNPD": lambda: RobustNNPDController(task, kd=torch.tensor([10.0]))}[name]()


# the LQR of Q = I, R = I is slow (its error decays with a time constant of ~20 s)
@pytest.mark.parametrize("name,T,final_bound", [("PD", 20.0, 1e-6), ("backstepping", 20.0, 1e-4), ("LQR", 80.0, 0.1),
                                                ("NNPD", 20.0, 0.02)])
def test_baseline_tracks_on_the_nominal_robot(nominal, name, T, final_bound):
    ctrl = make(name, nominal.learner.task)
    t = np.arange(0, T + 1e-9, 0.05)
    r = run_controller(ctrl, nominal, t)
    err = np.abs(r["e"][:, 0, :3]).max(-1)
    assert np.isfinite(err).all()
    # bounded and shrinking: the error over the last 5 s is below the first second's and small
    assert err[t >= T - 5].max() < 0.5 * err[t <= 1].max()
    assert err[t >= T - 5].max() < final_bound


def test_backstepping_lyapunov_function_decreases(nominal):
    """V = ½‖z₁‖² + ½‖z₂‖² is non-increasing on the nominal robot."""
    task = nominal.learner.task
    ctrl = BacksteppingController(task, k1=torch.tensor([2.0]), k2=torch.tensor([5.0]))
    t = np.arange(0, 5.0 + 1e-9, 0.01)
    r = run_controller(ctrl, nominal, t)
    # recompute z2 from e: z2 = e_v + k1 e_q
    e = r["e"][:, 0]
    V = 0.5 * (e[:, :3] ** 2).sum(-1) + 0.5 * ((e[:, 3:] + 2.0 * e[:, :3]) ** 2).sum(-1)
    assert (np.diff(V) <= 1e-9).all()


def test_frozen_policy_equals_the_learner_at_t0(nominal):
    L = nominal.learner
    ctrl = FrozenPolicyController(L.task, L.basis, L.actor.W[0], L.cost.R_inv)
    x, xr = L.unpack(nominal.y0, "x"), L.unpack(nominal.y0, "xr")
    tau, _ = ctrl(0.0, x, xr, torch.zeros(1, 0))
    torch.testing.assert_close(tau, L.evaluate(0.0, nominal.y0).tau)   # N(0) = 0


def test_ac29_config_switches_off_discount_lambda_and_eta_a():
    cfg = load(CONFIGS / "compare_rho_pos.yaml", ["cost.lambda_m.kind=quadratic", "cost.lambda_m.k=1"])
    c = ac29_config(cfg)
    assert c["cost"]["discount"] == 0 and c["cost"]["lambda_m"]["kind"] == "none" and c["actor"]["eta_a"] == 0
    assert c["actor"]["eta_a1"] == cfg["actor"]["eta_a1"] and cfg["actor"]["eta_a"] == 0.001


def test_metrics_on_known_signals():
    t = np.linspace(0, 3, 3001)
    e = np.zeros((len(t), 6))
    e[:, 0] = 2.0
    tau = np.ones((len(t), 3))
    m = metrics(t, e, tau, np.zeros_like(tau), load(CONFIGS / "compare_rho_pos.yaml"))
    assert m["ISE"] == pytest.approx(12.0) and m["IAE"] == pytest.approx(6.0)
    assert m["control_energy"] == pytest.approx(9.0) and m["peak_torque_first_second"] == 1.0
    assert m["band_last_third"] == [2.0, 0.0, 0.0]
    assert m["paper_cost"] == pytest.approx(np.trapezoid(np.exp(-1e-4 * t) * 7.0, t))


def test_compare_command_tables_hold_every_controller(tmp_path):
    r = cli("compare", str(CONFIGS / "compare_rho_pos.yaml"), "--set", "duration=2", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    (run,) = tmp_path.iterdir()
    data = json.loads((run / "comparison.json").read_text())
    names = {"learned (this paper)", "actor–critic [29]", "robust NN PD [36]", "backstepping", "PD", "LQR"}
    assert set(data["controllers"]) == names
    for m in data["controllers"].values():
        assert {"ISE", "IAE", "band_last_third", "peak_torque_first_second", "control_energy", "paper_cost"} <= set(m)
    md = (run / "comparison.md").read_text()
    assert all(n in md for n in names)
    assert (run / "fig7.png").stat().st_size > 20_000
    assert len([p for p in run.iterdir() if p.is_dir()]) == 6
    assert cli("compare", str(CONFIGS / "vl2010_nonlinear.yaml"), "--out", str(tmp_path / "x")).returncode == 2


def test_compare_with_frozen_weights_of_a_finished_run(tmp_path):
    r = cli("train", str(CONFIGS / "compare_rho_pos.yaml"), "--set", "duration=1", "--out", str(tmp_path / "runs"),
            "--no-progress")
    assert r.returncode == 0
    (run,) = (tmp_path / "runs").iterdir()
    r = cli("compare", str(CONFIGS / "compare_rho_pos.yaml"), "--set", "duration=1", "--frozen", str(run),
            "--out", str(tmp_path / "cmp"))
    assert r.returncode == 0, r.stderr
    (out,) = (tmp_path / "cmp").iterdir()
    data = json.loads((out / "comparison.json").read_text())["controllers"]
    assert "learned (frozen weights)" in data and run.name in data["learned (frozen weights)"]["tuning"]
    r = cli("compare", str(CONFIGS / "compare_rho_pos.yaml"), "--frozen", str(tmp_path / "nope"), "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "actor_weights" in r.stderr and not (tmp_path / "x").exists()


def test_a_gain_set_whose_step_underflows_ends_the_comparison(nominal):
    """Per-member steps would freeze a blowing-up gain set silently; compare raises instead."""
    from mwmr_torch import StepSizeUnderflow
    from mwmr_torch.controllers.base import TrackingController

    class Singular(TrackingController):
        internal_dim = 1

        def initial_state(self, batch):
            return torch.tensor([[0.0], [1.0]], dtype=torch.float64)[:batch]

        def forward(self, t, x, xr, c):  # member 1: ċ = c², singular at t = 1; member 0 stays put
            return torch.zeros(x.shape[0], 3, dtype=x.dtype), c * c

    t = np.arange(0, 2.0 + 1e-9, 0.05)
    with pytest.raises(StepSizeUnderflow) as info:
        run_controller(Singular(nominal.learner.task), nominal, t, batch=2)
    assert abs(info.value.t - 1.0) < 1e-3  # the numerical solution's blow-up time, rtol 1e-6
