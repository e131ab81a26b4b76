"""Adaptive Dormand–Prince 5(4) with error-per-step control (Hairer, Nørsett & Wanner,
Solving ODEs I, §II.4–II.5): the same tableau as MATLAB's ode45 and SciPy's RK45."""
from __future__ import annotations

import math
import warnings

import torch

from .base import RHS, Solver, SolverState, StepSizeUnderflow, remaining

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


class Dopri5(Solver):
    """Dormand–Prince 5(4), first-same-as-last, with an integral step-size controller.

    The error of a step is the RMS over each batch member's state of
    (y₅ − y₄)/(atol + rtol·max(|y|, |y_new|)), maximised over the batch: every member
    shares the step, so one time grid serves the whole batch.

    Args:
        rtol: relative tolerance, > 0.
        atol: absolute tolerance, > 0.
        dt: first step to try; chosen automatically (Hairer's rule) when None.
        max_step: largest step allowed.
        min_step: a step below this raises :class:`StepSizeUnderflow`.
        safety: safety factor of the controller.
        min_factor: smallest step-size ratio per step.
        max_factor: largest step-size ratio per step.
        compile: trace one whole trial step (six right-hand sides, the update and the error
            norm) with ``torch.compile`` into one C++ kernel; pays on long runs of small
            batches (about 40 s to compile the paper problem cold, a few seconds from the
            on-disk cache; per step ~15× faster than eager at B = 1). Falls back to eager
            stepping, with a warning, where compiling fails (no C++ compiler, say).
    """

    order = 5

    def __init__(self, rtol: float = 1e-6, atol: float = 1e-8, dt: float | None = None,
                 max_step: float = math.inf, min_step: float = 1e-10, safety: float = 0.9,
                 min_factor: float = 0.2, max_factor: float = 10.0, compile: bool = False):
        super().__init__()
        for name, v in (("rtol", rtol), ("atol", atol), ("max_step", max_step)):
            if not v > 0:
                raise ValueError(f"{name} must be positive, got {v}")
        self.rtol, self.atol, self.dt0 = float(rtol), float(atol), dt
        self.max_step, self.min_step = float(max_step), float(min_step)
        self.safety, self.min_factor, self.max_factor = safety, min_factor, max_factor
        self.compile = bool(compile)
        self._compiled = {}  # id(f) -> (f, compiled trial step)

    def error_norm(self, err: torch.Tensor, y0: torch.Tensor, y1: torch.Tensor) -> float:
        """Scaled RMS error, maximised over the batch (inf when not finite).

        Args:
            err: local error estimate ``(B, D)``.
            y0: state at the start of the step ``(B, D)``.
            y1: state at its end ``(B, D)``.
        """
        scale = self.atol + self.rtol * torch.maximum(y0.abs(), y1.abs())
        e = float((err / scale).pow(2).mean(-1).max().sqrt())
        return e if math.isfinite(e) else math.inf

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
        zero = torch.zeros_like(y0)
        d0, d1 = self.error_norm(y0, zero, y0), self.error_norm(f0, zero, y0)
        h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
        if not (math.isfinite(h0) and h0 > 0):  # an overflowing start: let the step control decide
            h0 = 1e-6
        f1 = f(t0 + h0, y0 + h0 * f0)
        state.stats.nfev += 1
        d2 = self.error_norm(f1 - f0, zero, y0) / h0
        h1 = max(1e-6, h0 * 1e-3) if max(d1, d2) <= 1e-15 else (0.01 / max(d1, d2)) ** (1 / self.order)
        state.dt = min(100 * h0, h1, self.max_step)
        return state

    def attempt(self, f: RHS, t, h, y: torch.Tensor, k1: torch.Tensor):
        """One trial step from (t, y) of size h, branch-free (so it compiles as one graph).

        Args:
            f: right-hand side.
            t: time (float, or 0-d tensor when compiled).
            h: step size (same kind as t).
            y: state ``(B, D)``.
            k1: f(t, y).

        Returns:
            (5th-order solution, its derivative (FSAL), scaled RMS error as a 0-d tensor).
        """
        ks = [k1]
        for i in range(1, 7):
            yi = y + h * sum(a * k for a, k in zip(_A[i], ks) if a)
            ks.append(f(t + _C[i] * h, yi))
        err = h * sum(e * k for e, k in zip(_E, ks) if e)
        scale = self.atol + self.rtol * torch.maximum(y.abs(), yi.abs())
        return yi, ks[6], (err / scale).pow(2).mean(-1).max().sqrt()

    def _trial(self, f: RHS, t: float, h: float, y: torch.Tensor, k1: torch.Tensor):
        if not self.compile:
            return self.attempt(f, t, h, y, k1)
        entry = self._compiled.get(id(f))
        if entry is None or entry[0] is not f:
            entry = (f, torch.compile(lambda t_, h_, y_, k_: self.attempt(f, t_, h_, y_, k_),
                                      fullgraph=True, dynamic=False, options=_compile_options(y)))
            self._compiled[id(f)] = entry
        tt = torch.tensor(t, dtype=y.dtype)
        try:
            return entry[1](tt, torch.tensor(h, dtype=y.dtype), y, k1)
        except Exception as exc:  # noqa: BLE001 - any compiler failure: step eagerly instead
            if not _is_compile_failure(exc):
                raise
            warnings.warn(f"torch.compile failed ({type(exc).__name__}: {str(exc).splitlines()[0][:200]}); "
                          "stepping eagerly", RuntimeWarning, stacklevel=3)
            self.compile = False
            self._compiled.clear()
            return self.attempt(f, t, h, y, k1)

    def step(self, f: RHS, state: SolverState, t_stop: float) -> SolverState:
        """One accepted step (retrying smaller ones after rejections).

        Args:
            f: right-hand side.
            state: current state (``f`` holds dy/dt at ``t``).
            t_stop: time not to step past.
        """
        t, y, k1 = state.t, state.y, state.f
        dt = state.dt
        rejected = False
        while True:
            if dt < self.min_step:
                raise StepSizeUnderflow(t, dt)
            h, t_new = remaining(t, dt, t_stop)
            y_new, k7, norm = self._trial(f, t, h, y, k1)
            state.stats.nfev += 6
            norm = float(norm)  # the one host read per trial: the controller needs it
            norm = norm if math.isfinite(norm) else math.inf
            if norm <= 1.0:
                factor = self.max_factor if norm == 0 else min(self.max_factor, max(self.min_factor, self.safety * norm ** (-1 / self.order)))
                if rejected:
                    factor = min(factor, 1.0)
                # a step shortened to land on t_stop must not shrink the next one
                state.dt = min(self.max_step, max(dt, h * factor) if h < dt else h * factor)
                state.t, state.y, state.f = t_new, y_new, k7
                state.stats.n_accepted += 1
                return state
            state.stats.n_rejected += 1
            rejected = True
            factor = self.min_factor if not math.isfinite(norm) else max(self.min_factor, self.safety * norm ** (-1 / self.order))
            dt = h * factor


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
