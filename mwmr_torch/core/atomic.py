"""Atomic writes into a run folder: a temporary file, then a rename. A write that fails (a
full disk, say) leaves no temporary file behind and the previous version intact, and is
reported as one :class:`WriteError` naming the file."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Callable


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


def atomic_write(path: Path, write: Callable, binary: bool = True) -> None:
    """Write ``path`` through ``write(file handle)`` into ``path.tmp``, fsync, rename.

    Args:
        path: destination.
        write: called with the open temporary file.
        binary: open in binary mode.

    Raises:
        WriteError: the write or the rename failed; the temporary file is removed.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb" if binary else "w") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except (OSError, RuntimeError) as exc:  # torch's zip writer reports a full disk as a RuntimeError
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise WriteError(path, exc) from None
