"""Online learning converges to known optimal weights (the public examples)."""
import json

import numpy as np
import pytest
import torch
from conftest import CONFIGS, cli
from test_laws import F16_A, F16_B, riccati_weights

from mwmr_torch.core.config import load
from mwmr_torch.engine.problem import build


def learn(config, duration, overrides=()):
    p = build(load(CONFIGS / config, [f"duration={duration}", *overrides]))
    with torch.no_grad():
        st = p.solver.init(p.learner, 0.0, p.y0)
        st = p.solver.advance(p.learner, st, duration)
    return p.learner.unpack(st.y, "Wc")[0].numpy(), p.learner.unpack(st.y, "Wa")[0].numpy()


def rel(w, target):
    return np.linalg.norm(w - target) / np.linalg.norm(target)


def test_vl2010_nonlinear_converges_with_laws_29_34():
    Wc, Wa = learn("vl2010_nonlinear.yaml", 20.0)
    target = np.array([0.5, 0.0, 1.0])
    assert rel(Wc, target) < 0.02 and rel(Wa, target) < 0.02, (Wc, Wa)


@pytest.mark.slow  # a learning run (F-16, two probing signals)
def test_f16_learns_riccati_weights_with_rich_probing_but_not_with_the_papers_scalar_noise():
    """A pair on one setup: the config's sum of sines converges; the paper's scalar N(t)
    (the only change) leaves the weights off — so the negative half cannot pass by a learner
    that does nothing."""
    _, W = riccati_weights(F16_A, F16_B, np.eye(3), np.eye(1))
    Wc, Wa = learn("vl2010_linear_f16.yaml", 60.0)
    assert rel(Wc, W) < 0.02 and rel(Wa, W) < 0.02, (Wc, W)
    assert np.abs(Wc - W).max() < 0.02 * np.abs(W).max()
    Wc_scalar, _ = learn("vl2010_linear_f16.yaml", 60.0, ["probing.kind=paper", "probing.scale=1.0",
                                                         "probing.amplitudes=null", "probing.frequencies=null"])
    assert rel(Wc_scalar, W) > 0.05
    assert rel(Wc_scalar, np.ones(6)) > 0.05  # it moved from W0 = 1 all the same: it learns, just not enough


@pytest.mark.slow
@pytest.mark.parametrize("config,target", [("vl2010_nonlinear.yaml", [0.5, 0.0, 1.0]), ("vl2010_linear_f16.yaml", None)])
def test_full_public_example_runs_via_cli(tmp_path, config, target):
    r = cli("train", str(CONFIGS / config), "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 0, r.stderr
    (run,) = tmp_path.iterdir()
    s = json.loads((run / "summary.json").read_text())
    if target is None:
        _, target = riccati_weights(F16_A, F16_B, np.eye(3), np.eye(1))
    assert rel(np.array(s["critic_weights"]), np.array(target)) < 0.02
    assert rel(np.array(s["actor_weights"]), np.array(target)) < 0.02


@pytest.mark.slow  # a learning run
def test_vl2010_law_pair_converges_on_its_own_example():
    """The second, swappable pair: VL2010's normalized gradient critic and actor."""
    Wc, Wa = learn("vl2010_nonlinear.yaml", 100.0, ["critic.law=gradient", "critic.beta=null", "critic.nu=null",
                                                     "actor.law=vl2010", "actor.eta_a2=null", "critic.eta_c=10",
                                                     "actor.eta_a=1", "actor.eta_a1=5"])
    target = np.array([0.5, 0.0, 1.0])
    assert rel(Wc, target) < 0.02 and rel(Wa, target) < 0.02, (Wc, Wa)
