"""Per-member step sizes for a batch (independent solving, as in torchode): every member keeps
its own time and step size, is accepted or rejected on its own error, lands on each of the
given times in turn without waiting for the others, and leaves the batch at the last one;
the right-hand side is evaluated on the members still stepping only. A member then takes the
steps it would take alone, and a batch costs the sum of its members' steps instead of the
batch size times the stiffest member's.

Rows are selected by calling the right-hand side through ``torch.func.functional_call`` with
its per-member tensors indexed: a right-hand side that is an ``nn.Module`` with a
``member_tensors()`` method (``{qualified buffer name: (B, ...) tensor}``, see
:meth:`mwmr_torch.learning.learner.OnlineActorCritic.member_tensors`). Any other callable is evaluated
on the whole batch, the finished members idling with a zero step.
"""
from __future__ import annotations

import torch
from torch.func import functional_call

from .base import LANDED, RHS, SolverState, Status, judge, verdict
from .controller import TENSORS
from .dense import DenseStep


def member_tensors(f: RHS) -> dict[str, torch.Tensor] | None:
    """The per-member tensors of a row-selectable right-hand side, or None.

    Args:
        f: right-hand side.
    """
    get = getattr(f, "member_tensors", None)
    return get() if isinstance(f, torch.nn.Module) and callable(get) else None


def controlled_attempt(method, f: RHS, t, h, y, k1, rejected, counts, t_end, tensors: dict | None, t_cross=None,
                       guard=None):
    """One trial step of every row with its own step size, and the per-row controller;
    branch-free, so it compiles as one graph.

    Args:
        method: the :class:`~mwmr_torch.solvers.Dopri5` (tableau, tolerances, controller).
        f: right-hand side.
        t: row times ``(n, 1)``.
        h: row step sizes to try ``(n, 1)``.
        y: row states ``(n, D)``.
        k1: f at (t, y), ``(n, D)``.
        rejected: whether the row's last trial was rejected ``(n, 1)`` (bool).
        counts: accepted and rejected trials of each row so far ``(n, 2)`` (int64).
        t_end: the time each row is to land on ``(n, 1)``.
        tensors: the rows' per-member tensors (None: ``f`` is called as it is).
        t_cross: dense output: the time each row stops once its step reaches it ``(n, 1)``
            (it lands on ``t_end`` only); None: every row stops where it lands.
        guard: ``(lead, blowup)``: judge every accepted state with
            :func:`~mwmr_torch.solvers.base.judge` inside the step (no extra host read).

    Returns:
        (t, h to try next, y, f(t, y), rejected, counts, flags ``(n,)``:
        :data:`~mwmr_torch.solvers.base.LANDED` on its ``t_end`` (with ``t_cross``: reached
        it), else the :class:`~mwmr_torch.solvers.base.Status` that stops the row
        (``STEP_UNDERFLOW``; with ``guard`` ``NON_FINITE``, ``BLOWUP``), 0 going on), and with
        ``t_cross`` the trial's ``(t0, h, y0, stages)`` (the interpolant a row that flags 1
        steps through). Accepted rows moved, rejected rows stayed with a smaller h; rows already on
        ``t_end`` idle, uncounted.
    """
    # tie_weights=False: a module reachable at two paths (a plugin plant that is also the task's
    # model) is named once; with ties torch restored the swapped-in rows there, not the batch's
    rhs = f if tensors is None else (lambda tt, yy: functional_call(f, tensors, (tt, yy), tie_weights=False))
    moving = t < t_end
    left = t_end - t
    land = left <= h * (1 + 1e-9)
    hs = torch.where(land, left, h)
    y5, k7, err, *K = method.attempt(rhs, t, hs, y, k1, per_member=True, dense=t_cross is not None)
    ok, h_new = method.controller.accept(err.unsqueeze(-1), hs, h, rejected, TENSORS)
    t_new = torch.where(ok, torch.where(land, t_end, t + hs), t)
    counts = counts + (torch.cat((ok, ~ok), -1) & moving).long()
    done = t_new[:, 0] >= (t_end if t_cross is None else t_cross)[:, 0]
    flags = torch.where(done, LANDED, torch.where(h_new[:, 0] < method.min_step, int(Status.STEP_UNDERFLOW), 0))
    y_new = torch.where(ok, y5, y)
    if guard is not None:
        code = judge(y_new, *guard)
        flags = torch.where(code > 0, code, flags)
    out = t_new, h_new, y_new, torch.where(ok, k7, k1), ~ok, counts, flags
    return (*out, (t, hs, y, K[0])) if t_cross is not None else out


def advance_members(method, f: RHS, state: SolverState, times, keep: bool = False, guard=None, step=None,
                    dense: bool = False):
    """Step every active member of ``state`` through ``times`` with its own step sizes.

    Each member lands on every time of ``times`` (increasing, after ``state.t``) in turn,
    without waiting for the others: a member whose steps are long may be several times
    ahead of a stiff one. ``state.t`` (the common start) becomes ``times[-1]``;
    ``state.dt`` becomes the members' next step sizes ``(B, 1)``. A member whose step falls
    below ``method.min_step`` stops where it is, leaves ``state.active`` and gets
    ``(time, reason)`` in ``state.stopped``; the others go on. ``state.member_nfev`` counts
    each member's evaluations, ``state.stats`` the sums.

    Args:
        method: the :class:`~mwmr_torch.solvers.Dopri5`.
        f: right-hand side.
        state: current state (``f`` holds dy/dt at ``t``).
        times: the times to land on, a sequence of floats.
        keep: also return every member's state at every time, ``(len(times), B, D)`` (a
            stopped member's rows after it stopped hold its last state).
        guard: optional ``(lead, blowup)``: every accepted state is judged
            (:func:`~mwmr_torch.solvers.base.judge`) inside the compiled step; a member
            found non-finite or beyond the bound stops at that step (so a runaway member
            costs nothing more), with its :class:`~mwmr_torch.solvers.base.Status`.
        step: a step with the arguments and results of :func:`controlled_attempt` to use
            instead of the method's (the compiled loop's, which runs trials until a row
            flags), or None.
        dense: every member lands on the last time only and its states at the others
            (``keep``) come from its steps' dense output
            (:class:`~mwmr_torch.solvers.dense.DenseStep`).

    Returns:
        ``state``, or ``(state, states at the times)`` with ``keep``.
    """
    times = [float(t) for t in times]
    y, k = state.y, state.f
    B, W = y.shape[0], len(times)
    if state.active is None:
        state.active = torch.ones(B, dtype=torch.bool, device=y.device)
    if state.member_nfev is None:
        state.member_nfev = torch.zeros(B, dtype=torch.long, device=y.device)
    if k is None:  # not kept: a sample changed the right-hand side since; each member's row evaluated once
        k = f(state.t, y)
        state.member_nfev += state.active.long()
        state.stats.nfev = int(state.member_nfev.sum())
    dt = state.dt if isinstance(state.dt, torch.Tensor) else torch.full((B, 1), float(state.dt), dtype=y.dtype, device=y.device)
    kept = y.new_empty(W, *y.shape) if keep else None
    if state.t >= times[-1] or not bool(state.active.any()):
        state.t, state.dt = max(state.t, times[-1]), dt
        if keep:
            kept[:] = y
        return (state, kept) if keep else state
    full = member_tensors(f)
    selectable = full is not None
    rows = state.active.nonzero().flatten() if selectable else torch.arange(B)
    y, k, dt = y.clone(), k.clone(), dt.clone()
    grid = torch.tensor(times + [times[-1]], dtype=y.dtype, device=y.device)  # a row past the last time aims at it again
    target = torch.zeros(B, dtype=torch.long, device=y.device)                 # index of the time each member aims at
    if not selectable:  # the stopped rows of a batch that cannot be split idle at the last time
        target[~state.active] = W - 1
    if keep:
        kept[:, ~state.active] = y[~state.active]
    step = step if step is not None and selectable else method.compiled_member_step(f, guard)
    t0 = torch.full((B, 1), state.t, dtype=y.dtype, device=y.device)
    if not selectable:
        t0[~state.active] = times[-1]
    end = torch.full((B, 1), times[-1], dtype=y.dtype, device=y.device)
    r, cur = rows, _gather(rows, t0, dt, y, k, end if dense else grid[target].unsqueeze(-1), full)
    if dense:
        cur["t_cross"] = grid[target[_padded(r)]].unsqueeze(-1)
    while True:
        out = step(cur["t"], cur["h"], cur["y"], cur["k"], cur["rej"], cur["counts"], cur["t_end"], cur["tensors"],
                   *((cur["t_cross"],) if dense else ()))
        if dense:
            out, last_step = out[:-1], out[-1]
        flags = out[-1][:len(r)]
        cur.update(zip(("t", "h", "y", "k", "rej", "counts"), out[:-1]))
        if not bool(flags.any()):  # the one host read per trial
            continue
        n = len(r)
        landed = (flags == LANDED) & (target[r] < W)  # rows idling past the last time land again: not news
        under = (flags > 0) & state.active[r]  # a stopped row idling in an unsplittable batch: not news
        if bool(landed.any()) and dense:
            _interpolated(landed.nonzero().flatten(), r, cur, DenseStep(*last_step), grid, target, W, kept)
        elif bool(landed.any()):
            at = target[r[landed]]
            if keep:
                kept[at, r[landed]] = cur["y"][:n][landed]
            target[r[landed]] = torch.clamp(at + 1, max=W)
        for i in under.nonzero().flatten().tolist():
            b, tb, flag = int(r[i]), float(cur["t"][i, 0]), int(flags[i])
            state.active[b] = False
            if flag == Status.STEP_UNDERFLOW:
                why = f"step size {float(cur['h'][i, 0]):.3g} fell below the minimum at t = {tb:.6g}"
            else:
                why = verdict(flag, cur["y"][i], *guard, tb)
            state.stopped[b] = (tb, why, Status(flag))
            if keep:
                kept[int(target[b]):, b] = cur["y"][i]
            target[b] = W
            if not selectable:
                cur["t"][i] = times[-1]
        finished = target[r] >= W
        if not selectable:
            finished = finished | ~state.active[r]
        leave = finished if selectable else (finished if bool(finished.all()) else torch.zeros_like(finished))
        if bool(leave.any()):
            gone = r[leave]
            y[gone], k[gone], dt[gone] = cur["y"][:n][leave], cur["k"][:n][leave], cur["h"][:n][leave]
            counts = cur["counts"][:n][leave]
            state.member_nfev[gone] += 6 * counts.sum(-1)
            state.stats.n_accepted += int(counts[:, 0].sum())
            state.stats.n_rejected += int(counts[:, 1].sum())
            if bool(leave.all()):
                break
            stay = (~leave).nonzero().flatten()
            r = r[stay]
            cur = _select(cur, _padded(stay))
        if bool(landed.any()):  # the rows that landed aim at their next time
            cur["t_cross" if dense else "t_end"] = grid[target[_padded(r)]].unsqueeze(-1)
    state.stats.nfev = int(state.member_nfev.sum())
    state.t, state.y, state.f, state.dt = times[-1], y, k, dt
    return (state, kept) if keep else state


def _interpolated(hit: torch.Tensor, r: torch.Tensor, cur: dict, step: DenseStep, grid, target, W: int, kept) -> None:
    """The rows ``hit`` (positions in ``r``) stepped past their next time: their states at every
    time their last step reached, from its interpolant (the step's end itself where it landed
    there), into ``kept``; their targets move on."""
    b = r[hit]
    t_row = cur["t"][hit]
    dense = step.rows(hit)
    while True:
        at = target[b]
        due = (at < W) & (grid[at].unsqueeze(-1) <= t_row)[:, 0]
        if not bool(due.any()):
            return
        i, tb = due.nonzero().flatten(), grid[at[due]].unsqueeze(-1)
        there = cur["y"][hit[i]]
        between = dense.rows(i)(tb)
        if kept is not None:
            kept[at[due], b[due]] = torch.where(tb == t_row[i], there, between)
        target[b[due]] = at[due] + 1


def _padded(idx: torch.Tensor) -> torch.Tensor:
    """Row indices with a lone row doubled (its copy rides along, never read back), so that
    the compiled step never sees a batch of one, which it would specialize."""
    return idx if len(idx) > 1 else idx.repeat(2)


def _gather(rows, t, dt, y, k, t_end, full):
    """The stepping rows' data (padded by :func:`_padded`)."""
    r2 = _padded(rows)
    return {"t": t[r2], "h": dt[r2], "y": y[r2], "k": k[r2], "rej": torch.zeros(len(r2), 1, dtype=torch.bool, device=y.device),
            "counts": torch.zeros(len(r2), 2, dtype=torch.long, device=y.device), "t_end": t_end[r2],
            "tensors": None if full is None else {n: v[r2] for n, v in full.items()}}


def _select(cur: dict, idx: torch.Tensor) -> dict:
    return {key: (None if v is None else {n: x[idx] for n, x in v.items()} if isinstance(v, dict) else v[idx])
            for key, v in cur.items()}
