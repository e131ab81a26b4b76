"""Checkpoints of a run: everything needed to continue it exactly, written atomically.

A checkpoint holds the solver state (time, joint state, next step size, the FSAL
derivative, counters), the logging position (index of the next logging time), the samples
recorded so far, the random-number state and the wall time spent. It is written to a
temporary file and renamed over ``checkpoint.pt``: a crash never leaves a half-written one.

A checkpoint holds tensors and plain containers only and is read with
``torch.load(weights_only=True)`` (:func:`read`): run folders are shared between people, and
a crafted file must not run code on ``--resume`` or ``compare --frozen``.
"""
from __future__ import annotations

import pickle
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .._version import __version__
from ..core.atomic import atomic_write
from ..solvers import SolverState, SolverStats

FORMAT = 2  # 2: samples stored as tensors (format 1 pickled numpy arrays)
FILENAME = "checkpoint.pt"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message says why.

    Args:
        message: what is wrong.
    """


class UnsafeCheckpoint(CheckpointError):
    """A checkpoint holding objects other than tensors and plain data (refused unread).

    Args:
        message: what is wrong.
    """


@dataclass
class Checkpoint:
    """A resumable point of a run.

    Attributes:
        state: the solver state at a logging time.
        next_index: index, into the run's logging times, of the next time to reach.
        rows: the recorder's samples, ``{key: [array, ...]}``; the first ``n_rows`` belong
            to this checkpoint (later ones may follow in a live recorder's lists).
        wall: wall-clock seconds spent so far.
        rng: ``torch.get_rng_state()`` at that point.
        n_rows: number of samples up to and including ``state.t`` (all of ``rows`` if None).
        extra: state outside the ODE (the hidden-layer trainer's), or None.
        stack: ``stack(n)`` gives the first n rows stacked (a live recorder's
            :meth:`~mwmr_torch.io.recorder.Recorder.stacked`, which reuses what it stacked for
            the previous save); None: ``rows`` are stacked here. Not saved.
    """

    state: SolverState
    next_index: int
    rows: dict
    wall: float
    rng: torch.Tensor
    n_rows: int | None = None
    extra: dict | None = None
    stack: Callable[[int], dict] | None = None

    def __post_init__(self):
        if self.n_rows is None:
            self.n_rows = len(self.rows.get("t", []))

    def _stacked(self) -> dict:
        if not self.n_rows:
            return {}
        if self.stack is not None:
            return self.stack(self.n_rows)
        return {k: np.stack(v[: self.n_rows]) for k, v in self.rows.items()}

    def save(self, run_dir: Path) -> None:
        """Write ``run_dir/checkpoint.pt`` atomically.

        Args:
            run_dir: the run folder.

        Raises:
            WriteError: it could not be written (the previous checkpoint is kept).
        """
        s = self.state
        data = {
            "format": FORMAT, "version": __version__, "t": s.t, "y": s.y, "dt": s.dt, "f": s.f,
            "stats": s.stats.as_dict(), "next_index": self.next_index,
            # stacked: pickling thousands of small arrays one by one made saving O(seconds)
            "rows": {k: torch.from_numpy(v) for k, v in self._stacked().items()},
            "wall": self.wall, "rng": self.rng, "extra": self.extra,
        }
        atomic_write(Path(run_dir) / FILENAME, lambda fh: torch.save(data, fh))

    @staticmethod
    def load(run_dir: Path, state_dim: int) -> "Checkpoint":
        """Read and check ``run_dir/checkpoint.pt``.

        Args:
            run_dir: the run folder.
            state_dim: the joint-state width the run's config builds (checked).

        Raises:
            CheckpointError: missing, unreadable, from another format, or not this run's.
        """
        path = Path(run_dir) / FILENAME
        if not path.exists():
            raise CheckpointError(f"{run_dir} has no {FILENAME} to resume from")
        data = read(path)
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            found = data.get("format") if isinstance(data, dict) else None
            raise CheckpointError(f"{path} has checkpoint format {found!r}; this version reads format {FORMAT}")
        y = data.get("y")
        if not torch.is_tensor(y) or y.ndim != 2 or y.shape[1] != state_dim:
            raise CheckpointError(f"{path} does not match the run's config (state width {state_dim})")
        stats = SolverStats(**data["stats"])
        state = SolverState(t=float(data["t"]), y=y, dt=float(data["dt"]), f=data["f"], stats=stats)
        rows = {k: list(v.numpy()) for k, v in data["rows"].items()}
        return Checkpoint(state, int(data["next_index"]), rows, float(data["wall"]), data["rng"], extra=data.get("extra"))


def read(path: Path) -> dict:
    """Load a checkpoint file with ``weights_only=True``: tensors and plain data only, so no
    code in the file runs.

    Args:
        path: a ``checkpoint.pt``.

    Raises:
        CheckpointError: the file is damaged, or holds objects other than tensors and plain
            containers (it is then refused unread).
    """
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if "weights_only" in str(exc) or "Weights only" in str(exc):
            raise UnsafeCheckpoint(f"{path} holds objects other than tensors and plain data; "
                                  "refused (checkpoints are loaded with weights_only=True)") from None
        raise CheckpointError(f"{path} is corrupted or truncated (UnpicklingError)") from None
    except Exception as exc:  # torch raises many kinds for a damaged file
        raise CheckpointError(f"{path} is corrupted or truncated ({type(exc).__name__})") from None
