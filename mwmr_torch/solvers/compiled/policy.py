"""Which loop a run steps through, and why: compiled or eager, the whole-step or the stage body,
compiled first or beside the run (:func:`loop_for`, :func:`changeover`), and the report of that
choice that ``summary.json`` carries (:func:`loop_report`).
"""
from __future__ import annotations

import logging
import os

import torch
from torch import nn

from ..base import COMPILE_BUDGET, RHS
from . import background as bg
from .build import LAST_REASON, NOTICE, compiled_loop, program_of
from .cache import cache_dir
from .program import SteppingLoop, evaluation_fields, rhs_tensors
from .runtime import CompiledLoop

_log = logging.getLogger(__name__)


#: ``solver.compile: auto`` compiles a loop that is not cached yet only for runs of at least
#: this many simulated member-seconds (members × duration): a smaller run costs less eagerly
#: than the 20–40 s compile.
AUTO_COMPILE_AFTER = 20.0


#: ``solver.loop: auto`` compiles the whole-step body (a step per iteration: 1.6–2× faster
#: runs for about twice the compile) for runs of at least this many simulated member-seconds,
#: or wherever that body is cached already; the stage-by-stage body otherwise.
STEP_LOOP_AFTER = 200.0


#: ... and for states of at least this many entries, whatever the run's length: the stage body
#: rewrites its whole stack of stages every iteration, 4.5× the whole step's time per
#: evaluation on a 21,916-entry state (optimal_q1: 0.92 vs 0.20 ms).
STEP_LOOP_STATE = 10_000


#: ``solver.loop: auto`` runs of at least this many member-seconds that compile the stage body
#: beside them follow it with the whole-step body, compiled at the lowest priority once the
#: stage body is in place (no run waits on it), for the runs after them: the main job's
#: stepping 3.1 → 1.9 s, VL2010's 0.75 → 0.45 s. ``MWMR_TORCH_UPGRADE=0`` turns it off.
UPGRADE_AFTER = 50.0


#: the landed states a whole-step loop of a batch of one keeps per call at most, in bytes: it
#: lands on as many logging times per call as fit (2 to :data:`MOST_SAMPLES`; fewer than 2: one
#: per call), since the buffer is copied at every iteration (~20 µs for 256 KiB). The stage body
#: lands on one per call: its bookkeeping of the landed states at every stage cost more than the
#: calls it saved on a small problem (vrabie2009's stepping 0.145 → 0.187 s; VL2010's 0.58 → 0.50 s)
SAMPLE_BYTES = 256 * 1024
MOST_SAMPLES = 32


def samples_per_call(y: torch.Tensor) -> int:
    """The logging times a whole-step loop of a batch of one lands on per call
    (:attr:`~mwmr_torch.solvers.compiled.SteppingLoop.samples`; 0: one at a time).

    Args:
        y: the state ``(1, D)``.
    """
    fit = SAMPLE_BYTES // max(1, y.numel() * y.element_size())
    return min(MOST_SAMPLES, fit) if fit >= 2 else 0


#: a dense loop's interpolations per step cost ``stages × D`` products each: as many per step as
#: this many products allow (at least 2, at most half a call's samples; the robot's 2,716-wide
#: state: 4, the 2-D problems: 16); a step that would pass more logging times is taken eagerly
INTERPOLATION_PRODUCTS = 80_000


def interpolated_per_step(y: torch.Tensor, stages: int) -> int:
    """The logging times a dense whole-step loop of a batch of one interpolates at per step
    (:attr:`~mwmr_torch.solvers.compiled.SteppingLoop.per_step`).

    Args:
        y: the state ``(1, D)``.
        stages: the method's stages.
    """
    return max(2, min(samples_per_call(y) // 2, INTERPOLATION_PRODUCTS // max(1, stages * y.numel())))


def _upgrades(work: float) -> bool:
    return work >= UPGRADE_AFTER and os.environ.get("MWMR_TORCH_UPGRADE", "1") != "0"


def loop_for(solver, f: RHS, y: torch.Tensor, lead: int, duration: float,
             members: list[str] | None = None, dense: bool = False,
             evaluation: bool = False, evaluates: bool = False, background: bool = False) -> CompiledLoop | None:
    """The compiled stepping loop of ``solver`` for a batch of one (or, with ``members``, for
    any number of rows of a per-member batch), or None (then the engine
    steps eagerly): with ``solver.compile`` True always (compiled now if it is not cached; a
    failure warns and steps eagerly), with ``"auto"`` when it is cached or the run's members ×
    duration reach :data:`AUTO_COMPILE_AFTER` simulated seconds, with ``"cached"`` only when it
    is cached (nothing is compiled, beside the run or after it), with False never. Its body is
    ``solver.loop``'s: ``"step"`` (a whole step per iteration), ``"stage"`` (a stage per
    iteration) or ``"auto"``: the cached one (the whole step first), else the whole step for runs
    of :data:`STEP_LOOP_AFTER` member-seconds or more or states of :data:`STEP_LOOP_STATE`
    entries or more, and the stage body otherwise. A compile may take ``solver.compile_budget``
    seconds. Asked again for the same right-hand side and kind
    (``dense``, ``evaluates``), it answers from the solver's memory (a
    failed compile is not retried); :func:`loop_report` says which loop it chose and why.

    Args:
        solver: a :class:`~mwmr_torch.solvers.base.Solver` with a ``tableau``.
        f: the right-hand side (an ``nn.Module``; other callables step eagerly).
        y: the state ``(1, D)``.
        lead: columns that the divergence bound applies to.
        duration: the time the run ends at (s).
        members: the names of the per-member tensors of a batch stepped member by member
            (:func:`~mwmr_torch.solvers.per_member.member_tensors`); None for a batch of one.
        dense: the loop that samples from dense output (``SteppingLoop(dense=True)``).
        evaluation: the run's samples will need the compiled evaluation (:func:`evaluation_for`):
            where the loop is compiled now, it is compiled alongside.
        evaluates: a whole-step loop (of a first-same-as-last method, a batch of one) that
            evaluates ``f.evaluate`` at every call's start and returns its fields
            (:attr:`SteppingLoop.evaluates`; :attr:`CompiledLoop.started`), for samples that
            change the right-hand side at every one: then no evaluation is compiled beside it.
        background: with ``solver.compile`` ``"auto"``, a loop that would be compiled now is
            compiled beside the run instead (:mod:`~mwmr_torch.solvers.compiled.background`): None
            is returned at once and :func:`changeover` hands the loop over once it is ready.
            Only for runs below :data:`STEP_LOOP_AFTER` member-seconds with states below
            :data:`STEP_LOOP_STATE` entries; longer or larger runs compile first. With
            ``solver.loop`` ``"auto"`` and runs of :data:`UPGRADE_AFTER` member-seconds or more,
            the whole-step body is compiled after it for the runs that follow.
    """
    mode, tab, body = solver.compile, solver.tableau, getattr(solver, "loop", "auto")
    memory = solver.__dict__.setdefault("_loops", {})
    mkey, asked = (id(f), members is not None), (bool(dense), bool(evaluates))
    pending = solver.__dict__.get("_pending", {}).get(mkey)
    if pending is not None and pending[0] is f and pending[2] == asked:
        return changeover(solver, f, members is not None)  # None while it compiles
    kept = memory.get(mkey)
    if kept is not None and kept[0] is f and (kept[1] is None or kept[3:] in ((), (asked,))):
        return kept[1]  # a loop of another kind is looked for again; an entry placed without its ask answers any
    why = None
    if mode is False:
        why = "solver.compile is false"
    elif tab is None:
        why = f"{type(solver).__name__} has no Runge–Kutta tableau to compile"
    elif y.shape[0] != 1 and members is None:
        why = "a shared-step batch of several members steps eagerly (solver.step_size: per_member compiles)"
    elif not isinstance(f, nn.Module):
        why = "the right-hand side is not an nn.Module"
    if why is not None:
        memory[mkey] = (f, None, why, asked)
        return None
    names = rhs_tensors(f)[0]
    adaptive = tab.e is not None
    settings = (solver.rtol, solver.atol, solver.min_step) if adaptive else (0.0, 0.0, 0.0)
    work = y.shape[0] * duration
    rows = None if members is None else tuple(members)
    budget = float(getattr(solver, "compile_budget", COMPILE_BUDGET))

    fields = None
    if evaluates and members is None and tab.fsal and not dense:
        got = evaluation_fields(f, y)
        fields = got if got is not None and "dy" in got[1] else None

    def compiled(unroll: bool, build: bool):
        several = unroll and members is None and fields is None
        loop = SteppingLoop(f, tab, names, lead, solver.controller if adaptive else None, unroll=unroll, dense=dense,
                            evaluates=fields if unroll else None, samples=samples_per_call(y) if several else 0,
                            per_step=interpolated_per_step(y, tab.stages) if several and dense else 0)
        # a look into the cache is quiet (a `.failed` note is told by the try to build, once)
        return compiled_loop(f, loop, y, settings, build, rows, quiet=not build, budget=budget,
                             evaluation=evaluation and loop.evaluates is None)
    build = mode is True or (mode == "auto" and work >= AUTO_COMPILE_AFTER)
    reason = None
    # beside the run where the stage body would be compiled (runs under STEP_LOOP_AFTER member-seconds
    # and states under STEP_LOOP_STATE entries: the research loop's short runs); a long or large run
    # compiles its whole-step loop first, as its compile is a small part of what it saves (beside it,
    # on a machine of two busy cores, optimal_q1's online run took 326 s)
    # — a long per-member batch too: beside its loop's compile (181 s for the robot's any-rows loop)
    # the 32-member slip_gain sweep took 80 s against 206 s compiling first, but the 64-member sweep of
    # benchmarks/run.py (its diverging members stepped to 1e6 in tiny steps) had not ended 10 min in,
    # against 191 s compiling first: eagerly, a batch is as slow as its stiffest member
    small = work < STEP_LOOP_AFTER and y.shape[1] < STEP_LOOP_STATE
    beside = background and mode == "auto" and build and fields is None and small

    def start_beside(unroll: bool, upgrade: bool = False) -> bool:
        """Compile the loop in a detached child (see :mod:`.background`) where it is merely
        not cached (not where it failed before: told by the foreground try); with ``upgrade``,
        the stage body followed by the whole step for later runs."""
        if compiled(unroll, False) is not None or LAST_REASON[0] != "not cached":
            return False
        what = f"{tab.name}, {'whole-step' if unroll else 'stage'} body"
        try:
            cache_dir().mkdir(parents=True, exist_ok=True)
            then = (lambda: compiled(True, True)) if upgrade and not unroll else None
            pend = bg.PendingLoop(lambda: compiled(unroll, True), lambda: compiled(unroll, False), budget, what,
                                  lock=cache_dir() / bg.BESIDE_LOCK, then=then)
        except bg.Busy as exc:  # compiled first, as without a compile beside (a long run stepped
            _log.log(NOTICE, "%s: this run compiles its own loop first", exc)  # eagerly costs more)
            return False
        except OSError as exc:  # no cache folder to lock in: the foreground try tells why
            _log.debug("no compile beside the run: %s", exc)
            return False
        _log.log(NOTICE, "compiling the stepping loop of this problem beside the run (%s; at most %.0f s, cached "
                 "in %s): stepping eagerly until it is ready%s", what, budget, cache_dir(),
                 "; then the whole-step body for the runs after this one, at the lowest priority" if then else "")
        solver.__dict__.setdefault("_pending", {})[mkey] = (f, pend, asked)
        return True
    if body == "auto":
        whole = compiled(True, False)
        missing = whole is None and LAST_REASON[0] == "not cached"
        found = whole or compiled(False, False)  # whichever is cached, the whole step first
        step = work >= STEP_LOOP_AFTER or y.shape[1] >= STEP_LOOP_STATE
        out = found
        if found is not None and missing and background and mode == "auto" and fields is None and _upgrades(work):
            # the stage body alone is cached (a first run's, before its whole step was compiled
            # after it): the whole step for the runs after this one, as a first run would
            try:
                if bg.compile_alone(lambda: compiled(True, True), budget, cache_dir()):
                    _log.log(NOTICE, "compiling the whole-step body of this problem for the runs after this one, at the "
                             "lowest priority (cached in %s)", cache_dir())
            except OSError as exc:
                _log.debug("no whole-step compile for later runs: %s", exc)
        if out is None and beside and start_beside(step, _upgrades(work)):
            return None
        if out is None and build:
            out = step and compiled(True, True) or None
            if out is None:
                reason = LAST_REASON[0] if step else None
                out = compiled(False, True)
    else:
        if beside and start_beside(body == "step"):
            return None
        out = compiled(body == "step", build)
    if out is None:
        reason = LAST_REASON[0] if build else (
            "solver.compile is cached and no compiled loop of this structure is cached" if mode == "cached" else
            f"solver.compile is auto and this run is short ({work:g} member-seconds < {AUTO_COMPILE_AFTER:g}) "
            "with no compiled loop cached")
    if out is not None or build:
        memory[mkey] = (f, out, reason, asked)
    else:  # not remembered (a longer run of this solver may compile), but reported
        solver.__dict__.setdefault("_loop_reasons", {})[mkey] = (f, reason)
    return out


def changeover(solver, f: RHS, members: bool = False) -> CompiledLoop | None:
    """The loop compiling beside the run (:func:`loop_for`'s ``background``) once it is ready:
    loaded, remembered as the solver's loop (its :func:`loop_report` says when the run changed
    over), and no longer pending; None while it compiles, where none is pending, or where it
    failed (then the run steps eagerly to its end, and the report says why).

    Args:
        solver: the solver.
        f: the right-hand side.
        members: the per-member batch's loop (True) or the batch of one's.
    """
    pending = solver.__dict__.get("_pending", {})
    mkey = (id(f), bool(members))
    got = pending.get(mkey)
    if got is None or got[0] is not f or not got[1].ready():
        return None
    del pending[mkey]
    _, pend, asked = got
    out = pend.load()
    memory = solver.__dict__.setdefault("_loops", {})
    if out is None:
        note = LAST_REASON[0] or "it did not compile"
        memory[mkey] = (f, None, f"compiling beside the run failed ({note})", asked)
        return None
    out.beside = pend.seconds  # compiled beside the run in this many seconds
    memory[mkey] = (f, out, None, asked)
    _log.log(NOTICE, "compiled beside the run in %.0f s: stepping through it from here on", pend.seconds)
    return out


def compiling_beside(solver, f: RHS, members: bool = False):
    """The :class:`~mwmr_torch.solvers.compiled.background.PendingLoop` compiling ``f``'s loop beside the
    run, or None.

    Args:
        solver: the solver.
        f: the right-hand side.
        members: the per-member batch's (True) or the batch of one's.
    """
    got = solver.__dict__.get("_pending", {}).get((id(f), bool(members)))
    return got[1] if got is not None and got[0] is f else None


def loop_report(solver, f: RHS, members: bool | None = None) -> dict:
    """How :func:`loop_for` last stepped ``f``: ``{"loop": "compiled" | "eager",
    "loop_reason": why eager (None when compiled), "loop_body": "step" | "stage" | None}``
    and, compiled, ``"loop_compile_seconds"`` (the compile this process made; 0 when loaded),
    ``"loop_waited_seconds"`` (the wait for another process compiling the same structure; 0
    where there was none), ``"loop_structure"`` (the package's name in the cache: method, kind
    and structure key), ``"loop_program"`` (its exported program's key, None for a package
    older than the program cache) and ``"loop_program_reused"`` (whether this process's compile
    took the kept package of that program instead of compiling it)
    (``eager`` with "no compiled loop was asked for" where it was never asked).

    Args:
        solver: the solver.
        f: the right-hand side.
        members: the per-member batch's entry (True), the batch of one's (False), or
            whichever was asked (None, the per-member one first).
    """
    memory = solver.__dict__.get("_loops", {})
    keys = [(id(f), True), (id(f), False)] if members is None else [(id(f), bool(members))]
    pend = next(filter(None, (compiling_beside(solver, f, k[1]) for k in keys)), None)
    if pend is not None:
        return {"loop": "eager", "loop_body": None, "loop_reason": (
            f"compiling beside the run ({pend.describe}), not ready when it ended: it goes on by itself for at most "
            f"{pend.budget:.0f} s and the next run finds it cached")}
    got = next((memory[k] for k in keys if k in memory), None)
    if got is None:
        reasons = solver.__dict__.get("_loop_reasons", {})
        got = next(((reasons[k][0], None, reasons[k][1]) for k in keys if k in reasons), None)
    if got is None or got[0] is not f:
        return {"loop": "eager", "loop_reason": "no compiled loop was asked for", "loop_body": None}
    out = got[1]
    if out is None:
        return {"loop": "eager", "loop_reason": got[2], "loop_body": None}
    return {"loop": "compiled", "loop_reason": None, "loop_body": "step" if out.loop.unroll else "stage",
            "loop_compile_seconds": out.seconds if out.compiled_now else 0.0,
            "loop_waited_seconds": round(getattr(out, "waited", 0.0), 3),
            "loop_structure": out.path.stem if out.path is not None else None,
            **_program(out),
            **({"loop_changeover_t": out.changeover_t, "loop_compiled_beside_seconds": out.beside}
               if getattr(out, "beside", None) is not None else {})}


def _program(out) -> dict:
    """The report's ``loop_program`` and ``loop_program_reused`` of the compiled loop ``out``."""
    got = program_of(out.path) if out.path is not None else None
    return {"loop_program": got[0] if got else None,
            "loop_program_reused": bool(got and got[1] and out.compiled_now)}
