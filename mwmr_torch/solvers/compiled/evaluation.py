"""The samples' compiled evaluation: ``f.evaluate(t, y)`` with every intermediate in one package
call (:class:`CompiledEvaluation`), for samples taken where the right-hand side changes between
them (redrawn extrapolation points, trained hidden layers); :func:`evaluation_for` loads or
compiles it beside the run's loop.
"""
from __future__ import annotations

import dataclasses
import logging

import torch
from torch import nn

from ..base import COMPILE_BUDGET, RHS
from .build import NOTICE, compile_within, evaluation_failed, evaluation_job
from .cache import standing_failure
from .runtime import CompiledLoop, Package

_log = logging.getLogger(__name__)


class CompiledEvaluation:
    """A compiled :class:`EvaluationProgram`: one evaluation with every intermediate (a
    sample's quantities, and the derivative to start stepping from) in one package call.

    Args:
        run: the loaded package.
        loop: the compiled loop of the same right-hand side (whose tensors it reads the same way).
        kind: the dataclass ``f.evaluate`` returns.
        fields: the fields the package returns (the others are None).
    """

    def __init__(self, run, loop: CompiledLoop, kind, fields: tuple):
        self.run, self.loop, self.kind, self.fields = run, loop, kind, tuple(fields)
        self._absent = {fl.name: None for fl in dataclasses.fields(kind) if fl.name not in self.fields}

    def __call__(self, f: nn.Module, t, y: torch.Tensor):
        """``f.evaluate(t, y)`` through the package.

        Args:
            f: the right-hand side.
            t: time (a float or a 0-d/(1, 1) tensor).
            y: ``(1, D)``.
        """
        values = tuple(d[key] for d, key in self.loop._refs(f))
        t = torch.as_tensor(t, dtype=y.dtype, device=y.device).reshape(1, 1)
        out = self.run(values, t, y)
        return self.kind(**dict(zip(self.fields, out)), **self._absent)


def evaluation_for(solver, f: RHS, y: torch.Tensor, build: bool = True) -> CompiledEvaluation | None:
    """The compiled ``f.evaluate`` of a batch of one stepped through a compiled loop (for
    samples taken where the right-hand side changes between them: redrawn extrapolation
    points, trained hidden layers), loaded or compiled within ``solver.compile_budget``; None
    where the loop is not compiled, ``f`` has no ``evaluate``, or compiling fails (warned once;
    a ``.failed`` note beside the package keeps later runs from trying again). The loop's own
    compile builds it alongside where the run said it would need it (:func:`loop_for`'s
    ``evaluation``). Kept in the solver's memory like the loop.

    Args:
        solver: the solver whose loop :func:`loop_for` chose.
        f: the right-hand side.
        y: the state ``(1, D)``.
        build: compile it when it is not cached (False: memory and cache only).
    """
    memory = solver.__dict__.setdefault("_loops", {})
    key = ("evaluate", id(f))
    if key in memory and memory[key][0] is f:
        return memory[key][1]
    got = memory.get((id(f), False))
    if got is None or got[0] is not f or got[1] is None or y.shape[0] != 1 or got[1].loop.evaluates:
        return None  # (a loop that evaluates its calls' starts hands the samples their quantities itself)
    loop = got[1]
    job = evaluation_job(f, loop.loop.names, y, loop.path)
    if job is None:
        memory[key] = (f, None)
        return None
    path, kind, fields, make = job
    build = build and getattr(solver, "compile", None) != "cached"  # cached: what the cache holds, nothing more
    budget = float(getattr(solver, "compile_budget", COMPILE_BUDGET))
    if standing_failure(path, budget) is not None:
        memory[key] = (f, None)  # told when it failed (this or an earlier run): not again per sample
        return None
    if not path.exists():
        if not build:
            return None
        _log.log(NOTICE, "compiling this problem's evaluation for its samples (once per structure)")
        why, transient = compile_within(make, budget)
        if why is not None:
            evaluation_failed(path, why, transient)
            memory[key] = (f, None)
            return None
    try:
        out = CompiledEvaluation(Package(path), loop, kind, fields)
    except Exception:  # noqa: BLE001 - a damaged package: eager (compiled again next run)
        path.unlink(missing_ok=True)
        out = None
    memory[key] = (f, out)
    return out
