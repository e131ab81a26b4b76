import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


@pytest.fixture(autouse=True)
def _float64():
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


def cli(*args, cwd=None, timeout=600):
    """Run the mwmr-torch CLI in a subprocess (as a user would)."""
    import subprocess

    return subprocess.run([sys.executable, "-m", "mwmr_torch.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)
