"""The compiled stepping loop: a whole logging interval in one call, no Python per step.

:class:`SteppingLoop` is a ``torch.while_loop`` whose body is one Runge–Kutta stage (the
right-hand side appears once in the graph: the cheaper compile) or, unrolled, one whole trial
step (the right-hand side once per stage: about twice the compile, 1.6–2× faster, since no stack
of stages is carried and copied from iteration to iteration; ``solver.loop`` picks, see
:func:`loop_for`). After a step's last stage it accepts or rejects the step with the integral
controller, lands on ``t_end`` exactly and judges the accepted state
(:func:`~mwmr_torch.solvers.base.judge`). It returns when a row lands on ``t_end``, its step
underflows or its state diverges, with one flag per row: the caller reads the flags and the
counters once per call, so no host synchronisation happens per step (on a GPU too).

The loop is exported (``torch.export``) and compiled ahead of time by AOTInductor into a
package (a shared library) that is cached on disk, keyed by the problem's *structure*
(:func:`structure_key`): the classes and the non-tensor settings of every module of the
right-hand side, the names, shapes and dtypes of its tensors, the method and its step-size
controller, the versions of torch and of this package. Tensor *values* (weights, slips,
gains, extrapolation points) and the tolerances are inputs of the package, so one compiled
loop serves every slip, gain, tolerance and seed of a structure, and loading it costs
milliseconds. The cache lives in
``$MWMR_TORCH_CACHE`` (default ``~/.cache/mwmr_torch``), under ``loops/``; deleting it is safe.
"""
from __future__ import annotations

import dataclasses
import hashlib
import inspect
import logging
import math
import os
import re
import sys
import time
import warnings
from pathlib import Path

import torch
from torch import nn
from torch._higher_order_ops.while_loop import while_loop_op
from torch.func import functional_call

from .base import COMPILE_BUDGET, RHS, SolverState, judge
from .controller import TENSORS
from .dense import DenseStep
from .tableau import Tableau

_log = logging.getLogger(__name__)

#: flags of a row, as :func:`~mwmr_torch.solvers.per_member.controlled_attempt` writes them
LANDED, UNDERFLOW, NON_FINITE, BLOWUP = 1, 2, 3, 4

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

#: compiling notices: shown by the CLI even with ``--no-progress`` (between INFO and WARNING)
NOTICE = 25


def cache_root() -> Path:
    """The project's cache: ``$MWMR_TORCH_CACHE`` (default ``~/.cache/mwmr_torch``); no arguments."""
    return Path(os.environ.get("MWMR_TORCH_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "mwmr_torch"))


def cache_dir() -> Path:
    """Where compiled loops are kept: ``$MWMR_TORCH_CACHE/loops`` (default
    ``~/.cache/mwmr_torch/loops``); no arguments."""
    return cache_root() / "loops"


def rhs_tensors(f: nn.Module) -> tuple[list[str], tuple[torch.Tensor, ...]]:
    """The right-hand side's buffers and parameters (tied ones once), by qualified name: the
    inputs through which the compiled loop sees their current values.

    Args:
        f: the right-hand side module.
    """
    named = list(f.named_buffers()) + list(f.named_parameters())
    return [n for n, _ in named], tuple(v.detach() for _, v in named)


def dynamic_sizes(f: nn.Module) -> dict[str, dict[int, str]]:
    """The sizes of the right-hand side's tensors that are inputs of a compiled loop rather
    than its structure (the number of extrapolation points): ``{qualified name: {dim:
    label}}``, from each module's ``dynamic_sizes`` class attribute (``{buffer: {dim:
    label}}``; one label, one size). A size below 2 stays structure (the exporter takes 0 and
    1 as constants).

    Args:
        f: the right-hand side module.
    """
    out = {}
    for prefix, m in f.named_modules():
        for name, dims in getattr(type(m), "dynamic_sizes", {}).items():
            v = m._buffers.get(name, m._parameters.get(name))
            if torch.is_tensor(v):
                kept = {d: label for d, label in dims.items() if d < v.dim() and v.shape[d] >= 2}
                if kept:
                    out[f"{prefix}.{name}" if prefix else name] = kept
    return out


class SteppingLoop(nn.Module):
    """Step ``y`` towards ``t_end`` until a row lands, underflows or diverges (see the module).

    Args:
        f: the right-hand side, an ``nn.Module`` evaluated through ``functional_call`` with
            its tensors as inputs.
        tableau: the method.
        names: the qualified names of those tensors (:func:`rhs_tensors`).
        lead: columns that the blow-up bound applies to (:func:`~mwmr_torch.solvers.base.judge`).
        controller: the :class:`~mwmr_torch.solvers.controller.IntegralController`, or None
            for a fixed-step method (its step stays the wished one).
        max_iterations: right-hand sides evaluated per call at most (the caller calls again).
        unroll: a whole step per iteration (the right-hand side traced once per stage: about
            twice the compile time, 1.6–2× faster runs, no stage stack carried between
            iterations) instead of one stage per iteration.
        dense: samples from dense output (a method with one, ``tableau.dense``): a row stops
            once an accepted step reaches its ``t_cross`` (it lands on ``t_end`` only), and
            the loop also returns each row's last accepted step (:meth:`last_steps`: its start,
            size, state and stages) to interpolate in (:class:`~mwmr_torch.solvers.dense.DenseStep`).
        evaluates: ``(kind, fields)`` (:func:`evaluation_fields`): the dataclass
            ``f.evaluate(t, y)`` returns and its fields (``dy`` among them) to evaluate at
            the start of every call, the whole step of a first-same-as-last method only: its
            ``dy`` is the first stage, the others are returned after the loop's outputs (a
            sample's quantities where every sample changes the right-hand side, as redrawn
            points do: the sample and the derivative to go on from in the loop's own call).
            None: f(t, y) comes in as ``K[0]``.
    """

    def __init__(self, f: nn.Module, tableau: Tableau, names: list[str], lead: int, controller=None,
                 max_iterations: int = 1_000_000, unroll: bool = False, dense: bool = False,
                 evaluates: tuple[type, tuple] | None = None):
        super().__init__()
        self._f = [f]  # not a submodule: its tensors come in as inputs
        self.tableau, self.names, self.lead = tableau, list(names), int(lead)
        self.controller, self.max_iterations, self.unroll = controller, int(max_iterations), bool(unroll)
        if dense and tableau.dense is None:
            raise ValueError(f"{tableau.name} has no dense output")
        self.dense = bool(dense)
        self.kind, self.evaluates = (evaluates[0], tuple(evaluates[1])) if evaluates else (None, None)
        if self.evaluates is not None and not (self.unroll and tableau.fsal and not self.dense and "dy" in self.evaluates):
            raise ValueError("evaluates: the whole step of a first-same-as-last method without dense output, "
                             "and the fields must hold dy")
        self._evaluate = [EvaluationProgram(f, names, self.evaluates)] if self.evaluates else []
        self._absent = {fl.name: None for fl in dataclasses.fields(self.kind) if fl.name not in self.returned} \
            if self.evaluates else {}

    def evaluation(self, values) -> object:
        """The :attr:`returned` fields of a call as the dataclass ``f.evaluate`` returns (the
        others None).

        Args:
            values: the call's last outputs, in the order of :attr:`returned`.
        """
        return self.kind(**dict(zip(self.returned, values)), **self._absent)

    @property
    def returned(self) -> tuple:
        """The fields of ``f.evaluate`` a call returns after the loop's outputs (``evaluates``
        but ``dy``); empty without ``evaluates``."""
        return tuple(k for k in self.evaluates if k != "dy") if self.evaluates else ()

    @property
    def restarts(self) -> bool:
        """Whether a call may start without f(t, y) (``s0`` = 0, after a sample changed the
        right-hand side): the stage body evaluates it as its first stage, and a method that is
        not first-same-as-last always does, and so does a loop that :attr:`evaluates` at every
        call's start; the whole step otherwise takes it as given (evaluating it only when
        missing would add it to every iteration's graph, or a ``torch.cond``, which
        AOTInductor refused here: "might be aliasing the input")."""
        return self.evaluates is not None or not (self.unroll and self.tableau.fsal)

    @property
    def stack(self) -> int:
        """Stages kept between iterations: all of them stage by stage, the first (FSAL) unrolled."""
        return 1 if self.unroll else self.tableau.stages

    def forward(self, tensors: tuple, t, h, y, K, s0, rej, counts, t_end, settings, *dense):
        """Run the loop.

        Args:
            tensors: the right-hand side's tensors, in the order of ``names``.
            t: row times ``(n, 1)``.
            h: row steps to try ``(n, 1)``.
            y: row states ``(n, D)``.
            K: the stages ``(S, n, D)`` (``(1, n, D)`` unrolled: :attr:`stack`); ``K[0]`` is
                f(t, y) for a first-same-as-last method.
            s0: the stage to start from, 0-d int64 (1 with ``K[0]`` given, else 0).
            rej: whether each row's last trial was rejected ``(n, 1)`` bool.
            counts: accepted and rejected steps per row ``(n, 2)`` int64 (added to).
            t_end: the time each row lands on ``(n, 1)``.
            settings: ``(rtol, atol, min_step, blowup)`` ``(4,)`` (inputs, so that one compiled
                loop serves every tolerance; the first three unused by fixed-step methods).
            *dense: with :attr:`dense`, ``t_cross (n, 1)``, the time at which each row stops
                once reached, then the last accepted step so far (:meth:`no_step` to start):
                ``(t0 (n, 1), h0 (n, 1), y0 (n, D))``, and unrolled its stages ``(S, n, D)`` too.

        Returns:
            ``(t, h, y, K, stage, rej, counts, flags (n,), iterations)``: the same quantities
            after the loop (with :attr:`evaluates`, ``K`` in is not read), the row flags (:data:`LANDED`, with :attr:`dense` also a row
            past its ``t_cross``; :data:`UNDERFLOW`, :data:`NON_FINITE`, :data:`BLOWUP`; 0
            still going) and the right-hand sides evaluated; with :attr:`dense` followed by
            the last accepted step of each row, as it came in (:meth:`last_steps` reads them:
            stage by stage, a row that stops past ``t_cross`` keeps that step's stages in ``K``);
            with :attr:`evaluates`, followed by the :attr:`returned` fields at the call's start
            (the iterations count that evaluation).
        """
        f, tab, names = self._f[0], self.tableau, self.names
        A, b, c, e = tab.tensors(y.dtype, y.device)
        S, adaptive = tab.stages, tab.e is not None
        stage_ids = torch.arange(S, device=y.device)
        first = 1 if tab.fsal else 0
        t_cross, carried = (dense[0], tuple(dense[1:])) if self.dense else (t_end, ())

        def cond(t, h, y, K, s, rej, counts, flags, it, *rest):
            return (flags == 0).all() & (it < self.max_iterations)

        def finish(t, h, hs, land, y, y_new, err, rej, counts, last, settings):
            """A trial's end where ``last`` (the step's last stage): accept or reject on the
            scaled RMS of ``err`` (y₅ − y₄, as Dopri5.member_norms; None: a fixed step), land
            on t_end, judge; returns (ok, t, h to try next, y, counts, flags)."""
            rtol, atol, min_step, blowup = settings.unbind()
            if adaptive:
                err = (err / (atol + rtol * torch.maximum(y.abs(), y_new.abs()))).pow(2).mean(-1).sqrt()
                err = torch.where(torch.isfinite(err), err, torch.full_like(err, math.inf)).unsqueeze(-1)
                ok = (err <= 1) & last
                h_next = torch.where(last, self.controller.propose(err, hs, h, rej, TENSORS), h)
            else:
                ok = last & torch.ones_like(land)
                h_next = h.clone()  # an output may not be an input: a fixed step is carried as a copy
            t_new = torch.where(ok, torch.where(land, t_end, t + hs), t)
            counts = counts + torch.cat((ok, ~ok & last), -1).long()
            y_new = torch.where(ok, y_new, y)
            # as the eager step: a diverged accepted state first, then landing (the sample is
            # taken before a too-small next step is refused, at the next call)
            code = judge(y_new, self.lead, blowup)
            flags = torch.where(h_next[:, 0] < min_step, UNDERFLOW, 0) if adaptive else torch.zeros_like(code)
            flags = torch.where(code > 0, code + 2, torch.where(t_new[:, 0] >= t_cross[:, 0], LANDED, flags))
            return ok, t_new, h_next, y_new, counts, flags

        def keep_step(ok, t, hs, y, step, Q=None):
            """The row's last accepted step (the old one where no step was accepted)."""
            got = (torch.where(ok, t, step[0]), torch.where(ok, hs, step[1]), torch.where(ok, y, step[2]))
            return got if Q is None else (*got, torch.where(ok.unsqueeze(0), Q, step[3]))

        def split(extra):
            """The body's own inputs: the carried step (dense), the tensors, the settings (inputs
            of the body itself, since a view of an outer tensor would alias)."""
            n = len(carried)
            step, rest = (extra[:n], extra[n:])
            return rest[:-1], rest[-1], step

        def body(t, h, y, K, s, rej, counts, flags, it, *extra):
            tens, settings, step = split(extra)
            left = t_end - t
            land = left <= h * (1 + 1e-9)
            hs = torch.where(land, left, h)
            sel = (stage_ids == s).to(y.dtype)
            yi = y + hs * torch.einsum("j,jnd->nd", sel @ A, K)
            k = functional_call(f, dict(zip(names, tens)), (t + (sel @ c) * hs, yi))
            K = torch.where((stage_ids == s).view(S, 1, 1), k.unsqueeze(0), K)
            last = s == S - 1
            y_new = yi if tab.fsal else y + hs * torch.einsum("j,jnd->nd", b, K)
            err = hs * torch.einsum("j,jnd->nd", e, K) if adaptive else None
            ok, t_new, h_next, y_new, counts, flags = finish(t, h, hs, land, y, y_new, err, rej, counts, last, settings)
            # a finished step: its first stage is the last one's f (FSAL, accepted) or the
            # old one (rejected); the scratch stages are cleared so that a non-finite stage
            # of a rejected step cannot leak into the next one through a zero coefficient.
            # Dense: a row stopping past t_cross keeps its step's stages (its interpolant; the
            # caller starts the next call afresh), so no Q is formed at every stage
            keep0 = torch.where(ok.unsqueeze(0), K[S - 1:S], K[0:1]) if tab.fsal else K[0:1]
            clear = last & (flags != LANDED).view(1, -1, 1) if self.dense else last
            K = torch.where(clear, torch.cat((keep0, torch.zeros_like(K[1:])), 0), K)
            if self.dense:
                step = keep_step(ok, t, hs, y, step)
            rej = torch.where(last, ~ok, rej)
            s = torch.where(last, first, s + 1)
            return (t_new, h_next, y_new, K, s, rej, counts, flags, it + 1, *step)

        def whole_step(t, h, y, K, s, rej, counts, flags, it, *extra):
            # one trial step per iteration, as Dopri5.attempt writes it (its sums in its order)
            tens, settings, step = split(extra)
            params = dict(zip(names, tens))
            left = t_end - t
            land = left <= h * (1 + 1e-9)
            hs = torch.where(land, left, h)
            ks = [K[0]] if tab.fsal else []
            for i in range(len(ks), S):
                yi = y + hs * sum(a * k for a, k in zip(tab.a[i], ks) if a) if i else y
                ks.append(functional_call(f, params, (t + tab.c[i] * hs, yi)))
            y_new = yi if tab.fsal else y + hs * sum(b_ * k for b_, k in zip(tab.b, ks) if b_)
            err = hs * sum(e_ * k for e_, k in zip(tab.e, ks) if e_) if adaptive else None
            last = torch.ones((), dtype=torch.bool, device=y.device)  # every iteration ends a trial
            ok, t_new, h_next, y_new, counts, flags = finish(t, h, hs, land, y, y_new, err, rej, counts, last, settings)
            if self.dense:
                step = keep_step(ok, t, hs, y, step, torch.stack(ks))
            K = torch.where(ok.unsqueeze(0), ks[-1].unsqueeze(0), K) if tab.fsal else K.clone()
            return (t_new, h_next, y_new, K, s.clone(), ~ok, counts, flags, it + (S - first), *step)

        flags = torch.zeros(t.shape[0], dtype=torch.long, device=y.device)
        it = torch.zeros((), dtype=torch.long, device=y.device)
        fields = ()
        if self.evaluates is not None:  # (t, y)'s evaluation: the first stage, and a sample's quantities
            got = dict(zip(self.evaluates, self._evaluate[0](tensors, t, y)))
            K, it = got["dy"].unsqueeze(0), it + 1
            fields = tuple(got[k] for k in self.returned)
        out = while_loop_op(cond, whole_step if self.unroll else body,
                            (t, h, y, K, s0, rej, counts, flags, it, *carried), (*tensors, settings))
        return (*out, *fields)

    def no_step(self, y: torch.Tensor) -> tuple:
        """The carried last step of a dense loop before any step (zeros), for rows like ``y``.

        Args:
            y: the rows' states ``(n, D)``.
        """
        col = torch.zeros(y.shape[0], 1, dtype=y.dtype, device=y.device)
        got = (col, col.clone(), torch.zeros_like(y))
        return (*got, y.new_zeros(self.tableau.stages, *y.shape)) if self.unroll else got

    def last_steps(self, K: torch.Tensor, step: tuple, flags: torch.Tensor | None) -> tuple[tuple, torch.Tensor]:
        """What a dense loop's call handed back: each row's last accepted step as
        ``(t0, h0, y0, stages)`` (for :class:`~mwmr_torch.solvers.dense.DenseStep`; meaningful
        for the rows that flagged :data:`LANDED`) and each row's f(t, y) to go on from.

        Args:
            K: the call's stage output.
            step: its carried last step.
            flags: its row flags ``(n,)``, or None where every row flagged :data:`LANDED`.
        """
        if self.unroll:
            return tuple(step), K[0]
        if flags is None:
            return (*step, K), K[-1]
        return (*step, K), torch.where((flags == LANDED).view(-1, 1), K[-1], K[0])


def structure_parts(f: nn.Module, loop: SteppingLoop, y: torch.Tensor, members: tuple | None = None) -> dict:
    """Everything the compiled loop bakes in, part by part (``{what: hash}``): the loop (the
    method, its body, the state's width, dtype and device, the row count), the step-size
    controller, each module of the right-hand side (its class and non-tensor attributes, and
    the values of tensors held outside buffers), each tensor's name, shape and dtype (its
    :func:`dynamic_sizes` as labels), the source files of the modules' classes, torch's and
    this package's versions and sources (not the tolerances, the gains, the weights or the
    number of extrapolation points: they are inputs).

    Args:
        f: the right-hand side module.
        loop: the :class:`SteppingLoop`.
        y: the state ``(B, D)``.
        members: the per-member tensors' names of a loop compiled for any row count (then
            the row count is not part of the key); None for a fixed row count.
    """
    from .._version import __version__

    parts = {}

    def add(what, *values):
        parts[what] = hashlib.sha256(repr(values).encode()).hexdigest()[:16]

    rows = "any" if members is not None else y.shape[0]
    members = tuple(members or ())
    add("versions of torch, mwmr_torch and Python", torch.__version__, __version__, sys.version_info[:2])
    add("the loop (method, body, state width, dtype, device, rows)", loop.tableau, loop.lead, loop.max_iterations,
        loop.unroll, loop.dense, loop.evaluates, rows, members, y.shape[1], str(y.dtype), str(y.device))
    if loop.controller is not None:
        add("the step-size controller", sorted((k, v) for k, v in vars(loop.controller).items() if not k.startswith("_")))
    package = Path(__file__).resolve().parent.parent
    files = set()
    for name, m in f.named_modules():
        files.add(_source_of(type(m)))
        attrs = []
        for k, v in sorted(vars(m).items()):
            if k.startswith("_") or k == "training":
                continue
            if torch.is_tensor(v):
                attrs.append((k, tuple(v.shape), str(v.dtype), hashlib.sha256(v.detach().cpu().numpy().tobytes()).hexdigest()))
            else:
                attrs.append((k, repr(v)))
        add(f"module {name or '(root)'} ({type(m).__qualname__})", type(m).__module__, type(m).__qualname__, attrs)
    sizes = dynamic_sizes(f)
    for n, v in list(f.named_buffers()) + list(f.named_parameters()):
        shape = ("rows", *v.shape[1:]) if n in members else tuple(v.shape)
        shape = tuple(sizes.get(n, {}).get(d, s_) for d, s_ in enumerate(shape))  # (an input size: a label)
        add(f"tensor {n}", shape, str(v.dtype))
    h = hashlib.sha256()
    for src in sorted(package.rglob("*.py")):
        h.update(src.read_bytes())
    parts["mwmr_torch's sources"] = h.hexdigest()[:16]
    for p in sorted(files - {None}):
        if package not in p.parents:
            add(f"source {p.name}", p.read_bytes())
    for cls in sorted({type(m) for m in f.modules()}, key=lambda c: (c.__module__, c.__qualname__)):
        if _source_of(cls) is None:  # a class without a file (a plugin loaded from a path): its source
            add(f"source of {cls.__qualname__}", inspect.getsource(cls))
    return parts


def structure_key(f: nn.Module, loop: SteppingLoop, y: torch.Tensor, members: tuple | None = None) -> str:
    """A hash of :func:`structure_parts`: the compiled loop's name in the cache.

    Args:
        f: the right-hand side module.
        loop: the :class:`SteppingLoop`.
        y: the state ``(B, D)``.
        members: as :func:`structure_parts`.
    """
    return hashlib.sha256(repr(sorted(structure_parts(f, loop, y, members).items())).encode()).hexdigest()[:24]


def what_is_new(parts: dict, folder: Path, prefix: str) -> str | None:
    """What makes a structure new, in one line: the parts in which it differs from the nearest
    structure cached in ``folder`` under ``prefix`` (their manifests, ``*.parts.json``), or
    None where none is cached.

    Args:
        parts: the new structure's :func:`structure_parts`.
        folder: the cache folder.
        prefix: the package names' prefix (method and kind of loop).
    """
    import json

    best = None
    for manifest in folder.glob(f"{prefix}*.parts.json"):
        if not re.fullmatch(r"[0-9a-f]{24}\.parts\.json", manifest.name[len(prefix):]):
            continue  # another kind of loop
        try:
            old = json.loads(manifest.read_text())
        except (OSError, ValueError):
            continue
        changed = sorted(k for k in parts if k in old and old[k] != parts[k])
        added = sorted(k for k in parts if k not in old)
        gone = sorted(k for k in old if k not in parts)
        score = len(changed) + len(added) + len(gone)
        if best is None or score < best[0]:
            best = (score, changed, added, gone)
    if best is None:
        return None
    _, changed, added, gone = best

    def listed(names, what):
        if not names:
            return []
        shown = ", ".join(names[:WHAT_IS_NEW_SHOWN])
        more = f" and {len(names) - WHAT_IS_NEW_SHOWN} more" if len(names) > WHAT_IS_NEW_SHOWN else ""
        return [f"{shown}{more} {what}"]
    said = listed(changed, "changed") + listed(added, "new") + listed(gone, "gone")
    return "; ".join(said) or "nothing (the cached package was removed)"


#: parts of each kind that :func:`what_is_new` names (the rest counted)
WHAT_IS_NEW_SHOWN = 4


def _source_of(cls) -> Path | None:
    """The file that defines a class, or None (defined from a path outside ``sys.modules``,
    interactively, ...)."""
    mod = sys.modules.get(cls.__module__)
    file = getattr(mod, "__file__", None) if mod is not None else None
    return Path(file).resolve() if file else None


class CompiledLoop:
    """A :class:`SteppingLoop` compiled into a cached AOTInductor package.

    Args:
        run: the loaded package (called like :meth:`SteppingLoop.forward`).
        loop: the :class:`SteppingLoop` it was compiled from.
        settings: ``(rtol, atol, min_step)`` of the solver (0 for a fixed-step method).
        path: the package file.
        compiled_now: whether this process compiled it (False: loaded from the cache).
        seconds: the time it took to compile or load.
    """

    def __init__(self, run, loop: SteppingLoop, settings: tuple, path: Path, compiled_now: bool, seconds: float):
        self.run, self.loop, self.settings, self.path = run, loop, tuple(float(v) for v in settings), path
        self.compiled_now, self.seconds = compiled_now, seconds
        #: where it was compiled beside the run (:func:`changeover`): that compile's seconds,
        #: and the time at which the run changed over to it (else None)
        self.beside: float | None = None
        self.changeover_t: float | None = None
        #: with :attr:`SteppingLoop.evaluates`: ``(t, evaluation)``, ``f.evaluate`` at the start
        #: of the last :meth:`advance` (its ``dy`` None: it became the first stage)
        self.started: tuple | None = None
        self._refs_of = (None, [])  # (the right-hand side, where its tensors live): see _refs
        self._consts = (None, None, None)  # ((blowup, dtype, device), stage-0 tensor, settings tensor)

    def _refs(self, f: nn.Module) -> list:
        """Where each of :func:`rhs_tensors`' tensors lives (its module's ``_buffers`` or
        ``_parameters`` dict and key), so that a call reads them without walking the modules."""
        if self._refs_of[0] is not f:
            refs = []
            for name in rhs_tensors(f)[0]:
                owner, _, key = name.rpartition(".")
                m = f.get_submodule(owner) if owner else f
                refs.append((m._buffers if key in m._buffers else m._parameters, key))
            self._refs_of = (f, refs)
        return self._refs_of[1]

    def inputs(self, f: nn.Module, k: torch.Tensor | None, y: torch.Tensor, blowup: float, rows: dict | None = None):
        """What a call takes besides the state: the right-hand side's current tensors (the
        per-member ones replaced by ``rows``, ``{name: (n, ...)}``), the stage stack with
        ``k`` = f(t, y) as its first stage (first-same-as-last methods) and the stage to start
        from, and the settings tensor.

        Args:
            f: the right-hand side.
            k: f(t, y) ``(n, D)``, or None where the loop evaluates it itself (a method that is
                not first-same-as-last, or a loop that :attr:`SteppingLoop.restarts`).
            y: the states ``(n, D)``.
            blowup: the divergence bound.
            rows: the per-member tensors of the rows, or None.
        """
        rows = rows or {}
        # the tensors themselves, not detached copies: the package only reads them (and a
        # detach per tensor per call was half of a call's Python)
        values = tuple(rows[n] if n in rows else d[key] for n, (d, key) in zip(self.loop.names, self._refs(f)))
        tab = self.loop.tableau
        K = torch.zeros(self.loop.stack, *y.shape, dtype=y.dtype, device=y.device)
        given = tab.fsal and k is not None
        if given:
            K[0] = k
        if self._consts[0] != (blowup, y.dtype, y.device):
            s0 = (torch.tensor(0, device=y.device), torch.tensor(1, device=y.device))
            settings = torch.tensor((*self.settings, blowup), dtype=y.dtype, device=y.device)
            self._consts = ((blowup, y.dtype, y.device), s0, settings)
        return (values, K, self._consts[1][int(given)], self._consts[2])

    def advance(self, f: nn.Module, state: SolverState, t_end: float, blowup: float,
                t_cross: float | None = None) -> tuple[SolverState, int]:
        """Step a batch of one from ``state`` until it lands on ``t_end`` (or stops); with a
        dense loop, until a step reaches ``t_cross`` (≤ ``t_end``), keeping that step's
        interpolant in ``state.dense``.

        Args:
            f: the right-hand side (its current tensors are read at every call).
            state: current state (``state.f`` holds f(t, y) for a first-same-as-last method;
                None after a sample changed the right-hand side, where the loop
                :attr:`~SteppingLoop.restarts`).
            t_end: the time to land on.
            blowup: the divergence bound.
            t_cross: the time to reach (a dense loop; None: ``t_end``).

        Returns:
            (the state, the row's flag: :data:`LANDED` (landed, or past ``t_cross``),
            :data:`UNDERFLOW`, :data:`NON_FINITE` or :data:`BLOWUP`).
        """
        y = state.y
        tab = self.loop.tableau
        if tab.e is not None and float(state.dt) < self.settings[2]:  # as the eager step: refused before trying
            return state, UNDERFLOW
        dtype, dev = y.dtype, y.device
        if state.f is None and not self.loop.restarts:  # K[0] would be taken as f(t, y): a wrong step
            raise ValueError("this loop (whole step, first-same-as-last) starts from f(t, y): evaluate state.f first")
        values, K, s, settings = self.inputs(f, None if self.loop.evaluates else state.f, y, blowup)
        t = torch.full((1, 1), state.t, dtype=dtype, device=dev)
        h = torch.full((1, 1), float(state.dt), dtype=dtype, device=dev)
        rej = torch.zeros(1, 1, dtype=torch.bool, device=dev)
        t_end_ = torch.full((1, 1), t_end, dtype=dtype, device=dev)
        step = ()
        if self.loop.dense:
            step = (torch.full((1, 1), t_end if t_cross is None else t_cross, dtype=dtype, device=dev),
                    *self.loop.no_step(y))
        fields, first = self.loop.returned, True
        while True:
            counts = torch.zeros(1, 2, dtype=torch.long, device=dev)
            t, h, y, K, s, rej, counts, flags, it, *got = self.run(values, t, h, y, K, s, rej, counts, t_end_, settings,
                                                                     *step)
            if fields:  # the call's start evaluated: its quantities (a call past the cap starts elsewhere)
                if first:
                    self.started = (state.t, self.loop.evaluation(got[len(got) - len(fields):]))
                got = got[:len(got) - len(fields)]
            first = False
            step = (step[0], *got) if got else ()
            flag, n_it, acc, rejc = torch.cat((flags, it.view(1), counts.view(-1))).tolist()  # one host read a call
            state.stats.nfev += n_it
            state.stats.n_accepted += acc
            state.stats.n_rejected += rejc
            if flag:
                break  # else the iteration cap: go on where it stopped
        if flag == LANDED and (not step or float(t) == float(t_end_)):
            state.t = t_end  # landed: the exact time, as the eager step keeps it
        else:
            state.t = float(t)
        state.y, state.dt = y, float(h)
        state.f = K[0] if tab.fsal else None
        if step and flag == LANDED:
            (t0, h0, y0, stages), state.f = self.loop.last_steps(K, step[1:], None)
            t0, h0 = torch.cat((t0, h0), -1).view(-1).tolist()
            state.dense = DenseStep(t0, h0, y0, stages, tab.dense)
        return state, int(flag)


class Package:
    """A compiled loop's package, called with flat tensors (torch's own loader without the
    ~2.5 s it spends importing the export machinery and probing the CPU on every load).

    Args:
        path: the ``.pt2`` file.
    """

    def __init__(self, path: Path):
        self.loader = torch._C._aoti.AOTIModelPackageLoader(str(path), "model", False, 1, -1)

    def __call__(self, tensors: tuple, *args: torch.Tensor) -> list[torch.Tensor]:
        """The loop's outputs (:meth:`SteppingLoop.forward`).

        Args:
            tensors: the right-hand side's tensors.
            *args: the other inputs, in order.
        """
        return self.loader.boxed_run([*tensors, *args])


class _Evaluate(nn.Module):
    """``f.evaluate(t, y)``'s tensors as a tuple (its fields in order, the absent ones left
    out), ``f`` a submodule so that ``functional_call`` reaches its tensors."""

    def __init__(self, f: nn.Module, fields: tuple):
        super().__init__()
        self.f, self.fields = f, fields

    def forward(self, t, y):
        """The fields of ``self.f.evaluate(t, y)``.

        Args:
            t: ``(1, 1)``.
            y: ``(1, D)``.
        """
        ev = self.f.evaluate(t, y)
        return tuple(getattr(ev, k) for k in self.fields)


class EvaluationProgram(nn.Module):
    """The right-hand side's ``evaluate`` over its tensors (inputs, as in :class:`SteppingLoop`),
    for export.

    Args:
        f: a right-hand side with ``evaluate(t, y)`` returning a dataclass of tensors.
        names: its tensors' qualified names (:func:`rhs_tensors`).
        fields: the fields to return (those that are not None).
    """

    def __init__(self, f: nn.Module, names: list[str], fields: tuple):
        super().__init__()
        self._wrap = [_Evaluate(f, fields)]  # not a submodule: its tensors come in as inputs
        self.names, self.fields = list(names), tuple(fields)

    def forward(self, tensors: tuple, t, y):
        """``f.evaluate``'s fields.

        Args:
            tensors: the right-hand side's tensors, in the order of ``names``.
            t: ``(1, 1)``.
            y: ``(1, D)``.
        """
        return functional_call(self._wrap[0], {f"f.{n}": v for n, v in zip(self.names, tensors)}, (t, y))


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
    job = _evaluation_job(f, loop.loop.names, y, loop.path)
    if job is None:
        memory[key] = (f, None)
        return None
    path, kind, fields, make = job
    budget = float(getattr(solver, "compile_budget", COMPILE_BUDGET))
    if _standing_failure(path, budget) is not None:
        memory[key] = (f, None)  # told when it failed (this or an earlier run): not again per sample
        return None
    if not path.exists():
        if not build:
            return None
        _log.log(NOTICE, "compiling this problem's evaluation for its samples (once per structure)")
        why, transient = _compile_within(make, budget)
        if why is not None:
            _evaluation_failed(path, why, transient)
            memory[key] = (f, None)
            return None
    try:
        out = CompiledEvaluation(Package(path), loop, kind, fields)
    except Exception:  # noqa: BLE001 - a damaged package: eager (compiled again next run)
        path.unlink(missing_ok=True)
        out = None
    memory[key] = (f, out)
    return out


def _evaluation_job(f: RHS, names: list[str], y: torch.Tensor, loop_path: Path):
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
    tensors = _tensors_dynamic(f)
    dynamic = None if tensors is None else (tensors, None, None)
    return path, kind, fields, lambda: _package(program, f, args, path, y, dynamic)


def evaluation_fields(f: RHS, y: torch.Tensor) -> tuple[type, tuple] | None:
    """``(kind, fields)``: the dataclass ``f.evaluate(t, y)`` returns and its fields that hold
    tensors (for a batch of one), or None where ``f`` has no such ``evaluate``.

    Args:
        f: the right-hand side.
        y: the state ``(1, D)``.
    """
    if not hasattr(f, "evaluate") or y.shape[0] != 1:
        return None
    with torch.no_grad():
        ev = f.evaluate(torch.zeros(1, 1, dtype=y.dtype, device=y.device), y)
    if not dataclasses.is_dataclass(ev):
        return None
    return type(ev), tuple(fl.name for fl in dataclasses.fields(ev) if torch.is_tensor(getattr(ev, fl.name)))


def _evaluation_failed(path: Path, why: str, transient: bool) -> None:
    """Warn that the samples' evaluation did not compile; keep a ``.failed`` note unless the
    cause may pass (a full disk)."""
    warnings.warn(f"compiling the samples' evaluation failed ({why}); evaluating them eagerly",
                  RuntimeWarning, stacklevel=3)
    _note_failure(path, why, transient)


def member_step(compiled: CompiledLoop, f: nn.Module, blowup: float):
    """A drop-in for the per-member trial step
    (:func:`~mwmr_torch.solvers.per_member.controlled_attempt`) that runs the compiled loop
    over the rows until one of them lands (a dense loop: reaches its ``t_cross``), stops or
    diverges: the same arguments and results, many trials per call (a dense loop's last result
    each row's last accepted step, ``(t0, h0, y0, stages)``).

    Args:
        compiled: a loop compiled for any number of rows (``members`` given).
        f: the right-hand side.
        blowup: the divergence bound.
    """
    dense = compiled.loop.dense

    def step(t, h, y, k, rej, counts, t_end, tensors, t_cross=None):
        values, K, s, settings = compiled.inputs(f, k, y, blowup, tensors)
        carried = (t_cross, *compiled.loop.no_step(y)) if dense else ()
        while True:
            t, h, y, K, s, rej, counts, flags, it, *got = compiled.run(values, t, h, y, K, s, rej, counts, t_end,
                                                                         settings, *carried)
            carried = (t_cross, *got) if dense else ()
            if int(s) == 1:  # between trials: a flag, or the iteration cap at a step's end
                if not dense:
                    return t, h, y, K[0], rej, counts, flags
                last, k = compiled.loop.last_steps(K, got, flags)
                return t, h, y, k, rej, counts, flags, last
    return step


def _inductor_options(y: torch.Tensor) -> dict:
    """One OpenMP thread below ~10⁵ state entries (its start-up costs more than it saves)."""
    return {"cpp.threads": 1} if y.numel() < 100_000 else {}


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
            ("evaluating-" if loop.evaluates else "")
        prefix = f"{loop.tableau.name}-{kind}"
        parts = structure_parts(f, loop, y, members)
        key = hashlib.sha256(repr(sorted(parts.items())).encode()).hexdigest()[:24]  # structure_key's
        path = cache_dir() / f"{prefix}{key}.pt2"
    except Exception as exc:  # noqa: BLE001 - a plugin whose source cannot be read: no cache, no compile
        LAST_REASON[0] = f"cannot key the compiled loop ({type(exc).__name__}: {exc})"
        if build and not quiet:
            warnings.warn(f"{LAST_REASON[0]}; stepping eagerly", RuntimeWarning, stacklevel=3)
        return None
    note = _standing_failure(path, budget)  # a structure that cannot be compiled: say so once, not at every run
    if note is not None:
        LAST_REASON[0] = f"this structure did not compile before ({note})"
        if not quiet:
            warnings.warn(f"{LAST_REASON[0]}; stepping eagerly", RuntimeWarning, stacklevel=3)
        return None
    t0 = time.perf_counter()
    if path.exists():
        try:
            return CompiledLoop(Package(path), loop, settings, path, False, time.perf_counter() - t0)
        except Exception:  # noqa: BLE001 - a damaged or foreign package: compile it again
            path.unlink(missing_ok=True)
    if not build:
        LAST_REASON[0] = "not cached"
        return None
    _log.log(NOTICE, "compiling the stepping loop of this problem (%s, %s body; once per structure, at most "
             "%.0f s, cached in %s)", loop.tableau.name, "whole-step" if loop.unroll else "stage", budget, path.parent)
    new = what_is_new(parts, path.parent, prefix)
    if new is not None:
        _log.log(NOTICE, "a new structure (%s): %s", path.stem, new)

    builds = [lambda: _package(loop, f, _example_args(f, loop, y), path, y,
                               _rows_dynamic(f, members, loop.dense, loop.unroll))]
    job = None
    if evaluation and members is None:
        try:
            job = _evaluation_job(f, loop.names, y, path)
        except Exception:  # noqa: BLE001 - an evaluate that fails here fails at the first sample, where it is told
            job = None
    if job is not None and not job[0].exists() and _standing_failure(job[0], budget) is None:
        _log.log(NOTICE, "compiling this problem's evaluation for its samples beside it (once per structure)")
        builds.append(job[3])
    (why, transient), *extra = _compile_all(builds, budget)
    if extra and extra[0][0] is not None:
        _evaluation_failed(job[0], *extra[0])
    run = None
    if why is None:
        try:
            run = Package(path)
        except Exception as exc:  # noqa: BLE001 - built but not loadable here
            why, transient = f"{type(exc).__name__}: {(str(exc).splitlines() or [''])[0][:200]}", False
    if why is not None:
        LAST_REASON[0] = f"compiling the stepping loop failed ({why})"
        warnings.warn(f"{LAST_REASON[0]}; stepping eagerly", RuntimeWarning, stacklevel=3)
        _note_failure(path, why, transient)
        return None
    seconds = time.perf_counter() - t0
    _log.log(NOTICE, "compiled in %.0f s: %s", seconds, path.name)
    _write_manifest(path, parts)
    return CompiledLoop(run, loop, settings, path, True, seconds)


def _write_manifest(path: Path, parts: dict) -> None:
    """Keep a package's :func:`structure_parts` beside it (``.parts.json``), for
    :func:`what_is_new` to compare a later structure with."""
    import json

    try:
        path.with_suffix(".parts.json").write_text(json.dumps(parts, indent=0, sort_keys=True))
    except OSError:
        pass


def _package(program: nn.Module, f: nn.Module, args: tuple, path: Path, y: torch.Tensor, dynamic_shapes=None) -> None:
    """Export ``program`` (over the right-hand side ``f``) on ``args`` and compile it into the
    package ``path`` (through a temporary file: a package on disk is always whole); a basis
    that takes ∇φ from autograd is traced into aten first (:func:`~mwmr_torch.bases.traced.prepared`)."""
    from ..bases import traced

    with torch.no_grad(), warnings.catch_warnings(), traced.prepared(f, y.dtype, y.device):
        warnings.simplefilter("ignore")  # torch's own deprecations and notes inside export
        path.parent.mkdir(parents=True, exist_ok=True)
        exported = torch.export.export(program, args, strict=True, dynamic_shapes=dynamic_shapes)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.pt2")
        try:
            torch._inductor.aoti_compile_and_package(exported, package_path=str(tmp), inductor_configs=_inductor_options(y))
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)


#: why the last :func:`compiled_loop` returned None (one entry: read by :func:`loop_for`)
LAST_REASON: list = [None]

_TIMEOUT = "did not compile within "


def _standing_failure(path: Path, budget: float) -> str | None:
    """The ``.failed`` note beside the package ``path`` where it still stands, else None; a
    note of a timeout under a smaller budget than ``budget`` is removed (this budget tries again).

    Args:
        path: the package.
        budget: the compile budget of this try.
    """
    failed = path.with_suffix(".failed")
    if not failed.exists():
        return None
    note = failed.read_text().strip()
    if not _retry_after_timeout(note, budget):
        return note
    failed.unlink(missing_ok=True)
    return None


def _note_failure(path: Path, why: str, transient: bool) -> None:
    """Keep ``why`` in a ``.failed`` note beside the package ``path``, unless the cause may pass
    (``transient``: a full disk, an interrupt; the structure will not)."""
    if transient:
        return
    try:
        path.with_suffix(".failed").write_text(why + "\n")
    except OSError:
        pass


def _retry_after_timeout(note: str, budget: float) -> bool:
    """Whether a ``.failed`` note is a timeout under a smaller budget than ``budget``."""
    if not note.startswith(_TIMEOUT):
        return False
    try:
        return budget > float(note[len(_TIMEOUT):].split()[0])
    except (ValueError, IndexError):
        return False


def _first_words(exc: BaseException, limit: int = 400) -> str:
    """An exception's message in one line: its lines joined (a message whose first line ends
    in a colon says what it means on the next ones), cut at ``limit`` characters; the trace
    errors of a basis (:class:`~mwmr_torch.bases.traced.BasisTraceError`) whole."""
    from ..bases.traced import BasisTraceError

    text = " ".join(str(exc).split())
    return text if isinstance(exc, BasisTraceError) or len(text) <= limit else text[:limit - 3] + "..."


def _compile_within(build, budget: float) -> tuple[str | None, bool]:
    """Run ``build()`` in a forked child process (its compiler processes in a group of their
    own), stopped with them after ``budget`` seconds or when this process is interrupted:
    ``(None, False)`` when it finished, else ``(why, transient)`` — transient where another
    try may succeed (an OSError such as a full disk; not a timeout or a compiler error)."""
    return _compile_all([build], budget)[0]


def _compile_all(builds: list, budget: float) -> list[tuple[str | None, bool]]:
    """:func:`_compile_within` for several builds at once, each in its own child (so that two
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
                    results[i] = (f"{_TIMEOUT}{budget:g} s (solver.compile_budget); stopped", False)
                break
            for i in [i for i, r in waiting.items() if r in ready]:
                del waiting[i]
                try:
                    got = pipes[i].recv()
                except EOFError:
                    procs[i].join(5)
                    results[i] = (f"the compiling process died (exit code {procs[i].exitcode})", False)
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


def loop_for(solver, f: RHS, y: torch.Tensor, lead: int, duration: float,
             members: list[str] | None = None, dense: bool = False,
             evaluation: bool = False, evaluates: bool = False, background: bool = False) -> CompiledLoop | None:
    """The compiled stepping loop of ``solver`` for a batch of one (or, with ``members``, for
    any number of rows of a per-member batch), or None (then the engine
    steps eagerly): with ``solver.compile`` True always (compiled now if it is not cached; a
    failure warns and steps eagerly), with ``"auto"`` when it is cached or the run's members ×
    duration reach :data:`AUTO_COMPILE_AFTER` simulated seconds, with False never. Its body is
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
            compiled beside the run instead (:mod:`~mwmr_torch.solvers.background`): None
            is returned at once and :func:`changeover` hands the loop over once it is ready.
            Only for runs below :data:`STEP_LOOP_AFTER` member-seconds with states below
            :data:`STEP_LOOP_STATE` entries; longer or larger runs compile first.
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
        loop = SteppingLoop(f, tab, names, lead, solver.controller if adaptive else None, unroll=unroll, dense=dense,
                            evaluates=fields if unroll else None)
        # a look into the cache is quiet (a `.failed` note is told by the try to build, once)
        return compiled_loop(f, loop, y, settings, build, rows, quiet=not build, budget=budget,
                             evaluation=evaluation and loop.evaluates is None)
    build = mode is True or work >= AUTO_COMPILE_AFTER
    reason = None
    # beside the run where the stage body would be compiled (runs under STEP_LOOP_AFTER member-seconds
    # and states under STEP_LOOP_STATE entries: the research loop's short runs); a long or large run
    # compiles its whole-step loop first, as its compile is a small part of what it saves (beside it,
    # on a machine of two busy cores, optimal_q1's online run took 326 s)
    small = work < STEP_LOOP_AFTER and y.shape[1] < STEP_LOOP_STATE
    beside = background and mode == "auto" and build and fields is None and small

    def start_beside(unroll: bool) -> bool:
        """Compile the loop in a detached child (see :mod:`.background`) where it is merely
        not cached (not where it failed before: told by the foreground try)."""
        from . import background as bg

        if compiled(unroll, False) is not None or LAST_REASON[0] != "not cached":
            return False
        what = f"{tab.name}, {'whole-step' if unroll else 'stage'} body"
        try:
            cache_dir().mkdir(parents=True, exist_ok=True)
            pend = bg.PendingLoop(lambda: compiled(unroll, True), lambda: compiled(unroll, False), budget, what,
                                  lock=cache_dir() / "beside.lock")
        except bg.Busy as exc:  # compiled first, as without a compile beside (a long run stepped
            _log.log(NOTICE, "%s: this run compiles its own loop first", exc)  # eagerly costs more)
            return False
        except OSError as exc:  # no cache folder to lock in: the foreground try tells why
            _log.debug("no compile beside the run: %s", exc)
            return False
        _log.log(NOTICE, "compiling the stepping loop of this problem beside the run (%s; at most %.0f s, cached "
                 "in %s): stepping eagerly until it is ready", what, budget, cache_dir())
        solver.__dict__.setdefault("_pending", {})[mkey] = (f, pend, asked)
        return True
    if body == "auto":
        found = compiled(True, False) or compiled(False, False)  # whichever is cached, the whole step first
        step = work >= STEP_LOOP_AFTER or y.shape[1] >= STEP_LOOP_STATE
        out = found
        if out is None and beside and start_beside(step):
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
    """The :class:`~mwmr_torch.solvers.background.PendingLoop` compiling ``f``'s loop beside the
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
    and, compiled, ``"loop_compile_seconds"`` (the compile this process made; 0 when loaded)
    and ``"loop_structure"`` (the package's name in the cache: method, kind and structure key)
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
            "loop_structure": out.path.stem if out.path is not None else None,
            **({"loop_changeover_t": out.changeover_t, "loop_compiled_beside_seconds": out.beside}
               if getattr(out, "beside", None) is not None else {})}


def _tensors_dynamic(f: nn.Module, rows=None, members=None) -> tuple | None:
    """The dynamic shapes of the right-hand side's tensors: the ``rows`` dimension of the
    per-member ones (``members``, or None) and the :func:`dynamic_sizes`; None where none is."""
    sizes = dynamic_sizes(f)
    if members is None and not sizes:
        return None
    labels = {label: torch.export.Dim(label, min=2, max=1 << 20) for d in sizes.values() for label in d.values()}
    out = []
    for n in rhs_tensors(f)[0]:
        spec = {0: rows} if members is not None and n in members else {}
        spec.update({d: labels[label] for d, label in sizes.get(n, {}).items()})
        out.append(spec or None)
    return tuple(out)


def _rows_dynamic(f: nn.Module, members, dense: bool = False, unroll: bool = False) -> tuple | None:
    """The export's dynamic shapes: every row dimension one symbol (≥ 2 rows) and the
    :func:`dynamic_sizes` of the tensors, or None where there are none."""
    rows = torch.export.Dim("rows", min=2, max=1 << 20)
    tensors = _tensors_dynamic(f, rows, members)
    if members is None:
        carried = (4 + unroll) if dense else 0
        return None if tensors is None else (tensors, *[None] * (9 + carried))
    r0 = {0: rows}
    carried = (r0, r0, r0, r0, *(({1: rows},) if unroll else ())) if dense else ()
    return (tensors, r0, r0, r0, {1: rows}, None, r0, r0, r0, None, *carried)


def _example_args(f: nn.Module, loop: SteppingLoop, y: torch.Tensor) -> tuple:
    """Inputs of the right shapes and dtypes for tracing (their values do not matter; copies,
    since a while_loop's inputs may not alias: a plugin's two buffers viewing one tensor)."""
    tensors = tuple(v.clone() for v in rhs_tensors(f)[1])
    n, dtype, dev = y.shape[0], y.dtype, y.device
    col = torch.zeros(n, 1, dtype=dtype, device=dev)
    args = (tensors, col, col + 1e-3, y.clone(), torch.zeros(loop.stack, *y.shape, dtype=dtype, device=dev),
            torch.tensor(0, device=dev), torch.zeros(n, 1, dtype=torch.bool, device=dev),
            torch.zeros(n, 2, dtype=torch.long, device=dev), col + 1.0,
            torch.tensor((1e-6, 1e-8, 1e-10, 1e6), dtype=dtype, device=dev))
    return (*args, col + 0.5, *loop.no_step(y)) if loop.dense else args
