"""Policy iteration by least squares on sampled Bellman errors, offline: what a basis can hold,
apart from how an online law gets there.

For a fixed actor Ŵa the Bellman error (28) at points z_k is affine in the critic weights,
δ_k = r_k + Wᵀσ_k (σ_k = ∇φ(z_k)(F + Gû) − γφ, r_k = λ_M² + eᵀQe + ûᵀRû), so the critic that
evaluates the policy best on the points is one least-squares solve; the greedy policy of that
critic is the next actor (Kleinman's iteration when the plant is linear and φ quadratic).
The points come from the config's own extrapolation sampler (``box``, ``reference`` or
``orbit``), drawn in any number.
"""
from __future__ import annotations

import torch

from ..learning.extrapolation import Extrapolation
from ..learning.learner import OnlineActorCritic


def sample_points(learner: OnlineActorCritic, n: int, seed: int = 0, z: torch.Tensor | None = None) -> torch.Tensor:
    """n points from the learner's extrapolation sampler (its box, its orbit), ``(n, n_z)``.

    Args:
        learner: a built learner with Bellman-error extrapolation.
        n: number of points.
        seed: seed of the draw.
        z: the learner state ``(1, n_z)`` that the ``reference`` sampler draws around (zeros
            by default; the other samplers ignore it).
    """
    ex = learner.extrapolation
    if ex is None:
        raise ValueError("the config has no extrapolation points (critic.extrapolation.points = 0) to sample from")
    many = Extrapolation(n, ex.dim, ex.half_widths, ex.sampler, ex.eta_c2, False, seed, ex.orbit)
    if z is None:
        z = torch.zeros(1, learner.task.z_dim, dtype=ex.half_widths.dtype, device=ex.half_widths.device)
    return many.points(z, learner.task.error_dim)[0]


def evaluate_policy(learner: OnlineActorCritic, points: torch.Tensor, Wa: torch.Tensor) -> tuple[torch.Tensor, float]:
    """The critic weights that minimise Σ_k δ_k² for the actor Ŵa, and the relative residual
    ‖δ‖/‖r‖ left at them.

    Args:
        learner: the built learner (its model, basis, cost).
        points: ``(K, n_z)``.
        Wa: actor weights ``(N,)``.
    """
    K, N = points.shape[0], Wa.shape[-1]
    with torch.no_grad():
        bt = learner.bellman_terms(points, points.new_zeros(K, N), Wa.reshape(1, N).expand(K, -1))
    r = bt.delta                                   # δ at Ŵc = 0: the running cost
    W = torch.linalg.lstsq(bt.sigma, -r.unsqueeze(-1)).solution.squeeze(-1)
    residual = r + bt.sigma @ W
    return W, float(residual.norm() / r.norm())


def policy_iteration(learner: OnlineActorCritic, points: torch.Tensor, Wa: torch.Tensor,
                     iterations: int) -> list[dict]:
    """Evaluate, improve, repeat: Ŵa ← the least-squares critic of Ŵa, ``iterations`` times.

    Args:
        learner: the built learner.
        points: ``(K, n_z)``.
        Wa: the initial (admissible) actor weights ``(N,)``.
        iterations: number of evaluations.

    Returns:
        One ``{"W", "residual"}`` per iteration (W: the critic, the next actor).
    """
    out = []
    for _ in range(iterations):
        Wa, res = evaluate_policy(learner, points, Wa)
        out.append({"W": Wa, "residual": res})
    return out
