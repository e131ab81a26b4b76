"""Every error the package raises on purpose, in one place (each is re-exported where it is
raised, so ``mwmr_torch.core.config.ConfigError`` and ``mwmr_torch.ConfigError`` are this one).

What the command line does with them (mwmr_torch/cli.py): a :class:`ConfigError` (and its
:class:`ResumeError`), a :class:`CheckpointError`, a :class:`RunFolderError` or a
:class:`UsageError` is one line and exit code 2; a :class:`WriteError` mid-run is one line and
exit code 74 (the last checkpoint on disk resumes); a :class:`ClusterLost` 75 (resume later);
:class:`Interrupted` (a signal) and Ctrl-C end a run resumably, exit 128 + the signal.
"""
from __future__ import annotations

import contextlib
import signal
from pathlib import Path


class ConfigError(ValueError):
    """An invalid configuration; the message names the offending key.

    Args:
        key: dotted key path, e.g. ``critic.eta_c`` (empty for the whole file).
        message: what is wrong.
    """

    def __init__(self, key: str, message: str):
        self.key = key
        super().__init__(f"config key '{key}': {message}" if key else message)


class WriteError(OSError):
    """A run-folder file could not be written; the message names it and the cause.

    Args:
        path: the file.
        cause: the underlying error.
    """

    def __init__(self, path: Path, cause: BaseException):
        root = cause
        while root is not None and not getattr(root, "strerror", None):
            root = root.__context__  # torch's zip writer hides the OSError of a full disk
        detail = root.strerror if root is not None else (str(cause).splitlines() or [type(cause).__name__])[0]
        super().__init__(f"cannot write {path}: {detail}")
        self.path, self.cause = Path(path), cause


class UsageError(ValueError):
    """A command-line problem that is neither a config nor a run-folder error.

    Args:
        message: what is wrong.
    """


class RunFolderError(ValueError):
    """A run folder that cannot be reported on; the message says why.

    Args:
        message: what is wrong.
    """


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


class ResumeError(ConfigError):
    """A folder that ``--resume`` refuses (not one, complete, foreign or damaged); nothing in it
    is changed.

    Args:
        message: what is wrong.
    """

    def __init__(self, message: str):
        super().__init__("", message)


class StepSizeUnderflow(RuntimeError):
    """The adaptive step size fell below ``min_step`` (the solution is likely blowing up).

    Args:
        t: time where it happened.
        dt: the step size that was refused.
    """

    def __init__(self, t: float, dt: float):
        super().__init__(f"step size {dt:.3g} fell below the minimum at t = {t:.6g}")
        self.t, self.dt = t, dt


class StateBlowUp(RuntimeError):
    """A step's monitor found the state unusable (non-finite, or beyond a bound).

    Args:
        t: time of the step.
        reason: the monitor's reason.
    """

    def __init__(self, t: float, reason: str):
        super().__init__(f"{reason} at t = {t:.6g}")
        self.t, self.reason = t, reason


class BasisTraceError(RuntimeError):
    """A basis whose ``forward`` cannot be traced into a compiled loop (data-dependent Python:
    a branch or a loop on tensor values, ``.item()``, a NumPy call)."""


class ClusterLost(RuntimeError):
    """The Ray cluster went away mid-sweep; the folder is resumable.

    Args:
        message: what happened.
    """


class Interrupted(BaseException):
    """Raised (from a signal handler) to stop a run cleanly, as Ctrl-C does: like
    KeyboardInterrupt not an ``Exception``, so that no ``except Exception`` on the way (a
    component's contract check, say) mistakes it for that component's failure.

    Args:
        signum: the signal number.
    """

    def __init__(self, signum: int):
        super().__init__(f"signal {signum}")
        self.signum = signum


#: [depth of :func:`held_signals` blocks, the stop signal that came inside one (or None)]
_HELD = [0, None]


def stop_signal(signum: int, frame=None) -> None:
    """The CLI's handler of SIGTERM and SIGINT while a run, sweep or bench works: raises
    :class:`Interrupted` (``KeyboardInterrupt`` for SIGINT, as Python's own handler), or, inside
    :func:`held_signals`, at that block's end.

    Args:
        signum: the signal number.
        frame: the interrupted frame (unused).
    """
    if _HELD[0]:
        _HELD[1] = _HELD[1] or signum
        return
    raise KeyboardInterrupt if signum == signal.SIGINT else Interrupted(signum)


@contextlib.contextmanager
def held_signals():
    """A block that a stop signal does not cut in two: one that arrives inside it is raised
    where it ends (where it ends normally; an exception already on its way goes on alone).
    Why: a sample's sinks take it from the recorder, log it and snapshot the run; a signal
    between the two lost the sample's events while the checkpoint written on the way out
    counted it as logged (its TensorBoard steps then missed from the resumed run)."""
    _HELD[0] += 1
    try:
        yield
    finally:
        _HELD[0] -= 1
    if not _HELD[0] and _HELD[1] is not None:
        signum, _HELD[1] = _HELD[1], None
        stop_signal(signum)


__all__ = ["ConfigError", "WriteError", "UsageError", "RunFolderError", "CheckpointError", "UnsafeCheckpoint",
           "ResumeError", "StepSizeUnderflow", "StateBlowUp", "BasisTraceError", "ClusterLost", "Interrupted",
           "held_signals", "stop_signal"]
