"""Smoke test of benchmarks/run.py: every part runs on a tiny duration and prints its tables."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_benchmark_runs_every_part_and_reports_matched_accuracy(tmp_path):
    pytest.importorskip("scipy")
    pytest.importorskip("torchdiffeq")
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run.py"), "--duration", "0.5", "--members", "2",
                        "--baseline-runs", "1", "--no-compile", "--json", str(out)],
                       capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    for part in ("(a) mwmr-torch train", "(b) NumPy + SciPy RK45", "(c) torchdiffeq dopri5", "(d) batch of 2",
                 "matched accuracy: yes", "arithmetic floor"):
        assert part in r.stdout, part
    res = json.loads(out.read_text())
    assert res["matched"]
    for key in ("a", "b", "c"):  # every solution follows the rtol-1e-10 one to ~tolerance
        assert res["agreement"][key]["max_dev"] < 1e-5
        assert res["results"][key]["nfev"] > 0
    assert res["results"]["d"]["members"] == 2


def test_numpy_baseline_right_hand_side_equals_the_projects():
    pytest.importorskip("scipy")
    import numpy as np
    import torch

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from numpy_baseline import PaperProblem

    from mwmr_torch.core.config import load
    from mwmr_torch.engine.problem import build

    cfg = load(ROOT / "configs" / "paper_rho_pos.yaml")
    L, y = build(cfg).learner, build(cfg).y0.clone()
    g = torch.Generator().manual_seed(2)
    y[0, :12] += 0.3 * torch.randn(12, dtype=torch.float64, generator=g)
    y[0, 12:114] += torch.randn(102, dtype=torch.float64, generator=g)
    prob = PaperProblem(cfg)
    for t in (0.3, 60.0):  # probing on, and off
        a, b = L(t, y)[0].numpy(), prob(t, y[0].numpy())
        assert np.abs(a - b).max() <= 1e-12 * np.abs(a).max()
