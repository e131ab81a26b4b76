"""Run folders: a fresh folder per run, atomic JSON, the versions a run records, and where
its plugins were imported from.

A run folder ``runs/<name>-<timestamp>/`` holds

* ``config.yaml``     — the resolved config (every key, defaults filled in);
* ``events.out.tfevents.*`` — TensorBoard scalars (step = simulated time in ms) and hparams;
* ``checkpoint.pt``   — the last checkpoint (see :mod:`mwmr_torch.io.checkpoint`);
* ``trajectory.npz``  — the logged time series (t, x, x_r, e, τ, u, û, δ, σ̄ = σ/m, Ŵc, Ŵa, J);
* ``summary.json``    — status and final numbers (see :func:`mwmr_torch.io.recorder.summarize`).
"""
from __future__ import annotations

import json
from datetime import datetime
from pathlib import Path

import torch

from .._version import __version__
from ..core.atomic import atomic_write


def new_run_dir(parent: str | Path, name: str) -> Path:
    """Create a fresh run folder ``parent/name-YYYYmmdd-HHMMSS[-k]``; never reuses one.

    Args:
        parent: the folder that holds runs.
        name: the run name.
    """
    parent = Path(parent)
    parent.mkdir(parents=True, exist_ok=True)
    stem = f"{name}-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    for k in range(1000):
        path = parent / (stem if k == 0 else f"{stem}-{k}")
        try:
            path.mkdir()  # atomic: two runs started at once get two folders
            return path
        except FileExistsError:
            continue
    raise RuntimeError(f"could not create a new run folder under {parent}")

def write_config(run_dir: Path, cfg: dict) -> None:
    """A run folder's ``config.yaml``: the resolved config, every key (a train run's, or a sweep
    member's before its batch runs).

    Args:
        run_dir: the run folder.
        cfg: the resolved config.
    """
    from ..core.config import dump

    (Path(run_dir) / "config.yaml").write_text(dump(cfg))

def write_json(path: Path, data: dict) -> None:
    """Write JSON atomically (a temporary file, then rename).

    Args:
        path: destination.
        data: JSON-serializable dict.

    Raises:
        WriteError: it could not be written (a previous version is kept).
    """
    text = json.dumps(data, indent=2, allow_nan=True)
    atomic_write(path, lambda fh: fh.write(text), binary=False)

def versions() -> dict:
    """Package, torch and (when the package lives in a git checkout) git commit (no arguments)."""
    import subprocess

    commit = None
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True,
                             text=True, timeout=5)
        commit = out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass
    return {"mwmr_torch": __version__, "torch": torch.__version__, "git_commit": commit}

def plugin_roots(path: list[str], components: dict) -> list[str]:
    """``plugin_path`` extended by the folder each plugin module was imported from, so that
    a run folder's config.yaml finds its plugins again from any working directory.

    Args:
        path: the config's ``plugin_path``.
        components: :attr:`mwmr_torch.engine.problem.Problem.components`.
    """
    roots = list(path)
    for origin in components.values():
        file = origin.get("file")
        if file:
            root = Path(file).parent
            for _ in range(origin["module"].count(".") + (Path(file).name == "__init__.py")):
                root = root.parent  # a package's root is above the module's own folder
            roots.append(str(root))
    return list(dict.fromkeys(roots))
