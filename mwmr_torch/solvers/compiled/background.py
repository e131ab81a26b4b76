"""Compiling a stepping loop beside the run that needs it.

A run whose structure is not cached (``solver.compile: auto``) starts stepping eagerly at once
while a detached child process compiles its loop into the cache; at each sample the engine asks
whether the package is ready (:meth:`PendingLoop.ready`: a ``waitpid`` that does not wait) and,
once it is, loads it and goes on compiled from that sample with the same state, step size and
counters (:func:`~mwmr_torch.engine.simulation.simulate`).

A compile still running when the run ends goes on by itself: the child is in a session of its
own, at a lower priority, with its output sent nowhere, and it ends when its package (or its
``.failed`` note) is written, or after ``solver.compile_budget`` seconds (an alarm stops it), so
no process outlives its budget and the next run finds the structure compiled. A child that
finishes while this process lives is reaped when the run asks (:meth:`PendingLoop.ready`) or
when the process starts another (:func:`reap`), never left as a zombie for long.

One such compile runs at a time on a machine (a lock file in the cache): a run that finds one
running compiles its own loop first, as it would without a compile beside it (a long run
stepped eagerly to its end would cost more than the compile).

A compile may be followed by another that no run waits for (``then``: the faster whole-step
body of the same problem, for the runs after this one): once its package is written the child
hands that second compile to a process of its own and exits, so the run changes over at once.
That process runs at the lowest priority, holds no lock that a run waits on (its own,
``upgrade.lock``, keeps a second such compile from starting beside it) and ends, as every
compile here, within its budget.
"""
from __future__ import annotations

import math
import os
import signal
import time
from typing import Callable

#: the children started by this process that may still run: pid -> PendingLoop
_RUNNING: dict = {}

#: in the cache folder: the lock of the one compile beside a run, and of the one compile for later runs
BESIDE_LOCK, UPGRADE_LOCK = "beside.lock", "upgrade.lock"


class PendingLoop:
    """A loop compiling in a detached child process.

    Args:
        build: compiles and caches the loop (run in the child; its result is the package on disk).
        load: loads it from the cache in this process, or returns None (failed: its reason in
            the cache's ``.failed`` note).
        budget: seconds the compile may take.
        describe: what is compiling, for the run's notices.
        lock: a lock file that the child holds while it compiles (:class:`Busy` where another
            holds it); None: no lock.
        then: a second compile, run after ``build`` succeeded by a process of its own at the
            lowest priority (see the module), or None.
    """

    def __init__(self, build: Callable[[], object], load: Callable[[], object], budget: float, describe: str = "",
                 lock: str | os.PathLike | None = None, then: Callable[[], object] | None = None):
        reap()  # the children of this process's earlier runs that have ended since
        self.load, self.budget, self.describe = load, budget, describe
        self.started = time.monotonic()
        self.finished: float | None = None
        held = take_lock(lock) if lock is not None else None
        after = None
        if then is not None and lock is not None:  # under the upgrade lock beside the held one
            folder = os.path.dirname(os.fspath(lock))
            after = lambda: compile_alone(then, budget, folder)  # noqa: E731
        try:
            self.pid = _detach(build, budget, held, after)
        finally:
            if held is not None:
                os.close(held)  # the child holds its own copy until it ends
        _RUNNING[self.pid] = self

    def ready(self) -> bool:
        """Whether the child has ended (its package, or its failure, is on disk); no arguments."""
        if self.finished is not None:
            return True
        try:
            pid, _ = os.waitpid(self.pid, os.WNOHANG)
        except ChildProcessError:  # reaped elsewhere
            pid = self.pid
        if pid == 0:
            return False
        self.finished = time.monotonic()
        _RUNNING.pop(self.pid, None)
        return True

    @property
    def seconds(self) -> float:
        """How long the compile has run (or ran); no arguments."""
        return (self.finished or time.monotonic()) - self.started


class Busy(RuntimeError):
    """Another compile runs beside a run on this machine (one at a time: a bench of many
    structures would otherwise start one per cell on a machine of two cores)."""


def take_lock(lock) -> int:
    """An exclusive lock on the file ``lock`` (its descriptor), or :class:`Busy` where another
    process holds it.

    Args:
        lock: the lock file's path (made where missing).
    """
    import fcntl

    fd = os.open(os.fspath(lock), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise Busy("another stepping loop is compiling beside a run on this machine") from None
    return fd


def wait_lock(lock, deadline: float, poll: float = 0.2, on_wait: Callable[[], object] | None = None
              ) -> tuple[int | None, bool]:
    """:func:`take_lock`, waiting while another process holds it until ``deadline``
    (``time.monotonic()``): (the descriptor, or None past the deadline; whether it waited).

    Args:
        lock: the lock file's path (made where missing).
        deadline: when to give up.
        poll: seconds between tries.
        on_wait: called once where the lock is found held, before the wait (to say so).
    """
    waited = False
    while True:
        try:
            return take_lock(lock), waited
        except Busy:
            if time.monotonic() > deadline:
                return None, waited
            if not waited and on_wait is not None:
                on_wait()
            waited = True
            time.sleep(poll)


def _max_fd() -> int:
    try:
        return os.sysconf("SC_OPEN_MAX")
    except (OSError, ValueError):
        return 4096


def _detach(build: Callable[[], object], budget: float, held: int | None = None,
            then: Callable[[], object] | None = None, priority: int = 10) -> int:
    """Fork a child in a session of its own that runs ``build()`` and exits (stopped by an
    alarm after ``budget`` seconds and a little), keeping the descriptor ``held`` (its lock)
    and closing every other one it inherited; its pid. With ``then``, the child calls it once
    ``build()`` gave a result (:func:`compile_alone` of the next compile: it returns at once),
    then exits. ``priority`` 19: the lowest (nice and autogroup), else a lower one."""
    import torch

    pid = os.fork()
    if pid:
        return pid
    code = 1
    try:
        os.setsid()
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            signal.signal(sig, signal.SIG_DFL)
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        if math.isfinite(budget):
            signal.alarm(int(budget) + 30)
        try:
            os.nice(19 if priority >= 19 else 5)  # the run beside it keeps its core (19: the lowest; nice adds up)
        except OSError:
            pass
        try:  # and a session of its own is a scheduler group of its own (Linux's autogroup), whose
            # weight alone counts against the run's: without this the compile took half the CPU and the
            # eager run beside it slowed 2.5× (a 32-member sweep: 64 s alone, over 156 s beside)
            with open("/proc/self/autogroup", "w") as fh:
                fh.write(str(priority))
        except OSError:
            pass
        devnull = os.open(os.devnull, os.O_RDWR)
        for fd in (0, 1, 2):  # nothing of it reaches the terminal after the run has ended
            os.dup2(devnull, fd)
        # nor holds the run's other pipes open (a caller reading them to their end would wait for it)
        keep = sorted({devnull, *([] if held is None else [held])})
        low = 3
        for fd in keep:
            os.closerange(low, fd)
            low = fd + 1
        os.closerange(low, _max_fd())
        torch.set_num_threads(1)
        code = 0 if build() is not None else 1
        if code == 0 and then is not None:
            try:
                then()
            except OSError:  # no lock file for the next compile: it is not started
                pass
    except BaseException:  # noqa: BLE001 - the child only exits; its failure is noted on disk
        code = 1
    finally:
        os._exit(code)


def compile_alone(build: Callable[[], object], budget: float, folder, lock_name: str = UPGRADE_LOCK) -> bool:
    """Run ``build()`` in a detached process of its own at the lowest priority, under
    ``folder/lock_name`` (none started where another holds it), for later runs: no run waits
    on it or asks after it. Whether it started.

    Args:
        build: the compile (its result is the package on disk).
        budget: seconds it may take.
        folder: the cache folder the lock file goes in.
        lock_name: the lock file's name (``upgrade.lock``: the whole-step compiles for later runs).
    """
    try:
        lock = take_lock(os.path.join(os.fspath(folder), lock_name))
    except Busy:
        return False
    try:
        _detach(build, budget, lock, priority=19)
    finally:
        os.close(lock)
    return True


def reap() -> None:
    """Collect the children that have ended (no waiting); the running ones go on. No arguments."""
    for pending in list(_RUNNING.values()):
        pending.ready()

