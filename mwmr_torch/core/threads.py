"""How many intra-op threads a run steps with.

A run of one member steps GEMMs of a few hundred rows (ΓS for N = 147, 31 points): too small
for a second thread to pay, and where another process holds the second core, the second
thread's waits made optimal_q1's compiled loop 4× slower (1.47 ms against 0.37 ms an
evaluation, alternated in one process; docs/PERFORMANCE.md). Quiet, one thread and two
measured the same (paired 0.995). So a run of one member takes one thread, a batch keeps
torch's setting, and ``MWMR_TORCH_THREADS`` decides for every run where it is set (jobs in
processes of their own take one unless it says otherwise: :func:`job_threads`).
"""
from __future__ import annotations

import contextlib
import os
from typing import Iterator

import torch

from .._launch import WORKERS_ENV, usable_cores
from .config import ConfigError

#: the environment variable that sets every run's and job's intra-op threads
THREADS_ENV = "MWMR_TORCH_THREADS"


def env_threads() -> int | None:
    """``MWMR_TORCH_THREADS`` as a positive integer, or None where it is unset or empty.

    Raises:
        ConfigError: it is set to anything but a positive integer.
    """
    return _positive_env(THREADS_ENV, "intra-op threads")




def local_workers() -> int:
    """Processes that run a sweep's or bench's batches at once on this machine:
    ``MWMR_TORCH_WORKERS`` where set, else the cores this process may use (1: one batch after
    another, in this process).

    Raises:
        ConfigError: it is set to anything but a positive integer.
    """
    n = _positive_env(WORKERS_ENV, "worker processes")
    return n if n is not None else usable_cores()


def _positive_env(name: str, what: str) -> int | None:
    """The environment variable ``name`` as a positive integer, None where unset or empty."""
    raw = os.environ.get(name, "").strip()
    if not raw:
        return None
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if n < 1:
        raise ConfigError("", f"{name} must be a positive integer ({what}), got {raw!r}")
    return n


def run_threads(rows: int) -> int | None:
    """The intra-op threads a run of ``rows`` members steps with: ``MWMR_TORCH_THREADS``
    where set, else 1 for a single member, else None (torch's setting stays).

    Args:
        rows: the members stepped together (the state's rows).
    """
    n = env_threads()
    return n if n is not None else (1 if rows == 1 else None)


def job_threads() -> int:
    """Intra-op threads of a job in a process of its own: ``MWMR_TORCH_THREADS``, else 1
    (processes sharing a machine's cores each taking all of them was measured 3–4× slower
    on 2 cores)."""
    n = env_threads()
    return 1 if n is None else n


@contextlib.contextmanager
def intra_op_threads(n: int | None) -> Iterator[int]:
    """Step with ``n`` intra-op threads inside the block (None: leave torch's setting), and
    restore the setting before after it; yields the threads in effect.

    Args:
        n: the threads, or None.
    """
    before = torch.get_num_threads()
    if n is not None and n != before:
        torch.set_num_threads(n)
    try:
        yield torch.get_num_threads()
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)
