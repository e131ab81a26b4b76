"""The one simulation engine: ``train``, ``sweep``, ``compare`` (the learner and every
baseline) and the benchmarks integrate through :func:`simulate`.

In: a right-hand side, its solver and state, the logging times and a sample callback. Out:
per-member :class:`~mwmr_torch.solvers.Status` codes (completed; diverged by a non-finite
value, a blow-up or a step underflow), the time each member diverged and why, and how many
samples each member got while it was good. Divergence is judged everywhere by
:func:`~mwmr_torch.solvers.judge` after every accepted step: inside the compiled stepping
loop (:mod:`~mwmr_torch.solvers.compiled`: a batch of one, or members on their own steps, when
``solver.compile`` says so), inside the per-member step otherwise, and by the engine between
steps when the batch shares its steps. A member that diverges is frozen at its last good
sample while the rest of its batch goes on.

Samples: given the times that must be landed on (``lands``: breaks such as the probing
switch-off, the checkpoint grid, the end), every other logging time is sampled from the
accepted step that passes it, through the method's dense output (dopri5's 4th-order
continuous extension, as SciPy's ``t_eval``), instead of cutting a step short there. Where the
samples may change the right-hand side (``changes_rhs``), the solver has no dense output or
``solver.dense_output`` is off, or ``lands`` is None, every logging time is landed on.
"""
from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, field
from typing import Callable

import torch

from ..solvers import LANDED, RHS, WIDE, Solver, SolverState, Status, StepSizeUnderflow, judge, verdict
from ..solvers.compiled import changeover, compiling_beside, evaluation_for, loop_for, member_step
from ..solvers.dense import KeptSamples
from ..solvers.per_member import member_tensors

#: Memory for the states kept while per-member stepping runs a batch through logging times.
WINDOW_BYTES = 256 * 2**20

#: Logging intervals per window of per-member stepping while a loop compiles beside the run
#: (how often the run asks whether it is ready).
SWAP_WINDOW = 10

#: ``on_sample(i, t, y, alive) -> bool``: called at logging time ``times[i]`` with the batch's
#: states ``(B, D)`` (diverged members hold their last good state) and the members still good
#: ``(B,)``; returns True when it changed the right-hand side (new extrapolation points, new
#: hidden layers), so that the kept derivative is recomputed, or, where it evaluated the new
#: right-hand side at ``y`` itself, that derivative f(t, y) ``(B, D)`` (the next step starts
#: from it: one evaluation a sample instead of two; counted in ``nfev`` as the engine's own).
OnSample = Callable[[int, float, torch.Tensor, torch.Tensor], "bool | torch.Tensor"]


@dataclass
class Outcome:
    """How a simulation ended, per member.

    Attributes:
        state: the solver state at the end (diverged members frozen at their last good sample).
        status: one :class:`~mwmr_torch.solvers.Status` per member.
        t_diverged: when each member diverged (None if it did not).
        reason: why (None if it did not).
        samples: logging samples each member got while good.
    """

    state: SolverState
    status: list
    t_diverged: list
    reason: list
    samples: list = field(default_factory=list)


def log_times(duration: float, every: float, breaks: list[float]) -> list[float]:
    """The logging grid k·every up to duration, plus breakpoints (e.g. probing switch-off).

    Args:
        duration: final time.
        every: logging interval.
        breaks: extra times the solver must land on.
    """
    n = int(math.floor(duration / every + 1e-9))
    grid = {round(k * every, 12) for k in range(1, n + 1)} | {duration}
    grid |= {b for b in breaks if 0 < b < duration}
    return sorted(grid)


def landing_times(times, breaks, every: float | None = None) -> list[float]:
    """The logging times a run lands on exactly (the others may come from dense output): the
    breaks among ``times``, the first logging time at or after each multiple of ``every``
    (``checkpoint.every``: the grid is the config's, so that a member lands where it lands
    alone, in a batch or not, with checkpoints or not) and the last time.

    Args:
        times: the logging times (:func:`log_times`).
        breaks: times where the right-hand side changes (probing switch-off).
        every: the checkpoint interval, or None.
    """
    if not times:
        return []
    keep = {t for t in times if t in set(breaks)} | {times[-1]}
    k = 1
    for t in times if every else ():
        if t >= k * every - 1e-9:
            keep.add(t)
            k = int(math.floor(t / every + 1e-9)) + 1
    return sorted(keep)


def simulate(f: RHS, solver: Solver, state: SolverState, times, on_sample: OnSample, *, lead: int,
             blowup: float, start: int = 0, changes_rhs: bool = False,
             after_sample: Callable[[int, "Outcome"], None] | None = None, prior: Outcome | None = None,
             window: int | None = None, lands=None, evaluated=None) -> Outcome:
    """Integrate from ``state`` through ``times[start:]``, sampling at each logging time.

    Args:
        f: right-hand side on ``(B, D)`` states.
        solver: its solver.
        state: the state at the start (its time is ``times[start - 1]``, or 0).
        times: the logging times, increasing.
        on_sample: the sample callback (:data:`OnSample`).
        lead: columns of the plant and reference states (what ``blowup`` bounds).
        blowup: ``solver.blowup``.
        start: index of the first logging time to reach (a resumed run's).
        changes_rhs: whether ``on_sample`` may change the right-hand side (then members
            stepping on their own meet at every logging time).
        after_sample: ``after_sample(i, outcome)`` once the sample at ``times[i]`` is taken and
            the derivative is up to date, wherever ``outcome.state`` is one to resume from (where a
            run checkpoints; after a sample from dense output ``state.dense`` keeps the samples
            still inside the step past it, :class:`~mwmr_torch.solvers.dense.KeptSamples`):
            after every sample, except with per-member steps, where it is after the last sample
            of each window of logging times (a window ends at a landed time).
        prior: the outcome so far of a resumed batch (status, divergence times, reasons,
            sample counts per member); None: every member starts good.
        window: most logging intervals per-member stepping runs at once (so that
            ``after_sample`` comes at least that often); None: as memory allows. With dense
            output a window ends where it lands instead (``lands``; and where the states it
            keeps would pass :data:`WINDOW_BYTES`).
        lands: the times to land on exactly (each one of ``times``; the last time always is);
            the others are sampled from dense output where it applies (the module). None: every
            logging time is landed on.
        evaluated: ``evaluated(t, evaluation)`` for samples that change the right-hand side
            at every logging time (``changes_rhs``, a batch of one): a compiled whole-step loop
            then evaluates ``f.evaluate`` at every call's start itself (the first stage) and
            hands it here (its ``dy`` None) — the quantities of the sample taken at ``t``
            (the call's start: the last sample, or the start state), so that ``on_sample``
            need not evaluate them. Whether it will: :func:`loop_evaluates`. None: never.

    Returns:
        The :class:`Outcome`. Exceptions of the callback (an interrupt) propagate.
    """
    B, first = state.y.shape[0], start
    if prior is None:
        out = Outcome(state, [Status.COMPLETED] * B, [None] * B, [None] * B, [0] * B)
    else:
        out = Outcome(state, [Status(s) for s in prior.status], list(prior.t_diverged), list(prior.reason),
                      list(prior.samples))
    alive = torch.tensor([not s.diverged for s in out.status], dtype=torch.bool, device=state.y.device)
    last = state.y.clone()
    per_member = getattr(solver, "per_member", lambda y: False)(state.y)
    sample = (on_sample, after_sample or (lambda i, st: None))
    dense = lands is not None and not changes_rhs and getattr(solver, "interpolates", False)
    landing = _landing(times, lands, dense, per_member, state.y)
    members = member_tensors(f) if per_member else None
    loop = None if not times[start:] or (per_member and members is None) else \
        loop_for(solver, f, state.y, lead, times[-1], None if members is None else list(members), dense=dense,
                 evaluation=changes_rhs, evaluates=changes_rhs and evaluated is not None, background=not changes_rhs)
    # a loop compiling beside the run: eager steps until it is ready, then the loop from that sample on
    pending = compiling_beside(solver, f, per_member) if loop is None and times[start:] else None
    with _one_thread(pending is not None) as restore:
        if per_member:
            step = member_step(loop, f, blowup) if loop is not None else None
            swap = None if pending is None else lambda: restore(_changed_over(solver, f, True, out.state, blowup))
            _per_member(f, solver, out, times, start, sample, alive, last, (lead, blowup), changes_rhs, step, window,
                        landing if dense else None, swap)
            return out
        if loop is None:
            ready = None if pending is None else pending.ready
            start = _shared(f, solver, out, times, start, sample, alive, last, lead, blowup, landing, dense, ready)
            loop = restore(_changed_over(solver, f, False, out.state)) if start < len(times) else None
            if loop is None:
                if start < len(times):  # it failed: eager to the end
                    _shared(f, solver, out, times, start, sample, alive, last, lead, blowup, landing, dense)
                return out
    if loop.loop.samples and not changes_rhs and dense:
        _interpolated_samples(f, solver, loop, out, times, start, sample, alive, last, blowup, landing)
    elif loop.loop.samples and not changes_rhs:
        _looped_samples(f, loop, out, times, start, sample, alive, last, blowup, window, first)
    else:
        _looped(f, solver, loop, out, times, start, sample, alive, last, blowup, landing, evaluated)
    return out


@contextlib.contextmanager
def _one_thread(beside: bool):
    """While a loop compiles beside the run, the run steps on one intra-op thread: its two threads
    of small operations, beside a core that the compile keeps busy, waited on each other (a
    32-member sweep of the robot: 64 s eagerly alone, over 156 s beside the compile; on one thread
    alone 59.5 s). Yields ``restore(loop)``, which gives the threads back once the run changes
    over (a loop, not None) and returns ``loop``; they are given back at the end in any case."""
    threads = torch.get_num_threads()
    if beside and threads > 1:
        torch.set_num_threads(1)

    def restore(loop):
        if loop is not None:
            torch.set_num_threads(threads)
        return loop
    try:
        yield restore
    finally:
        torch.set_num_threads(threads)


def _changed_over(solver, f, members: bool, state, blowup: float | None = None):
    """The loop compiled beside the run, taken over at this state (a batch of one: the loop;
    per member: its trial step), or None while it compiles or where it failed."""
    loop = changeover(solver, f, members)
    if loop is None:
        return None
    loop.changeover_t = float(state.t)
    return member_step(loop, f, blowup) if members else loop


def loop_evaluates(f: RHS, solver: Solver, y: torch.Tensor, times, *, lead: int) -> bool:
    """Whether :func:`simulate` with ``changes_rhs`` and ``evaluated`` will step this batch
    through a compiled loop that evaluates every call's start (then ``evaluated`` gets each
    sample's quantities); asks :func:`~mwmr_torch.solvers.compiled.loop_for` as simulate does (it
    compiles the loop here where simulate would, and remembers it).

    Args:
        f: the right-hand side.
        solver: its solver.
        y: the state ``(B, D)``.
        times: the logging times.
        lead: as for :func:`simulate`.
    """
    if y.shape[0] != 1 or not times or getattr(solver, "per_member", lambda y: False)(y):
        return False
    loop = loop_for(solver, f, y, lead, times[-1], None, dense=False, evaluation=True, evaluates=True)
    return loop is not None and loop.loop.evaluates is not None


def _landing(times, lands, dense: bool, per_member: bool, y: torch.Tensor) -> list[int]:
    """For each logging time's index, the index of the time to land on at or after it: itself
    without dense output; else the next of ``lands`` and the last, and with per-member steps
    also every time that the memory of its kept states (:data:`WINDOW_BYTES`) requires (only a
    batch of that size: its members then land where they would not alone)."""
    n = len(times)
    if not dense:
        return list(range(n))
    must = set(lands or ()) | {times[-1]}
    cap = _window(y) if per_member else n
    nxt, j = [0] * n, n - 1
    for i in range(n - 1, -1, -1):
        if times[i] in must or (i + 1) % cap == 0:
            j = i
        nxt[i] = j
    return nxt


def _window(y: torch.Tensor) -> int:
    """Logging times whose states per-member stepping may keep at once (:data:`WINDOW_BYTES`)."""
    return max(1, WINDOW_BYTES // y.numel() // y.element_size())


def _stop(out: Outcome, b: int, status: Status, t: float, reason: str, alive, last) -> None:
    """Member b diverged: record it and put it back to its last good sample."""
    out.status[b], out.t_diverged[b], out.reason[b] = status, t, reason
    alive[b] = False
    st = out.state
    st.y = st.y.clone()
    st.y[b] = last[b]
    if st.active is not None:
        st.active[b] = False
    if st.f is not None:
        st.f = st.f.clone()
        st.f[b] = 0


def _sampled(out, i, t, sample, alive, last, resumable: bool = True, y=None) -> None:
    """The sample at ``times[i]``: of the state itself, or of ``y`` (interpolated inside the
    last step, which the state keeps)."""
    on_sample, after_sample = sample
    st = out.state
    y = st.y if y is None else y
    changed = on_sample(i, t, y, alive)
    last.copy_(y)
    for b, good in enumerate(alive.tolist()):  # one host read (the members' indices took three ops)
        out.samples[b] += good
    fresh = torch.is_tensor(changed)
    if (fresh or changed) and y is not st.y:
        raise RuntimeError("a sample taken from dense output changed the right-hand side: simulate it with changes_rhs")
    if fresh:  # the sample evaluated the new right-hand side: its derivative is the next step's
        st.f = changed
        st.stats.nfev += 1
        if st.member_nfev is not None:  # per member: each one's evaluation
            st.member_nfev += alive.long()
            st.stats.nfev = int(st.member_nfev.sum())
    elif changed:  # the right-hand side changed: the kept derivative is stale, the next step evaluates it
        st.f = None
    if resumable:
        after_sample(i, out)


def _samples_reached(out, i, times, sample, alive, last) -> int:
    """Take every sample from ``times[i]`` on that the last step reached (landed on, or passed:
    from its interpolant, all of them in one product); returns the index of the next one."""
    st = out.state
    j = i
    while j < len(times) and times[j] <= st.t:
        j += 1
    inside = [t for t in times[i:j] if t != st.t]
    ys = st.dense.at(inside) if inside else None
    for n in range(i, j):
        # what a checkpoint after this sample keeps of the step: its samples still to take
        st.dense = KeptSamples(inside[n + 1 - i:], ys[n + 1 - i:]) if n + 1 - i < len(inside) else None
        _sampled(out, n, times[n], sample, alive, last, y=None if times[n] == st.t else ys[n - i])
    return j


def _shared(f, solver, out, times, start, sample, alive, last, lead, blowup, landing, dense, until=None) -> int:
    """One time grid for the batch; every accepted step judged (one host read per step). With
    ``until``, asked after every sample: stops there once it says True. Returns the index of
    the next logging time (``len(times)`` at the end or where every member diverged)."""
    B = len(out.status)
    mask = alive.to(out.state.y.dtype).unsqueeze(-1)
    rhs = f if B == 1 else (lambda t, y: f(t, y) * mask)  # a frozen member no longer steers the step
    kw = {"dense": True} if dense else {}
    i = start
    while i < len(times):
        try:
            while out.state.t < times[i]:
                out.state = solver.step(rhs, out.state, times[landing[i]], **kw)
                y = out.state.y
                total, peak = torch.stack((y.sum(), y[:, :lead].abs().max())).tolist()  # one host read a step
                if math.isfinite(total) and peak <= blowup:
                    continue
                codes = judge(y, lead, blowup).tolist()  # which members, only when one is bad
                for b, code in enumerate(codes):
                    if code and alive[b]:
                        _stop(out, b, Status(code), out.state.t,
                              verdict(code, out.state.y[b], lead, blowup, out.state.t), alive, last)
                        mask[b] = 0
                if not bool(alive.any()):
                    return len(times)
        except StepSizeUnderflow as exc:
            for b in alive.nonzero().flatten().tolist():
                _stop(out, b, Status.STEP_UNDERFLOW, exc.t, str(exc), alive, last)
            return len(times)
        i = _samples_reached(out, i, times, sample, alive, last)
        if until is not None and i < len(times) and until():
            return i
    return i


def _looped(f, solver, loop, out, times, start, sample, alive, last, blowup, landing, evaluated=None) -> None:
    """A batch of one through the compiled loop: one call and one host read per logging
    interval; the loop judges every accepted step itself. Where a sample changed the
    right-hand side, the loop evaluates the new derivative at its next call where its body
    can (:attr:`~mwmr_torch.solvers.compiled.SteppingLoop.restarts`; a loop that evaluates every
    call's start hands that evaluation to ``evaluated``); else it comes from the compiled
    evaluation if the run has one."""
    lead = loop.loop.lead
    i = _samples_reached(out, start, times, sample, alive, last)  # a resumed run's samples inside its last step
    while i < len(times):
        st = out.state
        if st.f is None and not loop.loop.restarts:
            ev = evaluation_for(solver, f, st.y, build=False)
            st.f = ev(f, st.t, st.y).dy if ev is not None else f(st.t, st.y)
            st.stats.nfev += 1
        out.state, flag = loop.advance(f, out.state, times[landing[i]], blowup, times[i])
        if loop.started is not None:
            if evaluated is not None:
                evaluated(*loop.started)
            loop.started = None
        if flag != LANDED:
            _loop_stopped(out, flag, lead, blowup, alive, last)
            return
        i = _samples_reached(out, i, times, sample, alive, last)


def _loop_stopped(out, flag: int, lead: int, blowup: float, alive, last) -> None:
    """A batch of one's compiled loop stopped with ``flag`` (a step too small, or a state the
    bound refuses): the member stops there, told why."""
    st, status = out.state, Status(flag)
    why = (f"step size {st.dt:.3g} fell below the minimum at t = {st.t:.6g}" if status == Status.STEP_UNDERFLOW
           else verdict(flag, st.y[0], lead, blowup, st.t))
    _stop(out, 0, status, st.t, why, alive, last)


def _looped_samples(f, loop, out, times, start, sample, alive, last, blowup, window, first) -> None:
    """A batch of one through a compiled loop that lands on several logging times per call
    (:attr:`~mwmr_torch.solvers.compiled.SteppingLoop.samples`), from ``times[start]``: a call
    per window of them, each ending where a window of ``window`` logging intervals from the
    run's ``first`` ends (the times after which the state is one to resume from: a
    checkpoint's; ``start`` is later where the run changed over to the loop), the samples then
    taken in order from the landed states."""
    lead, M, i = loop.loop.lead, loop.loop.samples, start
    while i < len(times):
        end = i + M if window is None else min(i + M, first + ((i - first) // window + 1) * window)
        chunk = times[i:min(end, len(times))]
        out.state, flag, ys = loop.advance_samples(f, out.state, chunk, blowup)
        for n in range(ys.shape[0]):
            whole = flag == LANDED and n == len(chunk) - 1  # the call's last time: its state is the run's
            _sampled(out, i + n, chunk[n], sample, alive, last, resumable=whole, y=None if whole else ys[n])
        if flag != LANDED:
            _loop_stopped(out, flag, lead, blowup, alive, last)
            return
        i += len(chunk)


def _interpolated_samples(f, solver, loop, out, times, start, sample, alive, last, blowup, landing) -> None:
    """A batch of one through a compiled loop that samples from dense output several times per
    call (:attr:`~mwmr_torch.solvers.compiled.SteppingLoop.per_step`): a call per window of
    logging times that ends where the run must land (``landing``: :func:`_landing`) or where
    the loop's buffer is full; the steps are those of the eager dense run (they land on the
    landing times only). A step that would pass more logging times than the loop interpolates
    at per step is taken eagerly (its samples from its interpolant); the state is one to resume
    from where a call landed. A call that does not end where the run lands ends after the step
    that passes all but :attr:`~mwmr_torch.solvers.compiled.SteppingLoop.per_step` of its
    times (the rest is room for that step's)."""
    lead, M, Q = loop.loop.lead, loop.loop.samples, loop.loop.per_step
    i = _samples_reached(out, start, times, sample, alive, last)  # a resumed run's samples inside its last step
    while i < len(times):
        goal = times[landing[i]]
        chunk = times[i:min(i + M, landing[i] + 1)]
        stop = len(chunk) if i + len(chunk) - 1 == landing[i] else len(chunk) - Q
        out.state, flag, ys = loop.advance_samples(f, out.state, chunk, blowup, goal, stop)
        for n in range(ys.shape[0]):
            whole = n == ys.shape[0] - 1 and out.state.t == chunk[n]  # landed on it: its state is the run's
            _sampled(out, i + n, chunk[n], sample, alive, last, resumable=whole, y=None if whole else ys[n])
        i += ys.shape[0]
        if flag == WIDE:  # one eager step, as the eager run takes it, and its samples
            i = _shared(f, solver, out, times, i, sample, alive, last, lead, blowup, landing, True, lambda: True)
            if not bool(alive.any()):
                return
        elif flag != LANDED:
            _loop_stopped(out, flag, lead, blowup, alive, last)
            return


def _per_member(f, solver, out, times, start, sample, alive, last, guard, changes_rhs, step, most=None,
                landing=None, swap=None) -> None:
    """Each member its own steps, through up to :data:`WINDOW_BYTES` of logging times at once
    (and at most ``most``); the state is one to resume from at the end of each window only.
    With dense output (``landing``: :func:`_landing`) a window ends where it lands. ``swap``
    (a loop compiling beside the run): asked between windows for the compiled trial step,
    which replaces the eager one once it is there; windows of at most :data:`SWAP_WINDOW`
    logging intervals until then."""
    window = 1 if changes_rhs else _window(out.state.y)
    window = min(window, most) if most else window
    c = start
    while c < len(times):
        if swap is not None:
            got = swap()
            if got is not None:
                step, swap = got, None
        wide = window if swap is None else min(window, SWAP_WINDOW)
        chunk = times[c:(landing[c] + 1 if landing is not None else c + wide)]
        out.state, ys = solver.advance_through(f, out.state, chunk, guard=guard, step=step, dense=landing is not None)
        for j, t in enumerate(chunk):
            for b, (ts, why, status) in out.state.stopped.items():
                if alive[b] and ts <= t:  # the members diverging in this interval
                    _stop(out, b, status, ts, why, alive, last)
                    ys[j:, b] = last[b]
            if not bool(alive.any()):
                return
            out.state.y = ys[j] if j < len(chunk) - 1 else ys[j].clone()
            _sampled(out, c + j, t, sample, alive, last, resumable=j == len(chunk) - 1)
        c += len(chunk)
