"""Compiling a loop into its cached package: the export and AOTInductor (:func:`compiled_loop`),
in forked child processes stopped after ``solver.compile_budget`` seconds
(:func:`compile_all`), with the failure of a structure noted beside its package.
"""
from __future__ import annotations

import logging
import math
import os
import time
import warnings
from pathlib import Path

import torch
from torch import nn

from ..base import COMPILE_BUDGET, RHS
from . import program_cache
from .background import wait_lock
from .cache import (
    DIED_NOTE,
    TIMEOUT_NOTE,
    cache_dir,
    key_of,
    note_failure,
    standing_failure,
    structure_parts,
    what_is_new,
    write_manifest,
)
from .program import EvaluationProgram, SteppingLoop, evaluation_fields, example_args, rhs_tensors, rows_dynamic, tensors_dynamic
from .runtime import CompiledLoop, Package

_log = logging.getLogger(__name__)


#: compiling notices: shown by the CLI even with ``--no-progress`` (between INFO and WARNING)
NOTICE = 25


#: why the last :func:`compiled_loop` returned None (one entry: read by :func:`loop_for`)
LAST_REASON: list = [None]


def compiled_loop(f: RHS, loop: SteppingLoop, y: torch.Tensor, settings: tuple = (0.0, 0.0, 0.0),
                  build: bool = True, members: tuple | None = None, quiet: bool = False,
                  budget: float = COMPILE_BUDGET, evaluation: bool = False) -> CompiledLoop | None:
    """The compiled :class:`SteppingLoop` of this structure: loaded from the cache, else
    compiled (``build``) and cached. Returns None where it is not cached and ``build`` is
    False, where ``f`` is not an ``nn.Module``, and where compiling fails or runs past
    ``budget`` seconds (with a ``RuntimeWarning``: the caller steps eagerly). The reason of the
    last None is kept in :data:`LAST_REASON`.

    Args:
        f: the right-hand side.
        loop: the loop to compile.
        y: the state ``(B, D)`` (its shape, dtype and device are compiled in).
        settings: ``(rtol, atol, min_step)`` the loop is called with.
        build: compile when not cached.
        members: for a loop over any number (≥ 2) of rows, the names of the right-hand
            side's per-member tensors (their first dimension is the rows'); None: ``y``'s rows.
        quiet: no warning where the structure cannot be keyed (a class without readable
            source, defined interactively) or failed to compile in an earlier run (a
            ``.failed`` note beside the package says why); a compile failing now always warns.
        budget: seconds the compile may take (it runs in a child process that is stopped then).
        evaluation: compile the samples' evaluation (:func:`evaluation_for`) alongside the
            loop, in a second child, where the loop is compiled now (a batch of one).
    """
    LAST_REASON[0] = None
    if not isinstance(f, nn.Module):
        LAST_REASON[0] = "the right-hand side is not an nn.Module"
        return None
    try:
        kind = ("rows-" if members is not None else "") + ("dense-" if loop.dense else "") + \
            ("evaluating-" if loop.evaluates else "") + (f"samples{loop.samples}-" if loop.samples else "")
        prefix = f"{loop.tableau.name}-{kind}"
        parts = structure_parts(f, loop, y, members)
        path = cache_dir() / f"{prefix}{key_of(parts)}.pt2"
    except Exception as exc:  # noqa: BLE001 - a plugin whose source cannot be read: no cache, no compile
        LAST_REASON[0] = f"cannot key the compiled loop ({type(exc).__name__}: {exc})"
        if build and not quiet:
            warnings.warn(f"{LAST_REASON[0]}; stepping eagerly", RuntimeWarning, stacklevel=3)
        return None
    t0 = time.perf_counter()
    found = _cached(path, loop, settings, budget, quiet, t0)
    if found is not None:
        return found or None
    if not build:
        LAST_REASON[0] = "not cached"
        return None
    # one compile of a structure at a time on a machine: a process that finds another compiling it
    # waits for that package (two compiling one structure at once raced in the compiler's own cache)
    lock = _structure_lock(path, budget)
    try:
        found = _cached(path, loop, settings, budget, quiet, t0) if lock[1] else None
        if found is not None:  # the other process's package (or its failure: so would this compile fail)
            if found:
                found.waited = found.seconds
            return found or None
        _log.log(NOTICE, "compiling the stepping loop of this problem (%s, %s body; once per structure, at most "
                 "%.0f s, cached in %s)", loop.tableau.name, "whole-step" if loop.unroll else "stage", budget, path.parent)
        new = what_is_new(parts, path.parent, prefix)
        if new is not None:
            _log.log(NOTICE, "a new structure (%s): %s", path.stem, new)

        builds = [lambda: _package(loop, f, example_args(f, loop, y), path, y,
                                   rows_dynamic(f, members, loop.dense, loop.unroll, loop.samples))]
        job = None
        if evaluation and members is None:
            try:
                job = evaluation_job(f, loop.names, y, path)
            except Exception:  # noqa: BLE001 - an evaluate that fails here fails at the first sample, where it is told
                job = None
        if job is not None and not job[0].exists() and standing_failure(job[0], budget) is None:
            _log.log(NOTICE, "compiling this problem's evaluation for its samples beside it (once per structure)")
            builds.append(job[3])
        (why, transient), *extra = compile_all(builds, budget)
        if extra and extra[0][0] is not None:
            evaluation_failed(job[0], *extra[0])
        run = None
        program = program_of(path) if why is None else None
        reused = program is not None and program[1]
        if why is None:
            try:
                run = Package(path)
            except Exception as exc:  # noqa: BLE001 - built but not loadable here
                why, transient = f"{type(exc).__name__}: {(str(exc).splitlines() or [''])[0][:200]}", False
                if reused:  # a kept package that does not load: compile next time
                    program_cache.forget(program[0])
                    path.unlink(missing_ok=True)
                    why, transient = f"the kept package of its program did not load ({why}); removed: the next try compiles", True
        if why is not None:
            LAST_REASON[0] = f"compiling the stepping loop failed ({why})"
            warnings.warn(f"{LAST_REASON[0]}; stepping eagerly", RuntimeWarning, stacklevel=3)
            note_failure(path, why, transient)
            return None
        seconds = time.perf_counter() - t0
        if reused:
            _log.log(NOTICE, "exported in %.0f s to a program compiled before (%s): its package reused: %s",
                     seconds, program[0], path.name)
        else:
            _log.log(NOTICE, "compiled in %.0f s: %s", seconds, path.name)
        write_manifest(path, parts)
        return CompiledLoop(run, loop, settings, path, True, seconds)
    finally:
        if lock[0] is not None:
            os.close(lock[0])


def _cached(path: Path, loop: SteppingLoop, settings: tuple, budget: float, quiet: bool, t0: float):
    """The cached package's loop; False where a ``.failed`` note stands for the structure (told
    once, unless ``quiet``: then the run steps eagerly); None where neither is there (a damaged
    package is removed, to compile again)."""
    note = standing_failure(path, budget)  # a structure that cannot be compiled: say so once, not at every run
    if note is not None:
        LAST_REASON[0] = f"this structure did not compile before ({note})"
        if not quiet:
            warnings.warn(f"{LAST_REASON[0]}; stepping eagerly", RuntimeWarning, stacklevel=4)
        return False
    if path.exists():
        try:
            return CompiledLoop(Package(path), loop, settings, path, False, time.perf_counter() - t0)
        except Exception:  # noqa: BLE001 - a damaged or foreign package: compile it again
            path.unlink(missing_ok=True)
    return None


def _structure_lock(path: Path, budget: float) -> tuple[int | None, bool]:
    """An exclusive lock on ``path``'s structure (a ``.lock`` file beside it), waited for at most
    ``budget`` seconds and a minute (another process's compile ends within its budget): (its
    descriptor, or None where none could be had; whether another process held it)."""
    deadline = time.monotonic() + (budget + 60 if math.isfinite(budget) else 3600)
    def told():  # a wait of minutes (a compile beside an earlier run, say) is not silent
        _log.log(NOTICE, "another process is compiling this structure (%s): waiting for its package, at most %.0f s",
                 path.name, deadline - time.monotonic())
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return wait_lock(path.with_name(path.stem + ".lock"), deadline, on_wait=told)
    except OSError:  # no cache folder to lock in: the compile tells why
        return None, False


def _package(program: nn.Module, f: nn.Module, args: tuple, path: Path, y: torch.Tensor, dynamic_shapes=None) -> None:
    """Export ``program`` (over the right-hand side ``f``) on ``args`` and compile it into the
    package ``path`` (through a temporary file: a package on disk is always whole); a basis
    that takes ∇φ from autograd is traced into aten first (:func:`~mwmr_torch.bases.traced.prepared`)."""
    from ...bases import traced

    with torch.no_grad(), warnings.catch_warnings(), traced.prepared(f, y.dtype, y.device):
        warnings.simplefilter("ignore")  # torch's own deprecations and notes inside export
        path.parent.mkdir(parents=True, exist_ok=True)
        exported = torch.export.export(program, args, strict=True, dynamic_shapes=dynamic_shapes)
        options = _inductor_options(y)
        key = program_cache.program_key(exported, options)
        if program_cache.reuse(key, path):  # the same program compiled before, for another structure
            _note_program(path, key, True)
            return
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.pt2")
        try:
            torch._inductor.aoti_compile_and_package(exported, package_path=str(tmp), inductor_configs=options)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        program_cache.keep(key, path)
        _note_program(path, key, False)


def _note_program(path: Path, key: str, reused: bool) -> None:
    """Say beside the package which program it is (``.program``: its key, and whether its
    package was reused), for the compiling process's notice; a ``.died`` note of an earlier try
    goes (a death long after this success is a first one again)."""
    path.with_suffix(".died").unlink(missing_ok=True)
    try:
        path.with_suffix(".program").write_text(f"{key} {'reused' if reused else 'compiled'}\n")
    except OSError:
        pass


def program_of(path: Path) -> tuple[str, bool] | None:
    """``(program key, reused)`` of the package ``path`` (its ``.program`` note), or None."""
    try:
        key, how = path.with_suffix(".program").read_text().split()
    except (OSError, ValueError):
        return None
    return key, how == "reused"


def _inductor_options(y: torch.Tensor) -> dict:
    """One OpenMP thread below ~10⁵ state entries (its start-up costs more than it saves)."""
    return {"cpp.threads": 1} if y.numel() < 100_000 else {}


def evaluation_job(f: RHS, names: list[str], y: torch.Tensor, loop_path: Path):
    """``(path, kind, fields, build)`` of the samples' evaluation package of the loop at
    ``loop_path`` (``build()`` compiles it into ``path``), or None where ``f`` has no
    ``evaluate`` returning a dataclass or ``y`` is not a batch of one."""
    got = evaluation_fields(f, y)
    if got is None:
        return None
    kind, fields = got
    path = loop_path.with_name(loop_path.stem + "-evaluate.pt2")
    program = EvaluationProgram(f, names, fields)
    args = (tuple(v.clone() for v in rhs_tensors(f)[1]), torch.zeros(1, 1, dtype=y.dtype, device=y.device), y.clone())
    tensors = tensors_dynamic(f)
    dynamic = None if tensors is None else (tensors, None, None)
    return path, kind, fields, lambda: _package(program, f, args, path, y, dynamic)


def evaluation_failed(path: Path, why: str, transient: bool) -> None:
    """Warn that the samples' evaluation did not compile; keep a ``.failed`` note unless the
    cause may pass (a full disk)."""
    warnings.warn(f"compiling the samples' evaluation failed ({why}); evaluating them eagerly",
                  RuntimeWarning, stacklevel=3)
    note_failure(path, why, transient)


def _first_words(exc: BaseException, limit: int = 400) -> str:
    """An exception's message in one line: its lines joined (a message whose first line ends
    in a colon says what it means on the next ones), cut at ``limit`` characters; the trace
    errors of a basis (:class:`~mwmr_torch.bases.traced.BasisTraceError`) whole."""
    from ...bases.traced import BasisTraceError

    text = " ".join(str(exc).split())
    return text if isinstance(exc, BasisTraceError) or len(text) <= limit else text[:limit - 3] + "..."


def _exit_words(code: int | None) -> str:
    """A child's exit code in words: ``killed by SIGSEGV`` for a signal, else ``exit code 3``."""
    import signal

    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            pass
    return f"exit code {code}"


def compile_within(build, budget: float) -> tuple[str | None, bool]:
    """Run ``build()`` in a forked child process (its compiler processes in a group of their
    own), stopped with them after ``budget`` seconds or when this process is interrupted:
    ``(None, False)`` when it finished, else ``(why, transient)`` — transient where another
    try may succeed (an OSError such as a full disk; not a timeout or a compiler error)."""
    return compile_all([build], budget)[0]


def compile_all(builds: list, budget: float) -> list[tuple[str | None, bool]]:
    """:func:`compile_within` for several builds at once, each in its own child (so that two
    packages of one run compile side by side on two cores), all within one ``budget``; one
    ``(why, transient)`` per build, in order."""
    import multiprocessing
    import signal
    from multiprocessing.connection import wait

    ctx = multiprocessing.get_context("fork")

    def child(build, send):
        os.setsid()
        for sig in (signal.SIGTERM, signal.SIGINT):  # not the CLI's handlers: stopped is stopped
            signal.signal(sig, signal.SIG_DFL)
        if math.isfinite(budget):
            signal.alarm(int(budget) + 10)  # outlives a parent killed with SIGKILL by no more than this
        torch.set_num_threads(1)
        try:
            torch._inductor.config.compile_threads = 1  # no worker pool inside the child
            build()
            send.send(None)
        except BaseException as exc:  # noqa: BLE001 - reported to the parent, which decides
            text = f"{type(exc).__name__}: {_first_words(exc)}"
            send.send((text, isinstance(exc, OSError) or "OSError" in text))

    procs, pipes = [], []
    try:
        for build in builds:
            receive, send = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=child, args=(build, send), name="mwmr-torch-compile")
            proc.start()
            send.close()
            procs.append(proc)
            pipes.append(receive)
        results: list = [None] * len(builds)
        deadline = time.monotonic() + budget if math.isfinite(budget) else math.inf
        waiting = dict(enumerate(pipes))
        while waiting:
            left = deadline - time.monotonic()
            ready = wait(list(waiting.values()), None if left == math.inf else max(left, 0.0))
            if not ready:
                for i in waiting:
                    results[i] = (f"{TIMEOUT_NOTE}{budget:g} s (solver.compile_budget); stopped", False)
                break
            for i in [i for i, r in waiting.items() if r in ready]:
                del waiting[i]
                try:
                    got = pipes[i].recv()
                except EOFError:
                    procs[i].join(5)
                    results[i] = (f"{DIED_NOTE} ({_exit_words(procs[i].exitcode)})", False)
                    continue
                if got is None:
                    procs[i].join(30)  # it is leaving: the package is in place
                results[i] = (None, False) if got is None else tuple(got)
        return results
    finally:
        for proc in procs:
            if proc.is_alive():
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    proc.kill()
            proc.join()
        for receive in pipes:
            receive.close()
