"""The recorder: samples of the closed loop at the logging times, and the machine-readable
summary of a member made from them."""
from __future__ import annotations

import numpy as np
import torch

from ..engine.problem import Problem
from ..learning.learner import OnlineActorCritic
from .rundir import versions


class Recorder:
    """Samples of the closed loop at the logging times (batched, stored as numpy).

    Args:
        rows: samples to start from (a checkpoint's), ``{key: [array, ...]}``.
    """

    def __init__(self, rows: dict | None = None):
        self.rows: dict[str, list] = {k: list(v) for k, v in (rows or {}).items()}

    def truncate(self, n: int) -> None:
        """Keep the first n samples.

        Args:
            n: number of samples to keep.
        """
        self.rows = {k: v[:n] for k, v in self.rows.items()}

    def add(self, t: float, learner: OnlineActorCritic, y: torch.Tensor) -> dict:
        """Evaluate the loop at (t, y) and keep the sample.

        Args:
            t: time.
            learner: the closed loop.
            y: joint state ``(B, D)``.
        """
        ev = learner.evaluate(t, y)
        x, xr = learner.unpack(y, "x"), learner.unpack(y, "xr")
        sample = {
            "t": np.array(t), "x": x, "xr": xr, "e": ev.z[:, : learner.task.error_dim],
            "tau": ev.tau, "u": ev.u, "u_hat": ev.u_hat, "delta": ev.delta,
            "sigma_bar": ev.sigma / ev.m2.sqrt().unsqueeze(-1),
            "Wc": learner.unpack(y, "Wc"), "Wa": learner.unpack(y, "Wa"), "J": learner.unpack(y, "J")[:, 0],
        }
        if ev.delta_points is not None:  # RMS Bellman error over the extrapolation points
            sample["delta_points_rms"] = ev.delta_points.pow(2).mean(-1).sqrt()
        sample = {k: (v.detach().cpu().numpy() if torch.is_tensor(v) else v) for k, v in sample.items()}
        for k, v in sample.items():
            self.rows.setdefault(k, []).append(v)
        return sample

    def arrays(self) -> dict[str, np.ndarray]:
        """Stacked samples, time first: ``t`` ``(T,)``, others ``(T, B, ...)`` (no arguments)."""
        return {k: np.stack(v) for k, v in self.rows.items()}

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
