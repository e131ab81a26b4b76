"""The two-link example of [29] (examples/two_link): a plugin plant, reference, basis and
probing; a short run in the default suite, the whole run against the lab's weights as slow."""
import json

import numpy as np
import pytest
import torch
from conftest import ROOT, cli

from mwmr_torch.core.config import load
from mwmr_torch.engine.problem import build

EXAMPLE = ROOT / "examples" / "two_link" / "two_link.yaml"

#: the critic weights the lab's published simulation converged to (its test branch)
LAB_WEIGHTS = [83.3664360398476, 2.37005961853738, 27.0535257208229, 2.78151919205775, -2.82560210947881,
               0.201121140905491, 14.1349718360624, 29.8140596906650, 18.8766797804977, 4.11019727718757,
               3.47631801536084, 6.69761592266286, 9.71065522881670, 15.5795959278823, 4.97416255918046,
               12.4247304839404, 11.3106634637451, 3.29418471671678, 1.19713547876155, -1.99945807222058,
               4.55196662573689, -0.468991113555371, 0.565476966194629]


def test_two_link_plant_matches_its_equations_of_motion():
    p = build(load(EXAMPLE))
    plant = p.learner.plant
    x = torch.tensor([[0.3, -0.7, 0.5, -1.2]], dtype=torch.float64)
    u = torch.tensor([[1.5, -0.4]], dtype=torch.float64)
    q2, v = x[0, 1], x[0, 2:]
    p1, p2, p3 = 3.473, 0.196, 0.242
    c, s = torch.cos(q2), torch.sin(q2)
    M = torch.tensor([[p1 + 2 * p3 * c, p2 + p3 * c], [p2 + p3 * c, p2]], dtype=torch.float64)
    Vm = torch.tensor([[-p3 * s * v[1], -p3 * s * (v[0] + v[1])], [p3 * s * v[0], 0.0]], dtype=torch.float64)
    Fd = torch.diag(torch.tensor([5.3, 1.1], dtype=torch.float64))
    Fs = torch.tensor([8.45, 2.35], dtype=torch.float64) * torch.tanh(v)
    acc = torch.linalg.solve(M, u[0] - Vm @ v - Fd @ v - Fs)  # M q̈ + V_m q̇ + F_d q̇ + F_s = u
    assert torch.allclose(plant.dynamics(x, u)[0], torch.cat((v, acc)), rtol=1e-12)


def test_two_link_basis_gradient_is_autograd_of_its_23_terms():
    p = build(load(EXAMPLE))
    basis = p.learner.basis
    z = torch.linspace(-1, 1, 8, dtype=torch.float64).reshape(1, 8)
    phi, dphi = basis.value_and_jacobian(z)
    assert phi.shape == (1, 23) and dphi.shape == (1, 23, 8)
    e = z[0, :4]
    assert float(phi[0, 0]) == pytest.approx(0.5 * float(e[0]) ** 2) and float(phi[0, 2]) == pytest.approx(float(e[0] * e[2]))
    h = 1e-6  # central differences
    for j in range(8):
        dz = torch.zeros_like(z)
        dz[0, j] = h
        fd = (basis(z + dz) - basis(z - dz)) / (2 * h)
        assert torch.allclose(dphi[0, :, j], fd[0], atol=1e-8)


@pytest.mark.slow  # the example's documented command runs in the default suite (tests/test_examples.py)
def test_two_link_learns_the_labs_weights(tmp_path):
    """The whole 60-s run from the example's folder (its plugins imported from there): Ŵc within
    0.5 % of the lab's converged weights (measured: 0.04 %)."""
    r = cli("train", str(EXAMPLE), "--out", str(tmp_path), "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    (run,) = tmp_path.glob("two_link-*")
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "completed" and s["components"]["plant.kind"]["name"] == "TwoLinkRobot"
    assert s["components"]["probing.kind"]["name"] == "LabProbing"
    W, lab = np.array(s["critic_weights"]), np.array(LAB_WEIGHTS)
    assert np.linalg.norm(W - lab) / np.linalg.norm(lab) < 0.005
    assert s["error_band"]["abs_max"] < 0.01
