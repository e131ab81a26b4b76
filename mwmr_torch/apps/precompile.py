"""Compiling the structures of many runs beside them, one after another, for the runs after them.

A bench is many short runs of as many structures (every problem × basis a structure of its own):
compiling each cell's loop first (20–40 s) costs more than stepping the cell eagerly (3–25 s),
and compiling each beside its cell would start a compile per cell on a machine of two cores. So
a bench whose cells say ``solver.compile: auto`` runs them with ``cached`` (a cached loop where
there is one, else eagerly; never a compile) and hands the structures to :func:`compile_beside`:
one detached process, at the lowest priority, compiles each structure in turn — by running its
first config for two logging intervals with ``solver.compile: true``, the very path a cell takes,
so the cell finds the packages it looks for. It goes on after the bench has ended, within the sum
of the structures' compile budgets, and the benches after it step those cells compiled.
"""
from __future__ import annotations

import copy
import logging
import os

from ..engine.problem import batch_key
from ..solvers.base import COMPILE_BUDGET

_log = logging.getLogger(__name__)

#: the lock file (in the loop cache) of the one such process on a machine
QUEUE_LOCK = "queue.lock"


def structures(cfgs: list[dict]) -> list[dict]:
    """One config per structure (the first of each batch key), in the order given.

    Args:
        cfgs: the runs' configs.
    """
    seen, out = set(), []
    for cfg in cfgs:
        key = batch_key(cfg)
        if key not in seen:
            seen.add(key)
            out.append(cfg)
    return out


def short_run(cfg: dict) -> dict:
    """``cfg`` as the run that compiles its structure: two logging intervals (or the whole run
    where shorter), ``solver.compile: true``, no checkpoints.

    Args:
        cfg: a run's config.
    """
    out = copy.deepcopy(cfg)
    out["duration"] = min(float(cfg["duration"]), 2.0 * float(cfg["logging"]["every"]))
    out["solver"]["compile"] = True
    return out


def compile_each(cfgs: list[dict], scoring: bool = False) -> int:
    """Compile (or find cached) each config's stepping loop and samples' evaluation, one after
    another, by a short run of each (:func:`short_run`), and with ``scoring`` the loop of its
    scoring rollouts (:func:`~mwmr_torch.apps.evaluate.compile_scoring`: a bench cell rolls its
    start and learned actors out, ~1 s a cell eagerly); a config whose run fails is passed over
    (its own run says why). The structures compiled or found.

    Args:
        cfgs: one config per structure.
        scoring: also the scoring rollouts' loops.
    """
    import torch

    from . import batch
    from .evaluate import compile_scoring

    done = 0
    for cfg in cfgs:
        short = short_run(cfg)
        try:
            with torch.no_grad():
                problem, _, _, stats, _, _ = batch.simulate([short])
                if scoring:  # the run's problem: its actor's W0 is the start the rollouts take
                    compile_scoring(problem, short["duration"])
        except Exception as exc:  # noqa: BLE001 - the cell's own run reports its error
            _log.debug("no compile for %s: %s", cfg.get("name"), exc)
            continue
        done += stats.get("loop") == "compiled"
    return done


def compile_beside(cfgs: list[dict], log=print, scoring: bool = False) -> bool:
    """Start one detached process (lowest priority, a session of its own, output nowhere) that
    compiles the structures of ``cfgs`` in turn (:func:`compile_each`) into the loop cache, for
    the runs after these; it ends when the last is compiled, or after the sum of their
    ``solver.compile_budget`` seconds. None is started where another holds the machine's
    :data:`QUEUE_LOCK`, where there is nothing to compile, or with ``MWMR_TORCH_UPGRADE=0``
    (as the whole-step compiles for later runs). Whether it started.

    Args:
        cfgs: the runs' configs (one per structure is compiled).
        log: where its one line goes.
        scoring: their scoring rollouts' loops too (:func:`compile_each`).
    """
    from ..solvers.compiled import background
    from ..solvers.compiled.cache import cache_dir

    todo = structures(cfgs)
    if not todo or os.environ.get("MWMR_TORCH_UPGRADE", "1") == "0":
        return False
    budget = sum(float(c["solver"].get("compile_budget", COMPILE_BUDGET)) for c in todo)
    try:
        cache_dir().mkdir(parents=True, exist_ok=True)
        started = background.compile_alone(lambda: compile_each(todo, scoring), budget * (2 if scoring else 1), cache_dir(),
                                           QUEUE_LOCK)
    except OSError as exc:  # no cache folder to lock in: the cells step eagerly, as they would
        _log.debug("no compile beside: %s", exc)
        return False
    if started:
        log(f"compiling the {len(todo)} structure(s) beside, one after another at the lowest priority, for the runs "
            f"after these (cached in {cache_dir()}; cells step through the ones compiled already)")
    return started
