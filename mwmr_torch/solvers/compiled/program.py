"""The compiled loop's program: a ``torch.while_loop`` that steps a logging interval in one call
(a batch of one: several, each landed state kept, :attr:`SteppingLoop.samples`).

:class:`SteppingLoop`'s body is one Runge–Kutta stage (the right-hand side appears once in the
graph: the cheaper compile) or, unrolled, one whole trial step (the right-hand side once per
stage: about twice the compile, 1.6–2× faster, since no stack of stages is carried and copied
from iteration to iteration; ``solver.loop`` picks, see
:func:`~mwmr_torch.solvers.compiled.policy.loop_for`). After a step's last stage it accepts or
rejects the step with the controller's one acceptance rule
(:meth:`~mwmr_torch.solvers.controller.IntegralController.accept`), lands on ``t_end`` exactly
and judges the accepted state (:func:`~mwmr_torch.solvers.base.judge`). It returns when a row
lands on ``t_end``, its step underflows or its state diverges, with one flag per row
(:data:`~mwmr_torch.solvers.base.LANDED` or the :class:`~mwmr_torch.solvers.base.Status` that
stopped it): the caller reads the flags and the counters once per call, so no host
synchronisation happens per step (on a GPU too). Also here: the samples' evaluation program
(:class:`EvaluationProgram`) and the example inputs and dynamic shapes of the export.
"""
from __future__ import annotations

import dataclasses

import torch
from torch import nn
from torch._higher_order_ops.while_loop import while_loop_op
from torch.func import functional_call

from ..base import LANDED, RHS, WIDE, Status, judge
from ..controller import TENSORS, scaled_rms
from ..dense import weights
from ..tableau import Tableau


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
        samples: land on up to this many times in one call (a batch of one, without
            ``evaluates``), each landed state written to an output of ``(samples, n, D)``: a
            call per window of samples instead of one per sample, whose fixed cost (~145 µs:
            the call's Python and the package's own) was a quarter of the main job's stepping.
            0: one time per call (``t_end``). With ``dense`` (the whole step only) the times
            are not landed on but interpolated inside each accepted step that passes them, the
            row landing on one time only (the next the run must land on), up to ``per_step``
            of them per step: a row whose next step would pass more stops before it, flagged
            :data:`~mwmr_torch.solvers.base.WIDE`. Its call ends after the step that passes
            a given number of them, the ``per_step`` after it being room for that step's.
        per_step: with ``dense`` and ``samples``, the times one step interpolates at most
            (each costs ``stages × D`` products a step; at most half of ``samples``).
    """

    def __init__(self, f: nn.Module, tableau: Tableau, names: list[str], lead: int, controller=None,
                 max_iterations: int = 1_000_000, unroll: bool = False, dense: bool = False,
                 evaluates: tuple[type, tuple] | None = None, samples: int = 0, per_step: int = 0):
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
        self.samples = int(samples)
        if self.samples and (self.evaluates is not None or (self.dense and not self.unroll)):
            raise ValueError("samples: a loop without evaluates (with dense output, the whole step)")
        self.per_step = min(max(int(per_step), 1), self.samples // 2) if self.samples and self.dense else 0
        if self.samples and self.dense and not self.per_step:
            raise ValueError("dense samples: at least 2 per call")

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
            *dense: with :attr:`dense` (no :attr:`samples`), ``t_cross (n, 1)``, the time at which each row stops
                once reached, then the last accepted step so far (:meth:`no_step` to start):
                ``(t0 (n, 1), h0 (n, 1), y0 (n, D))``, and unrolled its stages ``(S, n, D)`` too.
                With :attr:`samples`: ``t_end`` is ``(n, samples)``, the times to land on in
                order, followed here by ``(m, ys, j)``: how many of them to land on (0-d int64,
                1 ≤ m ≤ samples), the landed states so far ``(samples, n, D)`` and each row's
                count of them ``(n, 1)`` int64 (:meth:`no_samples` to start). With :attr:`samples`
                and :attr:`dense`, ``t_end`` is ``(n, samples + 1)``: the times to sample at,
                then the one time to land on (at or after the last of them), and ``m`` is
                ``(2,)``: how many of them there are, and after how many the call ends (all of
                them where the last is the time to land on, else ``per_step`` fewer).

        Returns:
            ``(t, h, y, K, stage, rej, counts, flags (n,), iterations)``: the same quantities
            after the loop (with :attr:`evaluates`, ``K`` in is not read), the row flags
            (:data:`~mwmr_torch.solvers.base.LANDED`, with :attr:`dense` also a row
            past its ``t_cross``; the :class:`~mwmr_torch.solvers.base.Status` that stopped it:
            ``STEP_UNDERFLOW``, ``NON_FINITE``, ``BLOWUP``; 0 still going) and the right-hand sides
            evaluated; with :attr:`dense` followed by
            the last accepted step of each row, as it came in (:meth:`last_steps` reads them:
            stage by stage, a row that stops past ``t_cross`` keeps that step's stages in ``K``);
            with :attr:`evaluates`, followed by the :attr:`returned` fields at the call's start
            (the iterations count that evaluation); with :attr:`samples`, followed by ``(ys,
            j)`` (a row flags :data:`~mwmr_torch.solvers.base.LANDED` once it landed on ``m``
            times; a row stopped before has landed on ``j`` of them).
        """
        f, tab, names = self._f[0], self.tableau, self.names
        A, b, c, e = tab.tensors(y.dtype, y.device)
        S, adaptive = tab.stages, tab.e is not None
        stage_ids = torch.arange(S, device=y.device)
        first = 1 if tab.fsal else 0
        t_cross, carried = (dense[0], tuple(dense[1:])) if self.dense and not self.samples else (t_end, ())
        if self.samples:
            m, carried = dense[0], tuple(dense[1:])
            slots = torch.arange(self.samples, device=y.device).view(-1, 1, 1)
        M = Q = taus = landing = offsets = P = m_stop = None  # bound either way: the exporter reads every cell
        if self.per_step:  # dense samples: the sample times, the time to land on, the interpolant
            M, Q = self.samples, self.per_step
            m, m_stop = m[0].clone(), m[1].clone()
            # copies: two views of one input, lifted into the loop's body, would alias
            taus, landing = t_end[:, :M].clone(), t_end[:, M:].clone()
            t_cross = torch.full_like(landing, float("inf"))
            offsets = torch.arange(Q, device=y.device).view(1, Q)
            P = torch.tensor(tab.dense, dtype=y.dtype, device=y.device).T  # (powers, S)

        def cond(t, h, y, K, s, rej, counts, flags, it, *rest):
            return (flags == 0).all() & (it < self.max_iterations)

        def finish(t, h, hs, land, y, y_new, err, rej, counts, last, settings, t_end=t_end, t_cross=t_cross):
            """A trial's end where ``last`` (the step's last stage): accept or reject on the
            scaled RMS of ``err`` (y₅ − y₄, as Dopri5.member_norms; None: a fixed step), land
            on t_end, judge; returns (ok, t, h to try next, y, counts, flags)."""
            rtol, atol, min_step, blowup = settings.unbind()
            if adaptive:
                ok, h_try = self.controller.accept(scaled_rms(err, y, y_new, rtol, atol).unsqueeze(-1), hs, h, rej, TENSORS)
                ok = ok & last
                h_next = torch.where(last, h_try, h)
            else:
                ok = last & torch.ones_like(land)
                h_next = h.clone()  # an output may not be an input: a fixed step is carried as a copy
            t_new = torch.where(ok, torch.where(land, t_end, t + hs), t)
            counts = counts + torch.cat((ok, ~ok & last), -1).long()
            y_new = torch.where(ok, y_new, y)
            # as the eager step: a diverged accepted state first, then landing (the sample is
            # taken before a too-small next step is refused, at the next call)
            code = judge(y_new, self.lead, blowup)
            flags = torch.where(h_next[:, 0] < min_step, int(Status.STEP_UNDERFLOW), 0) if adaptive else torch.zeros_like(code)
            flags = torch.where(code > 0, code, torch.where(t_new[:, 0] >= t_cross[:, 0], LANDED, flags))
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

        def goal_of(step):
            """The time to land on: t_end, or with :attr:`samples` the row's next of them (with
            :attr:`dense`, the last column)."""
            if self.per_step:
                return landing
            return torch.gather(t_end, 1, step[1].clamp(max=self.samples - 1)) if self.samples else t_end

        def too_wide(step, rej, t, hs):
            """Dense samples: the rows whose next step, a first trial, would pass more than
            :attr:`per_step` sample times (a retry after a rejection is shorter than its first
            trial, so a step that started is never stopped)."""
            j = step[1]
            beyond = torch.gather(taus, 1, (j + Q).clamp(max=M - 1))
            return ~rej & (j + Q < m) & (beyond <= t + hs)

        def interpolated_into(step, flags, ok, t, hs, y, ks, y_new, t_new):
            """Dense samples: the sample times that an accepted step passed, interpolated
            (Dormand–Prince's continuous extension, :mod:`~mwmr_torch.solvers.dense`; at the
            step's end its state itself) into their slots; a row that took its m-th lands (a
            step then too small stops as the eager step refuses it). A diverged step's are not
            taken (the eager run stops before sampling it)."""
            ys, j = step
            jq = j + offsets  # (n, Q): the next sample times' slots
            tq = torch.gather(taus, 1, jq.clamp(max=M - 1))
            going = (flags == 0) | (flags == int(Status.STEP_UNDERFLOW))
            passed = ok & going.view(-1, 1) & (jq < m) & (tq <= t_new)
            theta = (tq - t) / hs
            W = weights(theta, hs.unsqueeze(-1), P)  # (n, Q, S)
            vals = y.unsqueeze(1) + sum(W[..., i:i + 1] * k.unsqueeze(1) for i, k in enumerate(ks) if any(tab.dense[i]))
            vals = torch.where((tq == t_new).unsqueeze(-1), y_new.unsqueeze(1), vals).transpose(0, 1)  # (Q, n, D)
            took = passed.long().sum(1, keepdim=True)
            rel = slots - j.view(1, -1, 1)  # (M, n, 1): which of this step's values each slot takes
            into = (rel >= 0) & (rel < took.view(1, -1, 1))
            for q in reversed(range(Q)):  # one fused, vectorized pass over the buffer (a gather is not)
                ys = torch.where(into & (rel == q), vals[q], ys)
            j = j + took
            return (ys, j), torch.where((j[:, 0] >= m_stop) & going, LANDED, flags)

        def landed_into(step, flags, y_new, h_next, settings):
            """With :attr:`samples`, a landing: its state into its slot, and on to the next time
            unless it was the m-th (a step then too small stops as the eager step refuses it)."""
            ys, j = step
            landed = (flags == LANDED).view(-1, 1)
            ys = torch.where((slots == j.view(1, -1, 1)) & landed.view(1, -1, 1), y_new.unsqueeze(0), ys)
            j = j + landed.long()
            under = torch.where(h_next[:, 0] < settings[2], int(Status.STEP_UNDERFLOW), 0) if adaptive else 0
            return (ys, j), torch.where(landed[:, 0] & (j[:, 0] < m), under, flags)

        def body(t, h, y, K, s, rej, counts, flags, it, *extra):
            tens, settings, step = split(extra)
            goal = goal_of(step)
            left = goal - t
            land = left <= h * (1 + 1e-9)
            hs = torch.where(land, left, h)
            sel = (stage_ids == s).to(y.dtype)
            yi = y + hs * torch.einsum("j,jnd->nd", sel @ A, K)
            k = functional_call(f, dict(zip(names, tens)), (t + (sel @ c) * hs, yi))
            K = torch.where((stage_ids == s).view(S, 1, 1), k.unsqueeze(0), K)
            last = s == S - 1
            y_new = yi if tab.fsal else y + hs * torch.einsum("j,jnd->nd", b, K)
            err = hs * torch.einsum("j,jnd->nd", e, K) if adaptive else None
            ok, t_new, h_next, y_new, counts, flags = finish(t, h, hs, land, y, y_new, err, rej, counts, last, settings,
                                                             goal, goal if self.samples else t_cross)
            if self.samples:
                step, flags = landed_into(step, flags, y_new, h_next, settings)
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
            goal = goal_of(step)
            left = goal - t
            land = left <= h * (1 + 1e-9)
            hs = torch.where(land, left, h)
            wide = too_wide(step, rej, t, hs) if self.per_step else None
            ks = [K[0]] if tab.fsal else []
            for i in range(len(ks), S):
                yi = y + hs * sum(a * k for a, k in zip(tab.a[i], ks) if a) if i else y
                ks.append(functional_call(f, params, (t + tab.c[i] * hs, yi)))
            y_new = yi if tab.fsal else y + hs * sum(b_ * k for b_, k in zip(tab.b, ks) if b_)
            err = hs * sum(e_ * k for e_, k in zip(tab.e, ks) if e_) if adaptive else None
            last = torch.ones((), dtype=torch.bool, device=y.device)  # every iteration ends a trial
            counted = counts
            ok, t_new, h_next, y_new, counts, flags = finish(t, h, hs, land, y, y_new, err, rej, counts, last, settings,
                                                             goal, goal if self.samples and not self.dense else t_cross)
            if self.per_step:  # a row too wide for this step: as before it, flagged, nothing counted
                ok = ok & ~wide
                step, flags = interpolated_into(step, flags, ok, t, hs, y, ks, y_new, t_new)
                t_new, h_next, y_new = torch.where(wide, t, t_new), torch.where(wide, h, h_next), torch.where(wide, y, y_new)
                counts, flags = torch.where(wide, counted, counts), torch.where(wide[:, 0], WIDE, flags)
                K = torch.where(ok.unsqueeze(0), ks[-1].unsqueeze(0), K)
                evaluated = (S - first) * (~wide).long().sum()
                return (t_new, h_next, y_new, K, s.clone(), torch.where(wide, rej, ~ok), counts, flags, it + evaluated,
                        *step)
            if self.dense:
                step = keep_step(ok, t, hs, y, step, torch.stack(ks))
            if self.samples:
                step, flags = landed_into(step, flags, y_new, h_next, settings)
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

    def no_samples(self, y: torch.Tensor) -> tuple:
        """The carried landed states of a :attr:`samples` loop before any landing: ``(ys, j)``
        (zeros), for rows like ``y``.

        Args:
            y: the rows' states ``(n, D)``.
        """
        return y.new_zeros(self.samples, *y.shape), torch.zeros(y.shape[0], 1, dtype=torch.long, device=y.device)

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


def tensors_dynamic(f: nn.Module, rows=None, members=None) -> tuple | None:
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


def rows_dynamic(f: nn.Module, members, dense: bool = False, unroll: bool = False, samples: int = 0) -> tuple | None:
    """The export's dynamic shapes: every row dimension one symbol (≥ 2 rows) and the
    :func:`dynamic_sizes` of the tensors, or None where there are none."""
    rows = torch.export.Dim("rows", min=2, max=1 << 20)
    tensors = tensors_dynamic(f, rows, members)
    # the loop's inputs past ``settings`` are its ``*dense``: one entry of the export's shapes, a tuple
    if members is None:
        carried = 3 if samples else (4 + unroll) if dense else 0  # as example_args gives them
        return None if tensors is None else (tensors, *[None] * 9, *(((None,) * carried,) if carried else ()))
    r0 = {0: rows}
    carried = (r0, r0, r0, r0, *(({1: rows},) if unroll else ())) if dense else ()
    return (tensors, r0, r0, r0, {1: rows}, None, r0, r0, r0, None, *((carried,) if carried else ()))


def example_args(f: nn.Module, loop: SteppingLoop, y: torch.Tensor) -> tuple:
    """Inputs of the right shapes and dtypes for tracing (their values do not matter; copies,
    since a while_loop's inputs may not alias: a plugin's two buffers viewing one tensor)."""
    tensors = tuple(v.clone() for v in rhs_tensors(f)[1])
    n, dtype, dev = y.shape[0], y.dtype, y.device
    col = torch.zeros(n, 1, dtype=dtype, device=dev)
    args = (tensors, col, col + 1e-3, y.clone(), torch.zeros(loop.stack, *y.shape, dtype=dtype, device=dev),
            torch.tensor(0, device=dev), torch.zeros(n, 1, dtype=torch.bool, device=dev),
            torch.zeros(n, 2, dtype=torch.long, device=dev), col + 1.0,
            torch.tensor((1e-6, 1e-8, 1e-10, 1e6), dtype=dtype, device=dev))
    if loop.samples:  # t_end: a row of times to land on
        times = torch.linspace(0.1, 1.0, loop.samples + bool(loop.dense), dtype=dtype, device=dev).expand(n, -1).clone()
        count = torch.tensor([loop.samples] * 2 if loop.dense else loop.samples, device=dev)
        return (*args[:8], times, args[9], count, *loop.no_samples(y))
    return (*args, col + 0.5, *loop.no_step(y)) if loop.dense else args
