"""The extrapolation points of a config (:class:`~mwmr_torch.learning.extrapolation.Extrapolation`:
their number, box, sampler, gains) and the reference orbit the ``orbit`` sampler draws from.
"""
from __future__ import annotations

import math

import torch

from ..core.config import ConfigError
from ..core.values import DTYPE, vector
from ..learning.extrapolation import Extrapolation
from ..solvers import RK4


def build_extrapolation(cfg: dict, task, eta_c2=None) -> Extrapolation | None:
    """The Bellman-error extrapolation points of a config (None when ``points`` is 0).

    Args:
        cfg: validated config.
        task: the built task (for n_z and the error dimension).
        eta_c2: the gain η_c2 of each batch member, ``(B,)`` (None: the config's).
    """
    ex = cfg["critic"]["extrapolation"]
    if not ex["points"]:
        return None
    dim = task.z_dim if ex["sampler"] in ("box", "grid") else task.error_dim
    if ex["sampler"] == "grid" and round(ex["points"] ** (1 / dim)) ** dim != ex["points"]:
        raise ConfigError("critic.extrapolation.points", f"the grid sampler needs k**{dim} points (k per axis), "
                                                         f"got {ex['points']}")
    widths = vector(ex["box"], dim, "critic.extrapolation.box")
    if not bool((widths > 0).all()) or not bool(torch.isfinite(widths).all()):
        raise ConfigError("critic.extrapolation.box", "half-widths must be positive and finite")
    orbit = None
    if ex["sampler"] == "orbit":
        if not task.reference_dim:
            raise ConfigError("critic.extrapolation.sampler", "orbit draws reference states: it needs a tracking task")
        orbit = reference_orbit(task.reference, float(cfg["duration"]))
    if not ex["forgetting"] < 1:
        raise ConfigError("critic.extrapolation.forgetting", f"must be in [0, 1), got {ex['forgetting']}")
    spread = ex["spread"]
    if spread["dbar"] is not None and ex["sampler"] != "state":
        raise ConfigError("critic.extrapolation.spread.dbar", "scales the points of the state sampler only")
    eta_c2 = ex["eta_c2"] if eta_c2 is None else eta_c2
    return Extrapolation(ex["points"], dim, widths, ex["sampler"], eta_c2, ex["resample"], cfg["seed"], orbit,
                         ex["forgetting"], None if spread["dbar"] is None else (spread["dbar"], spread["v2"]))


def reference_orbit(reference, duration: float, every: float = 0.05) -> torch.Tensor:
    """The reference's states x_r(t) on a grid over [0, duration] (RK4 at ``every`` s, any
    reference that has ``h`` and ``initial_state``), ``(M, n_r)``.

    Args:
        reference: the task's reference.
        duration: the run's duration.
        every: grid step (s).
    """
    steps = max(1, int(math.ceil(duration / every)))
    dt = duration / steps
    solver = RK4(dt)

    def h(t, y):
        return reference.h(y)

    with torch.no_grad():
        st = solver.init(h, 0.0, reference.initial_state().to(DTYPE).reshape(1, -1))
        rows = [st.y]
        for k in range(1, steps + 1):  # once, at build time
            st = solver.step(h, st, k * dt)
            rows.append(st.y)
    return torch.cat(rows)
