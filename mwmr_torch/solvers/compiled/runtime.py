"""A compiled loop at run time: the loaded package (:class:`Package`), the calls that step a
batch of one through it (:class:`CompiledLoop`) and the per-member batch's trial step over it
(:func:`member_step`).
"""
from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from ..base import LANDED, SolverState, Status
from ..dense import DenseStep
from .program import SteppingLoop, rhs_tensors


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
        #: loaded after waiting for another process compiling the same structure: that wait's
        #: seconds (its loading included; else 0)
        self.waited = 0.0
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
            (the state, the row's flag: :data:`~mwmr_torch.solvers.base.LANDED` (landed, or past
            ``t_cross``) or the :class:`~mwmr_torch.solvers.base.Status` that stopped it).
        """
        if self.loop.samples:  # a loop of several landings per call, asked for one
            if self.loop.dense and t_cross is not None and t_cross != t_end:
                raise ValueError("a loop that samples from dense output several times per call keeps no step to "
                                 "interpolate in: call advance_samples")
            state, flag, _ = self.advance_samples(f, state, [t_end], blowup, t_end if self.loop.dense else None)
            return state, flag
        begun = self._begin(f, state, blowup)
        if begun is None:
            return state, int(Status.STEP_UNDERFLOW)
        values, K, s, settings, t, h, rej = begun
        y, tab = state.y, self.loop.tableau
        dtype, dev = y.dtype, y.device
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
            _tally(state, n_it, acc, rejc)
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

    def _begin(self, f: nn.Module, state: SolverState, blowup: float):
        """What a call of either kind starts from: ``(values, K, s, settings, t, h, rej)``
        (:meth:`inputs` and the row's time, step and rejection flag), or None where the step to
        try is below the minimum (refused before trying, as the eager step)."""
        y = state.y
        if self.loop.tableau.e is not None and float(state.dt) < self.settings[2]:
            return None
        if state.f is None and not self.loop.restarts:  # K[0] would be taken as f(t, y): a wrong step
            raise ValueError("this loop (whole step, first-same-as-last) starts from f(t, y): evaluate state.f first")
        values, K, s, settings = self.inputs(f, None if self.loop.evaluates else state.f, y, blowup)
        t = torch.full((1, 1), state.t, dtype=y.dtype, device=y.device)
        h = torch.full((1, 1), float(state.dt), dtype=y.dtype, device=y.device)
        return values, K, s, settings, t, h, torch.zeros(1, 1, dtype=torch.bool, device=y.device)

    def advance_samples(self, f: nn.Module, state: SolverState, times: list[float], blowup: float,
                        goal: float | None = None, stop: int | None = None) -> tuple[SolverState, int, torch.Tensor]:
        """Step a batch of one from ``state`` landing on each of ``times`` in order (a
        :attr:`~SteppingLoop.samples` loop: at most that many) in one call, as many calls of
        :meth:`advance` would; a dense loop lands on ``goal`` only and interpolates at
        ``times`` inside the steps that pass them.

        Args:
            f: the right-hand side (its current tensors are read).
            state: current state (``state.f`` holds f(t, y)).
            times: the times to land on (dense: to sample at), increasing, after ``state.t``.
            blowup: the divergence bound.
            goal: a dense loop's time to land on, at or after ``times[-1]``.
            stop: a dense loop's call ends after the step that passes this many of ``times``
                (it may pass up to :attr:`~SteppingLoop.per_step` more); None: all of them.

        Returns:
            (the state at the last time landed on, or where it stopped (dense: at the end of
            the step that passed the last time, or landed on ``goal``); the flag:
            :data:`~mwmr_torch.solvers.base.LANDED` (on every time),
            :data:`~mwmr_torch.solvers.base.WIDE` (dense: stopped before a step that passes
            more times than the loop interpolates at, for the caller to take eagerly) or the
            :class:`~mwmr_torch.solvers.base.Status` that stopped it; the states at the times,
            ``(k, 1, D)``, k ≤ len(times): those before the stop; dense: those the steps passed).
        """
        y, M, m, tab = state.y, self.loop.samples, len(times), self.loop.tableau
        if not 1 <= m <= M:
            raise ValueError(f"{m} times for a loop of {M} samples per call")
        begun = self._begin(f, state, blowup)
        if begun is None:
            return state, int(Status.STEP_UNDERFLOW), y[:0].unsqueeze(1)
        values, K, s, settings, t, h, rej = begun
        dtype, dev = y.dtype, y.device
        dense = self.loop.dense
        if dense and (goal is None or goal < times[-1]):
            raise ValueError("a dense loop samples at times up to its goal, which it lands on")
        goals = torch.tensor([[*times, *[times[-1]] * (M - m), *([goal] if dense else [])]], dtype=dtype, device=dev)
        count = torch.tensor([m, m if stop is None else stop] if dense else m, device=dev)
        ys, j = self.loop.no_samples(y)
        while True:
            counts = torch.zeros(1, 2, dtype=torch.long, device=dev)
            t, h, y, K, s, rej, counts, flags, it, ys, j = self.run(values, t, h, y, K, s, rej, counts, goals, settings,
                                                                     count, ys, j)
            flag, n_it, acc, rejc, k = torch.cat((flags, it.view(1), counts.view(-1), j.view(1))).tolist()
            _tally(state, n_it, acc, rejc)
            if flag:
                break  # else the iteration cap: go on where it stopped
        # landed: the exact time, as the eager step keeps it (a stop: where the loop stopped)
        if dense:
            state.t = goal if float(t) == float(goals[0, -1]) else float(t)
        else:
            state.t = times[k - 1] if flag == LANDED or (k and float(t) == times[k - 1]) else float(t)
        state.y, state.dt, state.f = y, float(h), K[0] if tab.fsal else None
        return state, int(flag), ys[:k]


def _tally(state: SolverState, evaluations: int, accepted: int, rejected: int) -> None:
    """A call's right-hand sides and steps, added to the state's counters."""
    state.stats.nfev += evaluations
    state.stats.n_accepted += accepted
    state.stats.n_rejected += rejected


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
