"""``mwmr-torch optimum CONFIG``: the optimal cost J*_T(x0) of a config's problem, computed.

The problem's plant (with its slip), task, cost and x0 go to
:func:`~mwmr_torch.optimal.direct.direct_optimum` (direct single shooting: the LQR of the
linearization plus a piecewise-linear input on an RK4 grid, L-BFGS, checked on two grids).
The horizon T is ``--horizon`` or the config's duration. Results are cached per problem in
``$MWMR_TORCH_CACHE/optima/`` (default ``~/.cache/mwmr_torch/optima``), keyed by the config's
plant, task and cost sections, the horizon, the step, and the sources of the method, the plant
and the task classes; deleting the folder is safe.
"""
from __future__ import annotations

import hashlib
import inspect
import json
from pathlib import Path
from typing import Callable

import torch

from ..core.atomic import atomic_write
from ..engine.problem import build
from ..optimal.direct import direct_optimum
from ..solvers.compiled import cache_root


def optima_dir() -> Path:
    """Where computed optima are kept: ``$MWMR_TORCH_CACHE/optima`` (default
    ``~/.cache/mwmr_torch/optima``); no arguments."""
    return cache_root() / "optima"


def _source(obj) -> str:
    try:
        return inspect.getsource(obj if inspect.isclass(obj) or inspect.ismodule(obj) else type(obj))
    except (OSError, TypeError):
        return type(obj).__qualname__


def cache_key(problem, horizon: float, dt: float | None) -> str:
    """The cache key of a problem's computed optimum (the module's rule).

    Args:
        problem: the built problem.
        horizon: T (s).
        dt: the asked step (None: the default rule).
    """
    from ..optimal import direct

    cfg = problem.configs[0]
    L = problem.learner
    parts = {"plant": cfg["plant"], "task": cfg["task"], "cost": cfg["cost"], "horizon": float(horizon),
             "dt": dt, "dtype": "float64"}
    text = json.dumps(parts, sort_keys=True, default=str) + _source(direct) + _source(L.plant) + _source(L.task)
    ref = getattr(L.task, "reference", None)
    if ref is not None:
        text += _source(ref)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def computed_optimum(problem, horizon: float | None = None, dt: float | None = None, cache: bool = True,
                     progress: Callable[[str], None] | None = None) -> dict:
    """J*_T(x0) of a built problem (member 0), from the cache or computed and cached.

    Args:
        problem: the built problem.
        horizon: T (s); the config's duration by default.
        dt: the fine grid's step (None: the method's rule).
        cache: read and write the cache.
        progress: called with progress lines (None: silent).

    Returns:
        :meth:`DirectOptimum.to_json` with ``known`` (V*(x0) where the problem has a known
        optimum, else None), ``config`` (the config's name) and ``cached`` (whether it came
        from the cache).

    Raises:
        ValueError: a horizon or step that is not positive.
    """
    cfg = problem.configs[0]
    if problem.y0.dtype != torch.float64 or problem.y0.device.type != "cpu":
        problem = build(dict(cfg, dtype="float64", device="cpu"))  # the optimum is computed in float64 on the CPU
    T = float(cfg["duration"] if horizon is None else horizon)
    if not T > 0:
        raise ValueError(f"--horizon must be positive, got {T:g}")
    if dt is not None and not dt > 0:
        raise ValueError(f"--dt must be positive, got {dt:g}")
    path = optima_dir() / f"{cache_key(problem, T, dt)}.json"
    if cache and path.exists():
        try:
            return dict(json.loads(path.read_text()), cached=True)
        except ValueError:
            pass  # a damaged entry is computed again
    L = problem.learner
    n, nr = L.plant.state_dim, L.task.reference_dim
    result = direct_optimum(L.plant, L.task, L.cost, problem.y0[:1, : n + nr], T, dt, progress=progress)
    out = result.to_json()
    if problem.optimum is not None:
        out["known"] = float(problem.optimum.value(problem.y0[:1, :n]).reshape(-1)[0])
    out["config"] = cfg.get("name", "")
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda f: f.write(json.dumps(out, indent=2)), binary=False)
    return dict(out, cached=False)


def optimum(config: str, horizon: float | None = None, overrides: list[str] | None = None, dt: float | None = None,
            cache: bool = True, progress: Callable[[str], None] | None = None) -> dict:
    """``mwmr-torch optimum``: load a config (with ``--set`` overrides) and compute its optimum.

    Args:
        config: YAML config path.
        horizon: T (s); the config's duration by default.
        overrides: ``KEY.PATH=VALUE`` strings.
        dt: the fine grid's step (None: the method's rule).
        cache: read and write the cache.
        progress: called with progress lines.

    Returns:
        As :func:`computed_optimum`.
    """
    from ..core.config import load

    cfg = load(config, overrides or [])
    return computed_optimum(build(dict(cfg, dtype="float64", device="cpu")), horizon, dt, cache, progress)


__all__ = ["cache_key", "computed_optimum", "optima_dir", "optimum"]
