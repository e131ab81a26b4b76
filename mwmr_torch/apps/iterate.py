"""``mwmr-torch iterate CONFIG.yaml``: offline policy iteration on the config's basis, to see what
the basis can hold before asking an online law to learn it.

Starting from the config's actor weights ``actor.W0`` (an admissible policy), each iteration
solves the least-squares critic of the current actor on K points of the config's
extrapolation sampler (:mod:`mwmr_torch.analysis.policy_iteration`) and makes it the next
actor; the actors are then rolled out frozen on the config's plant, as one batch, and scored
like ``evaluate`` (J of (14), band; against the LQR for Mecanum tracking). Nothing is learned
online and no run folder is written; ``--out FILE`` keeps the rows as JSON.
"""
from __future__ import annotations

import json
from pathlib import Path

from ..analysis.policy_iteration import policy_iteration, sample_points
from ..engine.problem import build
from .evaluate import lqr_scores, policy_scores_of


def iterate(cfg: dict, iterations: int = 5, points: int = 4000, seed: int = 0, progress=None) -> dict:
    """Policy iteration from ``actor.W0``, each policy scored by a frozen rollout.

    Args:
        cfg: a resolved config with Bellman-error extrapolation (its sampler draws the points).
        iterations: policy evaluations after the initial policy.
        points: K, the points of every evaluation (one draw, shared).
        seed: seed of the draw.
        progress: called with each row once the policies are scored (None: quiet).

    Returns:
        ``{"rows": [{"iteration", "residual", "cost", "band", "status", "ratio"?}], "lqr"?: {...}}``;
        row 0 is the initial policy (its residual is None).
    """
    problem = build(cfg)
    L = problem.learner
    T = float(cfg["duration"])
    mecanum = cfg["plant"]["kind"] == "mecanum3" and cfg["task"]["kind"] == "tracking"
    out = {"duration": T, "points": points, "rows": []}
    if mecanum:
        out["lqr"] = {k: v for k, v in lqr_scores(problem, T).items() if k != "P"}

    Wa = L.actor.W.reshape(-1).clone()
    pts = sample_points(L, points, seed, L.task.z(problem.y0[:1, L.slices["x"]], problem.y0[:1, L.slices["xr"]]))
    policies = [(0, Wa, None)] + [(i, step["W"], step["residual"])
                                  for i, step in enumerate(policy_iteration(L, pts, Wa, iterations), 1)]
    # every policy's rollout in one batch (each row its own steps: the numbers of one alone)
    for (i, _, residual), scores in zip(policies, policy_scores_of(problem, [W for _, W, _ in policies], T)):
        row = {"iteration": i, "residual": residual, **scores}
        if mecanum:
            row["ratio"] = row["cost"] / out["lqr"]["cost"]
        out["rows"].append(row)
        if progress:
            progress(row)
    return out


def write(out: dict, path: str | Path) -> None:
    """The rows as JSON.

    Args:
        out: :func:`iterate`'s result.
        path: the file.
    """
    Path(path).write_text(json.dumps(out, indent=2))


__all__ = ["iterate", "write"]
