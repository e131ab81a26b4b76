import math

import numpy as np
import pytest
from conftest import CONFIGS, cli

from mwmr_torch.analysis.diagnostics import excitation, theorem1_gains


def test_excitation_of_known_signals():
    t = np.linspace(0, 4 * math.pi, 4001)
    rows = excitation(t, np.stack((np.sin(t), np.cos(t)), -1), 2 * math.pi)
    assert len(rows) == 2
    for r in rows:
        assert r["lambda_min"] == pytest.approx(math.pi, rel=1e-5) and r["lambda_max"] == pytest.approx(math.pi, rel=1e-5)
        assert r["rank"] == 2
    rows = excitation(t, np.stack((np.sin(t), np.sin(t)), -1), 2 * math.pi)
    assert rows[0]["rank"] == 1 and rows[0]["lambda_max"] == pytest.approx(2 * math.pi, rel=1e-5)


def test_theorem1_with_the_papers_gains():
    th = theorem1_gains(eta_a1=7.8, eta_a2=0.001, eta_a=0.001, beta=0.001, gamma0_max=10.0)
    assert th["alpha2_max"] == pytest.approx(0.001 * (1 + 0.001 / 7.8) / (2 * 7800))
    assert not th["satisfiable"] and th["violation_factor"] == pytest.approx(1.5598e8, rel=1e-3)
    assert theorem1_gains(eta_a1=0.001, eta_a2=0.0, eta_a=1.0, beta=0.5, gamma0_max=0.1)["satisfiable"]


def test_diagnose_command(tmp_path):
    r = cli("train", str(CONFIGS / "paper_rho_pos.yaml"), "--set", "duration=1.0", "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 0
    (run,) = tmp_path.iterdir()
    r = cli("diagnose", str(run), "--window", "0.5")
    assert r.returncode == 0, r.stderr
    assert "violated" in r.stdout and "0.0–0.5" in r.stdout and "0.5–1.0" in r.stdout
    assert cli("diagnose", str(tmp_path / "nope")).returncode == 2


def test_care_matches_scipy_and_the_mecanum_structure():
    scipy_linalg = pytest.importorskip("scipy.linalg")
    from mwmr_torch import Mecanum3
    from mwmr_torch.analysis.diagnostics import care, linearized_error_system

    A, B = linearized_error_system(Mecanum3())
    m1 = float(Mecanum3().M[0, 0])
    np.testing.assert_allclose(A[3:, 3:], -(1.0 / m1) * np.eye(3), atol=1e-12)   # f̄ = −(μ/m1) I at θ̇ = 0
    P = care(A, B, np.eye(6), np.eye(3))
    np.testing.assert_allclose(P, scipy_linalg.solve_continuous_are(A, B, np.eye(6), np.eye(3)), rtol=1e-9, atol=1e-9)
    rng = np.random.default_rng(0)
    A2, B2 = rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    np.testing.assert_allclose(care(A2, B2, np.eye(4), np.eye(2)),
                               scipy_linalg.solve_continuous_are(A2, B2, np.eye(4), np.eye(2)), rtol=1e-8, atol=1e-8)


def test_lqr_tracking_reference_run():
    import scipy.linalg
    from conftest import CONFIGS

    from mwmr_torch import Mecanum3
    from mwmr_torch.analysis.diagnostics import care, linearized_error_system, lqr_tracking
    from mwmr_torch.core.config import load

    r = lqr_tracking(load(CONFIGS / "paper_rho_pos.yaml"), duration=3.0)
    # the linearized error system written out by hand from (4)–(8) at θ = 0 (Table I values),
    # solved by SciPy's CARE: independent of the package's linearization and Riccati solver
    m, l, rw, I_th, I_ph, mu = 10.0, 0.5, 0.05, 5.0, 0.1, 1.0
    m1 = 4 * m * rw**2 / 9 + I_th * rw**2 / (9 * l**2) + I_ph
    m2 = I_th * rw**2 / (9 * l**2) - 2 * m * rw**2 / 9
    M = np.full((3, 3), m2) + (m1 - m2) * np.eye(3)
    H_inv = np.array([[np.sin(np.pi / 3), -np.cos(np.pi / 3), -l], [0.0, 1.0, -l],
                      [np.sin(-np.pi / 3), -np.cos(-np.pi / 3), -l]])
    H = np.linalg.inv(H_inv)
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), -mu * H @ np.linalg.solve(M, H_inv)]])
    B = np.vstack((np.zeros((3, 3)), rw * H @ np.linalg.inv(M)))
    P = scipy.linalg.solve_continuous_are(A, B, np.eye(6), np.eye(3))
    np.testing.assert_allclose(np.array(r["P"]), P, rtol=1e-9, atol=1e-9)
    A2, B2 = linearized_error_system(Mecanum3())
    np.testing.assert_allclose(A2, A, atol=1e-12)
    np.testing.assert_allclose(B2, B, atol=1e-12)
    np.testing.assert_allclose(care(A, B, np.eye(6), np.eye(3)), P, rtol=1e-9, atol=1e-9)
    assert r["band"]["from"] == pytest.approx(2.0) and len(r["band"]["min"]) == 3
    assert np.isfinite(r["cost"]) and r["cost"] > 0 and 0 < r["peak_torque"] < 100
