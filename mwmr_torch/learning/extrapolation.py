"""Bellman-error extrapolation (Kamalapurkar, Walters & Dixon 2016, the paper's [24]).

Besides the Bellman error δ on the trajectory, the critic learns from δ evaluated with the
learner's model at K sampled points z_k, where no excitation of the plant is needed:

    δ_k = r(z_k, û_k) + Ŵcᵀσ_k,   σ_k = ∇φ(z_k)(F(z_k) + G(z_k)û_k) − γφ(z_k),   û_k = û(z_k)

and each law adds its own term averaged over the points with gain η_c2 (see
:meth:`~mwmr_torch.learning.laws.CriticLaw.extrapolated`, :meth:`~mwmr_torch.learning.laws.ActorLaw.extrapolated`).

Samplers (``critic.extrapolation.sampler``):

* ``box``: z_k uniform in the box |z_j| ≤ b_j around the origin of z.
* ``reference``: z_k = (e_k, x_r(t)) with e_k uniform in |e_j| ≤ b_j: points around the
  reference state each member is at (regulation: the same as ``box``).

Points are drawn once from ``seed`` (``resample: false``) or redrawn at every logging time
from (seed, logging index) (``resample: true``), so a resumed run draws the same points.
"""
from __future__ import annotations

import torch
from torch import nn


class Extrapolation(nn.Module):
    """The sampled points and their gain.

    Args:
        points: K ≥ 1.
        dim: coordinates sampled (n_z for ``box``, the error dimension for ``reference``).
        half_widths: ``(dim,)`` box half-widths b.
        sampler: ``"box"`` or ``"reference"``.
        eta_c2: the extrapolation gain η_c2 ≥ 0.
        resample: redraw the points at every logging time.
        seed: seed of the draws.
    """

    def __init__(self, points: int, dim: int, half_widths: torch.Tensor, sampler: str = "box",
                 eta_c2: float = 1.0, resample: bool = False, seed: int = 0):
        super().__init__()
        if sampler not in ("box", "reference"):
            raise ValueError(f"unknown extrapolation sampler {sampler!r}")
        self.K, self.dim, self.sampler = int(points), int(dim), sampler
        self.eta_c2, self.resample, self.seed = float(eta_c2), bool(resample), int(seed)
        self.register_buffer("half_widths", torch.as_tensor(half_widths, dtype=torch.float64).reshape(dim))
        self.register_buffer("unit", self.draw(0))

    def draw(self, index: int) -> torch.Tensor:
        """Unit samples in [−1, 1]^dim for logging index ``index``, ``(K, dim)``.

        Args:
            index: the logging index (0 for fixed points).
        """
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + index)
        unit = 2 * torch.rand(self.K, self.dim, generator=g, dtype=torch.float64) - 1
        return unit.to(self.half_widths)  # drawn on the CPU in float64: the same points on any device

    def at_log_time(self, index: int) -> bool:
        """Redraw the points for logging index ``index`` when resampling; True if they changed.

        Args:
            index: the logging index.
        """
        if not self.resample:
            return False
        self.unit.copy_(self.draw(index))
        return True

    def points(self, z: torch.Tensor, error_dim: int) -> torch.Tensor:
        """The K points of every member, ``(B, K, n_z)``.

        Args:
            z: the members' current learner states ``(B, n_z)`` (for ``reference``).
            error_dim: n_e, the leading error coordinates of z.
        """
        offsets = self.unit * self.half_widths                     # (K, dim)
        B = z.shape[0]
        if self.sampler == "box":
            return offsets.to(z.dtype).expand(B, -1, -1)
        rest = z[:, error_dim:].unsqueeze(1).expand(-1, self.K, -1)  # x_r of each member
        return torch.cat((offsets.to(z.dtype).expand(B, -1, -1), rest), -1)
