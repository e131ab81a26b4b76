"""The recorder: samples of the closed loop at the logging times, and the machine-readable
summary of a member made from them."""
from __future__ import annotations

import dataclasses

import numpy as np
import torch

from ..engine.problem import Problem
from ..learning.learner import OnlineActorCritic
from .rundir import versions


def _evaluate(learner: OnlineActorCritic, t, y: torch.Tensor, compiled=None, rates: bool = True):
    """The loop's quantities at a sample, drawing nothing from the run's random stream: a
    component that draws from torch's generator (random probing, a plugin) then sees the same
    draws whenever, and however many at once, samples are evaluated — and on resume.
    ``compiled``: the run's :class:`~mwmr_torch.solvers.compiled.CompiledEvaluation` (or None);
    ``rates=False``: the quantities alone (kept samples: half the evaluation)."""
    rng = torch.random.default_generator
    kept = rng.get_state()  # fork_rng(devices=[]) without its checks, which cost 3× the copy
    try:
        if compiled is not None:
            return compiled(learner, t, y)
        return learner.evaluate(t, y, rates=rates)
    finally:
        rng.set_state(kept)


#: the blocks of the joint state that a sample records (not Γ: the bulk of the state)
RECORDED = ("x", "xr", "Wc", "Wa", "J")


def _parts(learner: OnlineActorCritic, y: torch.Tensor, copy: bool = False) -> dict[str, torch.Tensor]:
    """The blocks of the joint state ``(B, D)`` that a sample records: views, or with ``copy``
    views of one copy of them all (one op: a sample's small copies cost ~10 µs each cold)."""
    if copy:
        y = torch.cat([learner.unpack(y, k) for k in RECORDED], -1)
        widths = [learner.slices[k].stop - learner.slices[k].start for k in RECORDED]
        return dict(zip(RECORDED, y.split(widths, -1)))
    return {k: learner.unpack(y, k) for k in RECORDED}


def _split(rows: dict, n: int) -> list[dict]:
    """A sample of ``n`` rows (one per logging time) as ``n`` samples of one row each."""
    return [{k: v[i] if k == "t" else v[i:i + 1] for k, v in rows.items()} for i in range(n)]


@dataclasses.dataclass
class Kept:
    """A sample taken and not recorded yet: a state to evaluate in a batch of rows (``y``
    alone: :meth:`Recorder.keep`), or the state's recorded blocks (``parts``) with the
    evaluation (``ev``: :meth:`Recorder.add` with ``defer``) or, until it comes
    (:meth:`Recorder.fill`), the state to evaluate it from (``y``: :meth:`Recorder.expect`)."""

    t: float
    y: torch.Tensor | None = None
    parts: dict | None = None
    ev: object = None


class Recorder:
    """Samples of the closed loop at the logging times (batched, stored as numpy).

    A sample is evaluated at once (:meth:`add`), or its state is kept (:meth:`keep`) and many
    are evaluated later in one batch of rows (:meth:`flush`): one evaluation of 256 rows costs
    about what one of a single row does, and one per sample was the larger part of a mild run.
    Where the right-hand side changes at every sample (redrawn points), each is evaluated
    before the next (:meth:`add` with ``defer``, or by the compiled loop: :meth:`expect`, then
    :meth:`fill`) and their conversion and recording are batched the same way.

    Where the problem has a known optimum, each sample also holds ``value_error`` V̂(z) − V*(x)
    ``(B,)`` and ``control_error`` û − u*(x) ``(B, m)`` at the state it was taken at.

    Args:
        rows: samples to start from (a checkpoint's), ``{key: [array, ...]}``.
        optimum: the problem's :class:`~mwmr_torch.optimal.known.KnownOptimum` (None: none).
    """

    def __init__(self, rows: dict | None = None, optimum=None):
        self.optimum = optimum
        self.rows: dict[str, list] = {k: list(v) for k, v in (rows or {}).items()}
        self.pending: list[Kept] = []
        self._rows_at_once = True
        #: the last :meth:`flush`'s samples stacked as :func:`stack_rows` stacks them, with the
        #: index of the first: ``(first, {key: (n, ...)})`` (None before one, or where it had none)
        self.block: tuple[int, dict] | None = None

    def __len__(self) -> int:
        """Samples taken: recorded ones and kept ones (no arguments)."""
        return len(self.rows.get("t", ())) + len(self.pending)

    def truncate(self, n: int) -> None:
        """Keep the first n samples (evaluate the kept ones first: :meth:`flush`).

        Args:
            n: number of samples to keep.
        """
        if self.pending:
            raise RuntimeError("truncate() with samples still to evaluate: flush() first")
        self.rows = {k: v[:n] for k, v in self.rows.items()}
        self.block = None

    def add(self, t: float, learner: OnlineActorCritic, y: torch.Tensor, compiled=None, defer: bool = False):
        """Evaluate the loop at (t, y) and keep the sample; returns it, or with ``defer`` the
        evaluation's derivative f(t, y) ``(B, D)`` (what the next step starts from).

        Args:
            t: time.
            learner: the closed loop.
            y: joint state ``(B, D)``.
            compiled: the run's compiled evaluation of ``learner`` for a batch of one
                (:func:`~mwmr_torch.solvers.compiled.evaluation_for`), or None (eager).
            defer: keep the evaluation (without its ``dy``) and record it at the next
                :meth:`flush`, with the other kept ones in one conversion (for a right-hand side
                that changes between samples while the basis stays: redrawn points).
        """
        ev = _evaluate(learner, t, y, compiled)
        if defer:
            self._kept_evaluation(Kept(float(t), parts=_parts(learner, y.detach(), copy=True),
                                       ev=dataclasses.replace(ev, dy=None)))
            return ev.dy
        sample = self._sample(learner, ev, _parts(learner, y), np.array(t))
        self._append(sample)
        return sample

    def expect(self, t: float, learner: OnlineActorCritic, y: torch.Tensor) -> None:
        """Keep a sample whose evaluation comes later (:meth:`fill`: from the compiled loop's
        next call, which evaluates its start); one still without it at :meth:`flush` is
        evaluated there, which must come before the right-hand side changes again.

        Args:
            t: time.
            learner: the closed loop.
            y: joint state ``(1, D)`` (kept as it is until the evaluation comes: the engine
                makes a new tensor for every state rather than writing into one).
        """
        if self.pending and self.pending[-1].ev is None:
            raise RuntimeError(f"expect() at t = {t:g} while the sample at t = {self.pending[-1].t:g} still waits "
                               "for its evaluation: fill() or flush() first")
        self._kept_evaluation(Kept(float(t), y=y.detach(), parts=_parts(learner, y.detach(), copy=True)))

    def fill(self, t: float, ev) -> bool:
        """Give the sample kept at ``t`` (:meth:`expect`) its evaluation; returns whether one
        waited for it (a resumed run's first call evaluates a sample recorded before).

        Args:
            t: the time of the evaluation.
            ev: ``f.evaluate`` there (its ``dy`` not needed).
        """
        last = self.pending[-1] if self.pending else None
        if last is None or last.ev is not None or last.t != float(t):
            return False
        last.ev, last.y = ev, None
        return True

    def _kept_evaluation(self, kept: Kept) -> None:
        if self.pending and self.pending[0].parts is None:
            raise RuntimeError("a sample kept with its evaluation while kept states wait: flush() first")
        self.pending.append(kept)

    def keep(self, t: float, y: torch.Tensor) -> None:
        """Keep a state of a batch of one for a later evaluation (:meth:`flush`).

        Args:
            t: time.
            y: joint state ``(1, D)`` (kept as it is until :meth:`flush`).
        """
        if y.shape[0] != 1:
            raise ValueError(f"keep() takes the state of a batch of one, not {tuple(y.shape)}")
        if self.pending and self.pending[0].parts is not None:
            raise RuntimeError("keep() with evaluated samples still to record: flush() first")
        # not copied: the engine makes a new tensor for every state rather than writing into one
        # (a compiled loop's landed states are views of its call's own output)
        self.pending.append(Kept(float(t), y=y.detach()))

    def flush(self, learner: OnlineActorCritic) -> list[dict]:
        """Evaluate the kept states in one batch of rows (each at its own time) and record their
        samples in order; returns those samples.

        Args:
            learner: the closed loop (its right-hand side must not have changed since the
                states were kept, or since the one sample still waiting for its evaluation).
        """
        if not self.pending:
            self.block = None
            return []
        block = self._evaluate_kept(learner) if self.pending[0].parts is None else self._evaluated(learner)
        # as stack_rows stacks rows: time first, then each sample's row of one member (1, ...)
        stacked = {k: v if k == "t" else v[:, None] for k, v in block.items()}
        first = len(self.rows.get("t", ()))
        for k, v in stacked.items():
            self.rows.setdefault(k, []).extend(v)
        self.block = (first, stacked)
        n, self.pending = len(self.pending), []
        return _split(block, n)

    def _evaluate_kept(self, learner: OnlineActorCritic) -> dict:
        """The kept states' samples (:meth:`keep`) as one block of rows (``{key: (n, ...)}``):
        one evaluation of all their rows."""
        ts, ys = [k.t for k in self.pending], [k.y for k in self.pending]
        if self._rows_at_once:
            y = torch.cat(ys)
            t = torch.tensor(ts, dtype=y.dtype, device=y.device).unsqueeze(-1)
            try:
                ev = _evaluate(learner, t, y, rates=False)
                return self._sample(learner, ev, _parts(learner, y), np.array(ts))
            except (TypeError, RuntimeError, ValueError, IndexError):  # a plugin that takes a float time only
                self._rows_at_once = False
        one = [self._sample(learner, _evaluate(learner, t, y, rates=False), _parts(learner, y), np.array([t]))
               for t, y in zip(ts, ys)]
        return {k: np.concatenate([s[k] for s in one]) for k in one[0]}

    def _evaluated(self, learner: OnlineActorCritic) -> dict:
        """The kept evaluations' samples (:meth:`add` with ``defer``, :meth:`expect`) as one
        block of rows; the last one still waiting for its evaluation is evaluated now."""
        if any(k.ev is None for k in self.pending[:-1]):
            raise RuntimeError("a kept sample other than the last still waits for its evaluation")
        last = self.pending[-1]
        if last.ev is None:
            last.ev, last.y = _evaluate(learner, last.t, last.y, rates=False), None
        evs = [k.ev for k in self.pending]
        fields = [f.name for f in dataclasses.fields(evs[0])]
        ev = dataclasses.replace(evs[0], **{  # the fields every one holds (an evaluation made here has no dy)
            k: torch.cat([getattr(e, k) for e in evs]) if all(torch.is_tensor(getattr(e, k)) for e in evs) else None
            for k in fields})
        rows = {k: torch.cat([p.parts[k] for p in self.pending]) for k in self.pending[0].parts}
        return self._sample(learner, ev, rows, np.array([k.t for k in self.pending]))

    def _append(self, sample: dict) -> None:
        self.block = None
        for k, v in sample.items():
            self.rows.setdefault(k, []).append(v)

    def _sample(self, learner: OnlineActorCritic, ev, parts: dict, t: np.ndarray) -> dict:
        x = parts["x"]
        sample = {
            "t": t, "x": x, "xr": parts["xr"], "e": ev.z[:, : learner.task.error_dim],
            "tau": ev.tau, "u": ev.u, "u_hat": ev.u_hat, "delta": ev.delta,
            "sigma_bar": ev.sigma / ev.m2.sqrt().unsqueeze(-1),
            "Wc": parts["Wc"], "Wa": parts["Wa"], "J": parts["J"][:, 0],
        }
        if ev.delta_points is not None:  # RMS Bellman error over the extrapolation points
            sample["delta_points_rms"] = ev.delta_points.pow(2).mean(-1).sqrt()
        if self.optimum is not None:
            V_hat = (learner.basis(ev.z) * sample["Wc"]).sum(-1)
            sample["value_error"] = V_hat - self.optimum.value(x)
            sample["control_error"] = ev.u_hat - self.optimum.control(x)
        return {k: (v.detach().cpu().numpy() if torch.is_tensor(v) else v) for k, v in sample.items()}

    def arrays(self) -> dict[str, np.ndarray]:
        """Stacked samples, time first: ``t`` ``(T,)``, others ``(T, B, ...)`` (no arguments)."""
        return stack_rows(self.rows)

    def stacked(self, lo: int) -> dict[str, np.ndarray]:
        """The samples from ``lo`` on, stacked as :func:`stack_rows` stacks them: the last
        flush's block where that is what they are (not stacked again row by row).

        Args:
            lo: the first sample.
        """
        if self.block is not None and self.block[0] == lo and len(self.block[1]["t"]) == len(self.rows["t"]) - lo:
            return self.block[1]
        return stack_rows(self.rows, lo)


def stack_rows(rows: dict, lo: int = 0, hi: int | None = None) -> dict[str, np.ndarray]:
    """The recorded rows ``lo:hi`` (a :class:`Recorder`'s ``rows``) stacked, time first: ``t``
    ``(n,)``, others ``(n, B, ...)``.

    Args:
        rows: ``{key: [one array per sample, ...]}``.
        lo: the first row.
        hi: the row after the last (None: to the end).
    """
    return {k: np.stack(v[lo:hi]) for k, v in rows.items()}


def summarize(problem: Problem, arrays: dict, status: str, reason: str | None, stats: dict,
              wall: float, member: int = 0) -> dict:
    """The machine-readable summary of one member.

    Keys: ``status`` (completed | diverged | interrupted), ``reason``, ``t_final``,
    ``x_final``, ``critic_weights``, ``actor_weights``, ``weight_gap`` (‖Ŵc − Ŵa‖),
    ``weight_gap_relative`` (/‖Ŵc‖), ``weight_drift`` (relative change of Ŵc and Ŵa over
    the last third), ``basis_exponents``, ``basis_coefficients``, ``error_band`` (per
    axis min/max of the position error over the last third; tracking only),
    ``bellman_error_final``, ``cost`` (∫U dt), ``nfev``, ``n_accepted``, ``n_rejected``,
    ``wall_seconds``, ``versions``.

    Args:
        problem: the built problem.
        arrays: the recorder's arrays.
        status: final status.
        reason: why the run stopped early, if it did.
        stats: solver counters.
        wall: wall-clock seconds.
        member: batch member to summarize.
    """
    L = problem.learner
    t = arrays["t"]
    b = member
    Wc, Wa = arrays["Wc"][:, b], arrays["Wa"][:, b]
    t_final = float(t[-1])
    duration = problem.configs[b]["duration"]
    start = duration * 2 / 3
    window = t >= start - 1e-9
    norm_c = float(np.linalg.norm(Wc[-1]))
    gap = float(np.linalg.norm(Wc[-1] - Wa[-1]))

    def drift(W):
        if t_final < duration - 1e-9 or not window.any():
            return None
        i0 = int(np.argmax(window))
        return float(np.linalg.norm(W[-1] - W[i0]) / max(np.linalg.norm(W[-1]), 1e-300))

    out = {
        "status": status,
        "reason": reason,
        "name": problem.configs[b]["name"],
        "t_final": t_final,
        "x_final": arrays["x"][-1, b].tolist(),
        "critic_weights": Wc[-1].tolist(),
        "actor_weights": Wa[-1].tolist(),
        "weight_gap": gap,
        "weight_gap_relative": gap / norm_c if norm_c > 0 else None,
        "weight_drift": {"from": start, "critic": drift(Wc), "actor": drift(Wa)},
        "bellman_error_final": float(arrays["delta"][-1, b]),
        "cost": float(arrays["J"][-1, b]),
        **stats,
        "wall_seconds": wall,
        "versions": versions(),
    }
    basis = L.basis
    if hasattr(basis, "exponents"):
        out["basis_exponents"] = basis.exponents.tolist()
        out["basis_coefficients"] = basis.coefficients.tolist()
    if L.task.reference_dim:
        k = L.plant.state_dim // 2
        if status == "completed" and window.any():
            e = arrays["e"][window, b, :k]
            out["error_band"] = {"from": start, "min": e.min(0).tolist(), "max": e.max(0).tolist(),
                                 "abs_max": float(np.abs(e).max())}
        else:
            out["error_band"] = None
    return out
