"""Bellman-error extrapolation (Kamalapurkar, Walters & Dixon 2016, the paper's [24]).

Besides the Bellman error δ on the trajectory, the critic learns from δ evaluated with the
learner's model at K sampled points z_k, where no excitation of the plant is needed:

    δ_k = r(z_k, û_k) + Ŵcᵀσ_k,   σ_k = ∇φ(z_k)(F(z_k) + G(z_k)û_k) − γφ(z_k),   û_k = û(z_k)

and each law adds its own term averaged over the points with gain η_c2 (see
:meth:`~mwmr_torch.learning.laws.CriticLaw.extrapolated`, :meth:`~mwmr_torch.learning.laws.ActorLaw.extrapolated`).

Samplers (``critic.extrapolation.sampler``):

* ``box``: z_k uniform in the box |z_j| ≤ b_j around the origin of z.
* ``grid``: z_k on the regular grid of k points per axis in that box (``points`` = kⁿ; fixed,
  as the concurrent-learning points of the StaF authors' model without StaF).
* ``reference``: z_k = (e_k, x_r(t)) with e_k uniform in |e_j| ≤ b_j: points around the
  reference state each member is at (regulation: the same as ``box``).
* ``orbit``: z_k = (e_k, x_r(s_k)) with e_k as for ``reference`` and s_k uniform over the run:
  points around the states the reference visits, all of them at every instant. A value whose
  weights depend on x_r is identified only this way: at one x_r (``reference``) the x_r
  factors are constants and their weights cannot be told apart.

* ``state``: z_k = (e + ρ(e)·e_k, x_r) with e_k uniform in |e_j| ≤ b_j around each member's
  *current* error e (its state, for regulation): the points follow the state, as the StaF
  method needs (Kamalapurkar, Rosenfeld & Dixon 2016). ρ(e) = (‖e‖² + d̄)/(1 + v₂‖e‖²) with
  ``spread: {dbar: d̄, v2: v₂}`` (their code's rule, x + unifrnd(−3sν(x), 3sν(x)), is b = 3s with
  the basis' d̄, v₂), else ρ = 1. Their code draws a new point at every evaluation of the
  right-hand side; an adaptive solver needs a right-hand side that is a function of the
  state, so here the unit draws e_k are held between logging times (``resample: true``
  redraws them at each one) and only their centre and scale move with the state.

Points are drawn once from ``seed`` (``resample: false``) or redrawn at every logging time
from (seed, logging index) (``resample: true``), so a resumed run draws the same points.
"""
from __future__ import annotations

import torch
from torch import nn

#: logging indices whose points :meth:`Extrapolation.at_log_time` draws at once
DRAWS_AHEAD = 64


class Extrapolation(nn.Module):
    """The sampled points and their gain.

    Args:
        points: K ≥ 1.
        dim: coordinates sampled (n_z for ``box``, the error dimension for ``reference``).
        half_widths: ``(dim,)`` box half-widths b.
        sampler: ``"box"``, ``"reference"`` or ``"orbit"``.
        eta_c2: the extrapolation gain η_c2 ≥ 0: a float, or ``(B,)`` (one per batch member).
        resample: redraw the points at every logging time.
        seed: seed of the draws.
        orbit: for ``"orbit"``, the reference states to draw x_r from, ``(M, n_r)`` (the
            reference's trajectory on a time grid over the run).
        forgetting: β₂ ≥ 0, forgetting of Γ that comes with the points' term: Γ̇ gains
            η_c2·β₂·Γ (the points' term then has the form of (29), whose own βΓ is scaled by ηc
            and vanishes for a critic that learns from the points alone, ηc = 0).
        spread: for ``"state"``, (d̄, v₂) of the scale ρ(e) (None: ρ = 1).
    """

    #: the draws' seed: they are made outside the right-hand side (:meth:`draw`, into buffers),
    #: so two runs that differ only in it share their compiled loop
    NOT_STRUCTURE = ("seed",)

    def __init__(self, points: int, dim: int, half_widths: torch.Tensor, sampler: str = "box",
                 eta_c2: float = 1.0, resample: bool = False, seed: int = 0, orbit: torch.Tensor | None = None,
                 forgetting: float = 0.0, spread: tuple[float, float] | None = None):
        super().__init__()
        if sampler not in ("box", "grid", "reference", "orbit", "state"):
            raise ValueError(f"unknown extrapolation sampler {sampler!r}")
        if (sampler == "orbit") != (orbit is not None):
            raise ValueError("the orbit sampler needs the reference states (orbit), and only it takes them")
        self._points, self.dim, self.sampler = int(points), int(dim), sampler
        self.resample, self.seed = bool(resample), int(seed)
        # the gains are buffers, not attributes: inputs of a compiled loop, so that a new value
        # compiles nothing
        self.register_buffer("eta_c2", torch.as_tensor(eta_c2, dtype=torch.float64).clone())
        self.register_buffer("forgetting", torch.tensor(float(forgetting), dtype=torch.float64))
        self.spread = None if spread is None else (float(spread[0]), float(spread[1]))
        self.register_buffer("half_widths", torch.as_tensor(half_widths, dtype=torch.float64).reshape(dim))
        # the orbit's table is not a buffer: its length follows the run's duration, and only the
        # drawn rows (``orbit_states``) reach the right-hand side, so one compiled loop serves
        # every duration
        self._orbit = torch.as_tensor(orbit, dtype=torch.float64) if orbit is not None else None
        self._ahead: dict[int, tuple] = {}  # draws made ahead (:meth:`at_log_time`), by logging index
        unit, rows = self.draw(0)
        self.register_buffer("unit", unit)
        self.register_buffer("rows", rows)
        self.register_buffer("orbit_states", self._orbit[rows] if rows is not None else None)

    #: the buffers whose leading dimension is K: a size of the compiled loop's inputs, not of
    #: its structure (:func:`~mwmr_torch.solvers.compiled.dynamic_sizes`), so that a new number of
    #: points compiles nothing
    dynamic_sizes = {"unit": {0: "points"}, "rows": {0: "points"}, "orbit_states": {0: "points"}}

    #: buffers that may hold one value per batch member (a sweep over η_c2 is one batch)
    per_member = ("eta_c2",)

    @property
    def K(self) -> int:
        """The number of points K (a host value: inside a right-hand side the buffers' own
        leading size is read, so that K stays symbolic in a compiled loop)."""
        return self._points

    @property
    def orbit(self) -> torch.Tensor | None:
        """The orbit sampler's table of reference states ``(M, n_r)`` (None for the others)."""
        return self._orbit

    def draw(self, index: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Unit samples in [−1, 1]^dim for logging index ``index``, ``(K, dim)``, and for the
        orbit sampler the rows of the orbit drawn, ``(K,)`` (else None).

        Args:
            index: the logging index (0 for fixed points).
        """
        if self.sampler == "grid":
            from ..bases.rbf import grid_centres

            return grid_centres(self.dim, round(self.K ** (1 / self.dim)), 1.0).to(self.half_widths), None
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + index)
        unit = 2 * torch.rand(self.K, self.dim, generator=g, dtype=torch.float64) - 1
        rows = None
        if self._orbit is not None:
            rows = torch.randint(self._orbit.shape[0], (self.K,), generator=g)
        return unit.to(self.half_widths), rows  # drawn on the CPU in float64: the same points on any device

    @property
    def redraws(self) -> bool:
        """Whether :meth:`at_log_time` redraws the points (``resample``, any sampler but the
        fixed grid); no arguments."""
        return self.resample and self.sampler != "grid"

    def at_log_time(self, index: int) -> bool:
        """Redraw the points for logging index ``index`` when resampling; True if they changed.
        The draws of :data:`DRAWS_AHEAD` indices are made at once (each :meth:`draw`'s own): a
        draw alone, between two calls of a compiled loop that leave the caches cold, cost ten
        times what it does among others.

        Args:
            index: the logging index.
        """
        if not self.redraws:
            return False
        if index not in self._ahead:
            self._ahead = {i: self._drawn(i) for i in range(index, index + DRAWS_AHEAD)}
        unit, rows, states = self._ahead.pop(index)
        self.unit.copy_(unit)
        if rows is not None:
            self.rows.copy_(rows)
            self.orbit_states.copy_(states)
        return True

    def _drawn(self, index: int) -> tuple:
        unit, rows = self.draw(index)
        return unit, rows, None if rows is None else self._orbit[rows]

    def points(self, z: torch.Tensor, error_dim: int) -> torch.Tensor:
        """The K points of every member, ``(B, K, n_z)``.

        Args:
            z: the members' current learner states ``(B, n_z)`` (for ``reference``).
            error_dim: n_e, the leading error coordinates of z.
        """
        offsets = self.unit * self.half_widths                     # (K, dim)
        B = z.shape[0]
        if self.sampler in ("box", "grid"):
            return offsets.to(z.dtype).expand(B, -1, -1)
        if self.sampler == "state":
            e = z[:, :error_dim].unsqueeze(1)                        # (B, 1, n_e)
            if self.spread is not None:
                dbar, v2 = self.spread
                r = (e * e).sum(-1, keepdim=True)
                offsets = offsets.to(z.dtype) * ((r + dbar) / (1 + v2 * r))
            pts = e + offsets.to(z.dtype)
            return torch.cat((pts, z[:, error_dim:].unsqueeze(1).expand(-1, self.unit.shape[0], -1)), -1)
        if self.sampler == "orbit":
            rest = self.orbit_states.to(z.dtype).expand(B, -1, -1)  # the same visited x_r for every member
        else:
            rest = z[:, error_dim:].unsqueeze(1).expand(-1, self.unit.shape[0], -1)  # x_r of each member
        return torch.cat((offsets.to(z.dtype).expand(B, -1, -1), rest), -1)
