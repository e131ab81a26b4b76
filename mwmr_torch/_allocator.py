"""The command line's memory allocator: glibc's per-thread cache of small blocks, enlarged.

Every iteration of a compiled loop makes and frees a few hundred small tensor handles and
buffers (AOTInductor's C shim: a handle per carried and per passed tensor, in the loop's
condition and again in its body). glibc keeps 7 freed blocks of each size in its per-thread
cache; the rest go to its bins, and the next large request consolidates them: on the main job
(configs/repro_rho_pos.yaml, whole-step loop, one thread) malloc and free were a third of the
stepping. With 1,000 blocks a size the stepping takes 24–27 µs an evaluation instead of
31–52 µs (docs/PERFORMANCE.md). glibc reads the setting only when a process starts, so the
command line runs itself again once, with ``GLIBC_TUNABLES`` set, before torch is imported
(a bare interpreter start, ~30 ms). A Python program that imports mwmr_torch is left as it is:
start it with ``GLIBC_TUNABLES=glibc.malloc.tcache_count=1000`` for the same effect.

``MWMR_TORCH_TCACHE=0`` keeps glibc's default; a ``GLIBC_TUNABLES`` that already names
``tcache_count`` is left alone. Nothing changes where the C library is not glibc.
"""
from __future__ import annotations

import os
import sys

TUNABLE = "glibc.malloc.tcache_count=1000"
#: the variable that turns it off (``0``)
SWITCH = "MWMR_TORCH_TCACHE"


def is_cli(argv: list[str]) -> bool:
    """Whether the interpreter's command line ``argv`` (``sys.orig_argv``) runs mwmr-torch's
    command line: the ``mwmr-torch`` script or ``python -m mwmr_torch.cli``."""
    if len(argv) > 1 and os.path.basename(argv[1]) == "mwmr-torch":
        return True
    return any(a == "-m" and b == "mwmr_torch.cli" for a, b in zip(argv[1:], argv[2:]))


def tunables(current: str | None) -> str | None:
    """``GLIBC_TUNABLES`` with :data:`TUNABLE` added, or None where it needs nothing (it names
    the cache's count already)."""
    if current and "tcache_count" in current:
        return None
    return f"{current}:{TUNABLE}" if current else TUNABLE


def tune_cli() -> None:
    """Run this process again with :data:`TUNABLE`, where it is mwmr-torch's command line on
    glibc without it (no arguments; called by the package before anything else is imported)."""
    if is_cli(list(getattr(sys, "orig_argv", ()))):
        run_again_with_cache()


def run_again_with_cache() -> None:
    """Run this process's command line again with :data:`TUNABLE` added to ``GLIBC_TUNABLES``
    (the same process id, arguments and environment otherwise), on glibc, unless it is there
    or :data:`SWITCH` is ``0``; a script calls it first thing (benchmarks/floor.py does, so
    that its loop steps as the command line's)."""
    argv = list(getattr(sys, "orig_argv", ()))
    if os.environ.get(SWITCH) == "0" or not sys.platform.startswith("linux") or not sys.executable or not argv:
        return
    try:
        if not os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc"):
            return
    except (ValueError, OSError):
        return
    value = tunables(os.environ.get("GLIBC_TUNABLES"))
    if value is None:
        return
    env = dict(os.environ, GLIBC_TUNABLES=value)  # the new process finds tcache_count set: it runs on
    try:
        sys.stdout.flush(), sys.stderr.flush()
        os.execve(sys.executable, [sys.executable, *argv[1:]], env)
    except OSError:
        pass  # the process goes on with glibc's default


def setting() -> str | None:
    """The allocator setting this process started with (its ``GLIBC_TUNABLES``), for summaries."""
    return os.environ.get("GLIBC_TUNABLES")
