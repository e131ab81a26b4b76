"""Atomic writes into a run folder: a temporary file, then a rename. A write that fails (a
full disk, say) leaves no temporary file behind and the previous version intact, and is
reported as one :class:`WriteError` naming the file."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

from .errors import WriteError  # noqa: F401 - its home, re-exported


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
