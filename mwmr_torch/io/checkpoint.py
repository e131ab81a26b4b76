"""Checkpoints of a run: everything needed to continue it exactly, written atomically.

A checkpoint holds the solver state (time, joint state, next step size, the FSAL
derivative, counters; with per-member steps each member's step size, activity and
evaluations), the logging position (index of the next logging time), the random-number
state, the wall time spent and the list of sample chunks it covers. It is written to a
temporary file and renamed over ``checkpoint.pt``: a crash never leaves a half-written one.

The samples live beside it in ``samples.bin``, one chunk appended per save holding only the
rows taken since the previous save (:class:`SampleLog`): a save costs the new rows, not every
row so far (which made a run's saves grow with the square of its length). A chunk written
after the last checkpoint (a crash between the two writes) is not listed and is ignored, then
overwritten.

A checkpoint holds tensors and plain containers only and is read with
``torch.load(weights_only=True)`` (:func:`read`): run folders are shared between people, and
a crafted file must not run code on ``--resume`` or ``compare --frozen``.
"""
from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .._version import __version__
from ..core.atomic import atomic_write
from ..core.errors import CheckpointError, UnsafeCheckpoint  # noqa: F401 - its home, re-exported
from ..engine.session import Sink
from ..solvers import SolverState, SolverStats, Status
from ..solvers.dense import KeptSamples

FORMAT = 3  # 3: samples in appended chunks (2: every sample inside checkpoint.pt; 1: pickled numpy)
READS = (2, 3)
FILENAME = "checkpoint.pt"
SAMPLES = "samples.bin"


class SampleLog:
    """A run's samples on disk: ``samples.bin``, one chunk appended per save with the rows
    taken since the previous one (each chunk a ``torch.save`` of tensors, read back with
    ``weights_only=True``); the checkpoint lists each chunk's rows, offset and length.

    A chunk is only ever written past every byte the checkpoint on disk may list, so a crash
    mid-save leaves that checkpoint's samples intact; what lies past the listed chunks is
    dropped at the next save.

    Args:
        run_dir: the run (or batch) folder.
        chunks: the chunks the checkpoint on disk lists, ``[[start, stop, offset, length], ...]``.
    """

    def __init__(self, run_dir: Path, chunks=()):
        self.path = Path(run_dir) / SAMPLES
        self.chunks = [list(c) for c in chunks]
        self._high = self._end()  # bytes the checkpoint on disk may list

    @property
    def n(self) -> int:
        """Rows on disk (no arguments)."""
        return self.chunks[-1][1] if self.chunks else 0

    def _end(self) -> int:
        return self.chunks[-1][2] + self.chunks[-1][3] if self.chunks else 0

    def write(self, rows: dict, n: int) -> list:
        """Bring the chunks to the first ``n`` rows of ``rows`` (``{key: [array, ...]}``):
        append the new ones as one chunk (after dropping listed rows past ``n``); returns the
        chunk list for the checkpoint.

        Args:
            rows: the recorder's rows.
            n: rows the checkpoint covers.

        Raises:
            WriteError: the chunk could not be written.
        """
        import io
        import os

        from ..core.atomic import WriteError

        while self.chunks and self.chunks[-1][1] > n:  # fewer rows than saved: from an earlier chunk on
            self.chunks.pop()
        start = self.n
        if n > start:
            buf = io.BytesIO()
            torch.save({k: torch.from_numpy(np.stack(v[start:n])) for k, v in rows.items()}, buf)
            data, at = buf.getvalue(), max(self._high, self._end())
            try:
                with open(self.path, "r+b" if self.path.exists() else "wb") as fh:
                    fh.seek(at)
                    fh.write(data)
                    fh.truncate()
                    fh.flush()
                    os.fsync(fh.fileno())
            except OSError as exc:
                raise WriteError(self.path, exc) from None
            self.chunks.append([start, n, at, len(data)])
        return [list(c) for c in self.chunks]

    def saved(self) -> None:
        """The checkpoint listing the current chunks is on disk (no arguments)."""
        self._high = self._end()

    def read(self) -> dict:
        """The listed rows, ``{key: [array, ...]}`` (no arguments).

        Raises:
            CheckpointError: the file is missing, short or damaged.
        """
        import io

        parts: dict[str, list] = {}
        if not self.chunks:
            return parts
        try:
            blob = self.path.read_bytes()
        except OSError:
            raise CheckpointError(f"{self.path} is missing: the checkpoint's samples are incomplete") from None
        for start, stop, at, length in self.chunks:
            if at + length > len(blob):
                raise CheckpointError(f"{self.path} is truncated: rows {start}..{stop} are not all there")
            data = _load(io.BytesIO(blob[at:at + length]), f"{self.path} (rows {start}..{stop})")
            if not isinstance(data, dict) or any(not torch.is_tensor(v) or v.shape[0] != stop - start for v in data.values()):
                raise CheckpointError(f"{self.path} does not hold rows {start}..{stop}")
            for k, v in data.items():
                parts.setdefault(k, []).extend(v.numpy())
        return parts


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
        extra: state outside the ODE (the hidden-layer trainer's, a batch's per-member
            outcome), or None.
        log: where its samples go on :meth:`save` (None: a fresh :class:`SampleLog` of the
            run folder, writing every row); not saved.
        chunks: the sample chunks a loaded checkpoint listed.
    """

    state: SolverState
    next_index: int
    rows: dict
    wall: float
    rng: torch.Tensor
    n_rows: int | None = None
    extra: dict | None = None
    log: SampleLog | None = None
    chunks: list | None = None

    def __post_init__(self):
        if self.n_rows is None:
            self.n_rows = len(self.rows.get("t", []))

    def save(self, run_dir: Path) -> None:
        """Write the new samples' chunk, then ``run_dir/checkpoint.pt``, atomically.

        Args:
            run_dir: the run folder.

        Raises:
            WriteError: it could not be written (the previous checkpoint is kept).
        """
        s = self.state
        log = self.log if self.log is not None else SampleLog(run_dir)
        chunks = log.write(self.rows, self.n_rows)
        data = {
            "format": FORMAT, "version": __version__, "t": s.t, "y": s.y, "dt": s.dt, "f": s.f,
            "stats": s.stats.as_dict(), "next_index": self.next_index, "chunks": chunks,
            "wall": self.wall, "rng": self.rng, "extra": self.extra,
            # per-member stepping: which members still step, why the others stopped, their evaluations
            "active": s.active, "member_nfev": s.member_nfev,
            "stopped": {int(b): [float(t), str(why), int(code)] for b, (t, why, code) in s.stopped.items()},
            # after a sample from dense output: the samples still inside the step past it
            "dense": _kept(s.dense),
        }
        atomic_write(Path(run_dir) / FILENAME, lambda fh: torch.save(data, fh))
        log.saved()

    @staticmethod
    def load(run_dir: Path, state_dim: int) -> "Checkpoint":
        """Read and check ``run_dir/checkpoint.pt`` and its samples.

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
        if not isinstance(data, dict) or data.get("format") not in READS:
            found = data.get("format") if isinstance(data, dict) else None
            raise CheckpointError(f"{path} has checkpoint format {found!r}; this version reads format {FORMAT}")
        y = data.get("y")
        if not torch.is_tensor(y) or y.ndim != 2 or y.shape[1] != state_dim:
            raise CheckpointError(f"{path} does not match the run's config (state width {state_dim})")
        stats = SolverStats(**data["stats"])
        state = SolverState(t=float(data["t"]), y=y, dt=data["dt"] if torch.is_tensor(data["dt"]) else float(data["dt"]),
                            f=data["f"], stats=stats, active=data.get("active"), member_nfev=data.get("member_nfev"),
                            stopped={int(b): (t, why, Status(code)) for b, (t, why, code) in (data.get("stopped") or {}).items()},
                            dense=KeptSamples(**data["dense"]) if data.get("dense") else None)
        if data["format"] == 2:  # every sample inside the checkpoint
            rows, chunks = {k: list(v.numpy()) for k, v in data["rows"].items()}, []
        else:
            chunks = data.get("chunks") or []
            rows = SampleLog(run_dir, chunks).read()
        return Checkpoint(state, int(data["next_index"]), rows, float(data["wall"]), data["rng"], extra=data.get("extra"),
                          chunks=chunks)


def _kept(dense) -> dict | None:
    """A state's pending samples as plain data (a step's whole interpolant is never saved: the
    engine replaces it by the samples it still gives before a checkpoint can be taken)."""
    if dense is None:
        return None
    if not isinstance(dense, KeptSamples):
        raise TypeError(f"a checkpoint keeps the samples inside a step, not a {type(dense).__name__}")
    return {"times": [float(t) for t in dense.times], "ys": dense.ys.clone()}


def read(path: Path) -> dict:
    """Load a checkpoint file with ``weights_only=True``: tensors and plain data only, so no
    code in the file runs.

    Args:
        path: a ``checkpoint.pt``.

    Raises:
        CheckpointError: the file is damaged, or holds objects other than tensors and plain
            containers (it is then refused unread).
    """
    return _load(path, str(path))


def _load(source, name: str):
    """``torch.load(weights_only=True)`` of a file or a chunk's bytes, its failures as one
    :class:`CheckpointError` naming ``name``."""
    try:
        return torch.load(source, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if "weights_only" in str(exc) or "Weights only" in str(exc):
            raise UnsafeCheckpoint(f"{name} holds objects other than tensors and plain data; "
                                  "refused (checkpoints are loaded with weights_only=True)") from None
        raise CheckpointError(f"{name} is corrupted or truncated (UnpicklingError)") from None
    except Exception as exc:  # torch raises many kinds for damaged bytes
        raise CheckpointError(f"{name} is corrupted or truncated ({type(exc).__name__})") from None


class CheckpointSink(Sink):
    """A run session's checkpoints (:class:`~mwmr_torch.engine.session.Sink`): a snapshot of the
    run after every sample it can be resumed from (:attr:`last`), written to ``folder`` where one
    is due.

    Args:
        folder: where ``checkpoint.pt`` and ``samples.bin`` go (a run folder, a batch's work folder).
        log: the folder's :class:`SampleLog` (a resumed run's holds the checkpoint's chunks).
        extra: ``extra(session, outcome)`` → the plain data a checkpoint keeps besides the state
            (a trainer's state, a batch's outcome so far; ``outcome`` None at the start), or None.
        from_start: take a snapshot at the start too (a run folder resumes from t = 0).
    """

    def __init__(self, folder: Path, log: SampleLog, extra=None, from_start: bool = False):
        self.folder, self.log, self.extra, self.from_start = Path(folder), log, extra, bool(from_start)
        #: the last snapshot to resume from (None before one), and the time of the last one on disk
        self.last: Checkpoint | None = None
        self.saved_t = 0.0

    def snapshot(self, session, state, next_index: int, outcome) -> Checkpoint:
        """The run as it stands after ``next_index`` samples.

        Args:
            session: the run session.
            state: its solver state.
            next_index: the index of the next logging time.
            outcome: the engine's outcome so far (None at the start).
        """
        extra = dict(self.extra(session, outcome) or {}) if self.extra is not None else {}
        if state.y.is_cuda:  # the random state of the device the run lives on, besides the CPU's
            extra["device_rng"] = torch.cuda.get_rng_state(state.y.device)
        rec = session.recorder
        return Checkpoint(state.snapshot(), next_index, rec.rows, session.wall(), torch.get_rng_state(), n_rows=len(rec),
                          extra=extra or None, log=self.log)

    def started(self, session) -> None:
        """The resumable start (with ``from_start``).

        Args:
            session: the run session.
        """
        self.saved_t = session.state.t
        if self.from_start:
            self.last = self.snapshot(session, session.state, session.start, None)

    def after(self, session, i: int, outcome, due: bool) -> None:
        """Snapshot after sample ``i``; written where ``due``.

        Args:
            session: the run session.
            i: the sample's index.
            outcome: the run so far.
            due: a checkpoint is due.
        """
        self.last = self.snapshot(session, outcome.state, i + 1, outcome)
        if due:
            self.last.save(self.folder)
            self.saved_t = outcome.state.t
