"""Adaptive Dormand–Prince 5(4) with error-per-step control (Hairer, Nørsett & Wanner,
Solving ODEs I, §II.4–II.5): the same tableau as MATLAB's ode45 and SciPy's RK45."""
from __future__ import annotations

import math
import warnings

import torch

from .base import RHS, Solver, SolverState, StateBlowUp, StepSizeUnderflow, check_compile, remaining
from .controller import IntegralController, scaled_rms
from .dense import DOPRI5_DENSE, DenseStep
from .tableau import Tableau

_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0)
_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
_B5 = _A[6] + (0.0,)
# difference between the 5th- and the embedded 4th-order weights
_E = (71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40)
DOPRI5 = Tableau("dopri5", a=_A, b=_B5, c=_C, e=_E, fsal=True, dense=DOPRI5_DENSE)


class Dopri5(Solver):
    """Dormand–Prince 5(4), first-same-as-last, with an integral step-size controller.

    The error of a step is the RMS over each batch member's state of
    (y₅ − y₄)/(atol + rtol·max(|y|, |y_new|)). With ``step_size="per_member"`` (the
    default) every member of a batch has its own step size and time grid, exactly the steps
    it would take alone (:mod:`~mwmr_torch.solvers.per_member`); with ``"shared"`` the error
    is maximised over the batch and one time grid serves every member. A batch of one steps
    the same either way.

    Args:
        rtol: relative tolerance, > 0.
        atol: absolute tolerance, > 0.
        dt: first step to try; chosen automatically (Hairer's rule) when None.
        max_step: largest step allowed.
        min_step: a step below this raises :class:`StepSizeUnderflow`.
        safety: safety factor of the step-size controller
            (:class:`~mwmr_torch.solvers.controller.IntegralController`).
        min_factor: smallest step-size ratio per step.
        max_factor: largest step-size ratio per step.
        compile: ``"auto"``, ``True``, ``False`` or ``"cached"``. A batch of one runs through the compiled
            stepping loop (:mod:`~mwmr_torch.solvers.compiled`: a whole logging interval per
            call, cached on disk per structure; :func:`~mwmr_torch.solvers.compiled.loop_for` says when ``"auto"``
            compiles it). A larger batch with ``True`` traces one whole trial step with
            ``torch.compile`` (per member, or shared). Either falls back to eager stepping,
            with a warning, where compiling fails (no C++ compiler, say).
        step_size: ``"per_member"`` or ``"shared"``.
    """

    order = 5

    def __init__(self, rtol: float = 1e-6, atol: float = 1e-8, dt: float | None = None,
                 max_step: float = math.inf, min_step: float = 1e-10, safety: float = 0.9,
                 min_factor: float = 0.2, max_factor: float = 10.0, compile: bool | str = "auto",
                 step_size: str = "per_member"):
        super().__init__()
        if step_size not in STEP_SIZES:
            raise ValueError(f"step_size must be one of {', '.join(STEP_SIZES)}, got {step_size!r}")
        self.step_size = step_size
        for name, v in (("rtol", rtol), ("atol", atol), ("max_step", max_step)):
            if not v > 0:
                raise ValueError(f"{name} must be positive, got {v}")
        self.rtol, self.atol, self.dt0 = float(rtol), float(atol), dt
        self.max_step, self.min_step = float(max_step), float(min_step)
        self.controller = IntegralController(self.order, safety, min_factor, max_factor, max_step)
        self.compile = check_compile(compile)
        self._compiled = {}  # (kind, id(f)) -> (f, compiled function)

    def member_norms(self, err: torch.Tensor, y0: torch.Tensor, y1: torch.Tensor) -> torch.Tensor:
        """Scaled RMS error of each member, ``(B,)``.

        Args:
            err: local error estimate ``(B, D)``.
            y0: state at the start of the step ``(B, D)``.
            y1: state at its end ``(B, D)``.
        """
        return scaled_rms(err, y0, y1, self.rtol, self.atol)

    def init(self, f: RHS, t0: float, y0: torch.Tensor) -> SolverState:
        """Evaluate f at t0 and pick the first step.

        Args:
            f: right-hand side.
            t0: initial time.
            y0: initial state ``(B, D)``.
        """
        f0 = f(t0, y0)
        state = SolverState(t=float(t0), y=y0, dt=0.0, f=f0)
        state.stats.nfev += 1
        if self.dt0 is not None:
            state.dt = min(float(self.dt0), self.max_step)
            return state
        per_member = self.per_member(y0)
        h = self._first_step(f, t0, y0, f0, per_member)
        state.stats.nfev += 1
        if per_member:
            state.member_nfev = torch.full((y0.shape[0],), 2, dtype=torch.long, device=y0.device)
            state.dt = h.to(y0.dtype)
        else:
            state.dt = float(h)
        return state

    def _first_step(self, f: RHS, t0: float, y0: torch.Tensor, f0: torch.Tensor, per_member: bool):
        """Hairer's starting-step rule (Solving ODEs I, §II.4), on each member's norms
        ``(B, 1)`` or on the batch's largest ``(1, 1)``; in float64, non-finite norms as inf.
        Returns the first step, ``(B, 1)`` or ``(1, 1)``."""
        zero = torch.zeros_like(y0)

        def norm(e):
            n = self.member_norms(e, zero, y0).to(torch.float64).unsqueeze(-1)
            n = n if per_member else n.max().reshape(1, 1)
            return torch.where(torch.isnan(n), math.inf, n)

        d0, d1 = norm(y0), norm(f0)
        h0 = torch.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / d1)
        h0 = torch.where(torch.isfinite(h0) & (h0 > 0), h0, 1e-6)  # an overflowing start: let the step control decide
        t1 = t0 + h0.to(y0.dtype) if per_member else t0 + float(h0)
        f1 = f(t1, y0 + h0.to(y0.dtype) * f0)
        d2 = norm(f1 - f0) / h0
        d12 = torch.maximum(d1, d2)
        h1 = torch.where(d12 <= 1e-15, (h0 * 1e-3).clamp(min=1e-6), (0.01 / d12) ** (1 / self.order))
        return torch.minimum(torch.minimum(100 * h0, h1), torch.full_like(h0, self.max_step))

    def per_member(self, y: torch.Tensor) -> bool:
        """Whether a batch steps member by member (``step_size="per_member"`` and B > 1).

        Args:
            y: the batch's states ``(B, D)``.
        """
        return self.step_size == "per_member" and y.shape[0] > 1

    def attempt(self, f: RHS, t, h, y: torch.Tensor, k1: torch.Tensor, per_member: bool = False,
                dense: bool = False):
        """One trial step from (t, y) of size h, branch-free (so it compiles as one graph).

        Args:
            f: right-hand side.
            t: time (float, 0-d tensor, or ``(B, 1)`` per member).
            h: step size (same kind as t).
            y: state ``(B, D)``.
            k1: f(t, y).
            per_member: return each member's error ``(B,)`` instead of the batch's maximum.
            dense: also return the step's stages ``(7, B, D)``, its interpolant's
                (:class:`~mwmr_torch.solvers.dense.DenseStep`).

        Returns:
            (5th-order solution, its derivative (FSAL), scaled RMS error: a 0-d tensor, or
            ``(B,)`` with ``per_member``), and the stages with ``dense``.
        """
        ks = [k1]
        for i in range(1, 7):
            yi = y + h * sum(a * k for a, k in zip(_A[i], ks) if a)
            ks.append(f(t + _C[i] * h, yi))
        err = h * sum(e * k for e, k in zip(_E, ks) if e)
        norms = self.member_norms(err, y, yi)
        out = yi, ks[6], (norms if per_member else norms.max())
        return (*out, torch.stack(ks)) if dense else out

    tableau = DOPRI5

    def _trial(self, f: RHS, t: float, h: float, y: torch.Tensor, k1: torch.Tensor, dense: bool = False):
        if self.compile is not True:
            return self.attempt(f, t, h, y, k1, dense=dense)
        fn = self._compiled_fn(("shared", dense), f, lambda t_, h_, y_, k_: self.attempt(f, t_, h_, y_, k_, dense=dense), y)
        return self._call(fn, lambda: self.attempt(f, t, h, y, k1, dense=dense),
                          torch.tensor(t, dtype=y.dtype, device=y.device), torch.tensor(h, dtype=y.dtype, device=y.device),
                          y, k1)

    def compiled_member_step(self, f: RHS, guard=None):
        """The per-member trial step and controller
        (:func:`~mwmr_torch.solvers.per_member.controlled_attempt`) as one function of
        ``(t, h, y, k1, rejected, counts, t_end, tensors[, t_cross])``: compiled once for every
        batch size when ``compile`` is on (the row count marked dynamic), else eager.

        Args:
            f: right-hand side.
            guard: ``(lead, blowup)`` of the in-step divergence check, or None.
        """
        from .per_member import controlled_attempt

        def eager(*args):
            return controlled_attempt(self, f, *args, guard=guard)

        def step(*args):
            if self.compile is not True:
                return eager(*args)
            fn = self._compiled_fn(("member", guard, len(args)), f, eager, args[2])
            for x in (*args[:7], *(args[7] or {}).values(), *args[8:]):  # the rows: a dynamic size, floats kept constant
                torch._dynamo.mark_dynamic(x, 0)
            return self._call(fn, lambda: eager(*args), *args)
        return step

    def _compiled_fn(self, kind: str, f: RHS, fn, y: torch.Tensor):
        entry = self._compiled.get((kind, id(f)))
        if entry is None or entry[0] is not f:
            if isinstance(f, torch.nn.Module):
                from ..bases import traced
                try:
                    traced.keep(f, y.dtype, y.device)  # autograd's ∇φ as aten, for the lazy trace
                except traced.BasisTraceError as exc:  # as a compiler failure (_call): eager from here on
                    warnings.warn(f"torch.compile failed ({exc}); stepping eagerly", RuntimeWarning, stacklevel=4)
                    self.compile = False
                    self._compiled.clear()
                    return fn
            entry = (f, torch.compile(fn, fullgraph=True, dynamic=False, options=_compile_options(y)))
            self._compiled[(kind, id(f))] = entry
        return entry[1]

    def _call(self, fn, eager, *args):
        try:
            return fn(*args)
        except Exception as exc:  # noqa: BLE001 - any compiler failure: step eagerly instead
            if not _is_compile_failure(exc):
                raise
            warnings.warn(f"torch.compile failed ({type(exc).__name__}: {str(exc).splitlines()[0][:200]}); "
                          "stepping eagerly", RuntimeWarning, stacklevel=4)
            self.compile = False
            self._compiled.clear()
            return eager()

    def advance(self, f: RHS, state: SolverState, t_end: float, monitor=None) -> SolverState:
        """Step until ``t_end`` is reached exactly; per member for a batch with
        ``step_size="per_member"`` (then ``monitor`` is called once, at ``t_end``).

        Args:
            f: right-hand side.
            state: current state.
            t_end: time to reach.
            monitor: optional ``monitor(state) -> str | None``; a returned reason stops the
                integration with :class:`StateBlowUp`.
        """
        if not self.per_member(state.y):
            return super().advance(f, state, t_end, monitor)
        from .per_member import advance_members

        state = advance_members(self, f, state, [t_end])
        if monitor is not None:
            reason = monitor(state)
            if reason:
                raise StateBlowUp(state.t, reason)
        return state

    def advance_through(self, f: RHS, state: SolverState, times, guard=None,
                        step=None, dense: bool = False) -> tuple[SolverState, torch.Tensor]:
        """Land on each of ``times`` in turn and return the state at every one of them; with
        per-member steps, each member runs through the times without waiting for the others
        (:func:`~mwmr_torch.solvers.per_member.advance_members`).

        Args:
            f: right-hand side.
            state: current state.
            times: increasing times after ``state.t``.
            guard: optional ``(lead, blowup)``: per-member stepping judges every accepted
                state and stops a bad member at that step (see
                :func:`~mwmr_torch.solvers.per_member.advance_members`).
            step: the per-member step to use instead of :meth:`compiled_member_step` (the
                compiled loop's :func:`~mwmr_torch.solvers.compiled.member_step`), or None.
            dense: land on the last time only; the states at the others come from each
                step's dense output (:mod:`~mwmr_torch.solvers.dense`).

        Returns:
            (state at the last time, states at the times ``(len(times), B, D)``).
        """
        if not self.per_member(state.y):
            kept = []
            for t in times:
                while state.t < t:
                    state = self.step(f, state, times[-1] if dense else t, dense=dense)
                kept.append(state.y if state.t == t else state.dense(t))
            return state, torch.stack(kept)
        from .per_member import advance_members

        return advance_members(self, f, state, times, keep=True, guard=guard, step=step, dense=dense)

    def step(self, f: RHS, state: SolverState, t_stop: float, dense: bool = False) -> SolverState:
        """One accepted step (retrying smaller ones after rejections), shared by the batch.

        Args:
            f: right-hand side.
            state: current state (``f`` holds dy/dt at ``t``).
            t_stop: time not to step past.
            dense: keep the accepted step's interpolant in ``state.dense``
                (:class:`~mwmr_torch.solvers.dense.DenseStep`).
        """
        t, y, k1 = state.t, state.y, state.f
        if k1 is None:  # not kept: a sample changed the right-hand side since it was evaluated
            k1, state.f = (f(t, y),) * 2
            state.stats.nfev += 1
        dt = float(state.dt.min()) if isinstance(state.dt, torch.Tensor) else state.dt  # one step for all
        rejected = False
        while True:
            if dt < self.min_step:
                raise StepSizeUnderflow(t, dt)
            h, t_new = remaining(t, dt, t_stop)
            y_new, k7, norm, *K = self._trial(f, t, h, y, k1, dense)
            state.stats.nfev += 6
            ok, h_next = self.controller.accept(float(norm), h, dt, rejected)  # the one host read per trial
            if ok:
                state.dt = h_next
                if dense:
                    state.dense = DenseStep(t, h, y, K[0])
                state.t, state.y, state.f = t_new, y_new, k7
                state.stats.n_accepted += 1
                return state
            state.stats.n_rejected += 1
            rejected, dt = True, h_next


STEP_SIZES = ("per_member", "shared")


def _compile_options(y: torch.Tensor) -> dict:
    """Inductor settings for small, latency-bound graphs: a C++ wrapper (no Python per
    kernel), pooled buffers, small matmuls fused into loops, and one thread for small
    batches (OpenMP start-up costs more than it saves below ~10⁵ state entries)."""
    opts = {"cpp_wrapper": True, "memory_planning": True,
            "post_grad_fusion_options": {"decompose_mm_pass": {"cpu_max_first_dimension_decomposition": 4096,
                                                               "cpu_max_other_dimension_decomposition": 2048}}}
    if y.numel() < 100_000:
        opts["cpp.threads"] = 1
    return opts


def _is_compile_failure(exc: Exception) -> bool:
    """Errors raised by the compiler stack itself (dynamo, inductor, the C++ toolchain)."""
    mod = type(exc).__module__ or ""
    return mod.startswith(("torch._dynamo", "torch._inductor", "torch.fx")) or "Compile" in type(exc).__name__
