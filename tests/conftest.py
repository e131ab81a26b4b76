import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


@pytest.fixture(autouse=True, scope="session")
def _own_loop_cache(tmp_path_factory):
    """The suite's compiled stepping loops in a folder of its own (also for the CLI
    subprocesses, which inherit it), not in the user's ~/.cache/mwmr_torch."""
    import os

    old = os.environ.get("MWMR_TORCH_CACHE")
    os.environ["MWMR_TORCH_CACHE"] = str(tmp_path_factory.mktemp("mwmr_torch_cache"))
    yield
    if old is None:
        os.environ.pop("MWMR_TORCH_CACHE", None)
    else:
        os.environ["MWMR_TORCH_CACHE"] = old


@pytest.fixture(autouse=True)
def _float64():
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


# ẋ = 2x with no learning and no control: e^{2t} passes solver.blowup = 1e6 at t ≈ 6.9 s
UNSTABLE_PLANT = [str(CONFIGS / "vl2010_linear_f16.yaml")] + [a for kv in (
    "plant.A=[[2.0]]", "plant.B=[1.0]", "plant.x0=[1.0]", "critic.W0=0", "actor.W0=0", "critic.eta_c=0",
    "actor.eta_a1=0", "probing.kind=none", "duration=20") for a in ("--set", kv)]


def cli(*args, cwd=None, timeout=600):
    """Run the mwmr-torch CLI in a subprocess (as a user would)."""
    import subprocess

    return subprocess.run([sys.executable, "-m", "mwmr_torch.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)
