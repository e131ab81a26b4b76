"""The closed loop as one ODE: plant, reference, Ŵc, Ŵa, Γ and the accumulated cost.

Joint state of each batch member (one row of ``y``, ``(B, D)``):

    [ x (n) | x_r (n_r) | Ŵc (N) | Ŵa (N) | Γ (N², only for laws that use it) | J (1) ]

The right-hand side follows the paper step by step; every line is batched.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.func import functional_call

from ..plants import ControlAffinePlant
from ..tasks.cost import Cost
from .actor import Actor
from .critic import Critic
from .extrapolation import Extrapolation
from .probing import ProbingNoise


def per_member_tensors(module: nn.Module) -> dict[str, torch.Tensor]:
    """Every buffer a submodule of ``module`` names in its ``per_member`` tuple that holds one
    entry per batch member (a shared, scalar value broadcasts as it is), by qualified name.

    Args:
        module: the module to search (its submodules included).
    """
    out = {}
    for prefix, sub in module.named_modules():
        for name in getattr(sub, "per_member", ()):
            value = getattr(sub, name, None)
            if torch.is_tensor(value) and value.dim() and value.shape[0] > 1:
                out[f"{prefix}.{name}" if prefix else name] = value
    return out


@dataclass
class Evaluation:
    """Every intermediate of one right-hand-side evaluation (all batched).

    Attributes:
        z: learner state ``(B, n_z)``.
        u_hat: actor output û (26), ``(B, m)``.
        u: applied learner input û + probing, ``(B, m)``.
        tau: plant input τ = u + τ_r, ``(B, m)``.
        delta: Bellman error δ (28), ``(B,)``.
        sigma: regressor σ = ∇φ(F + Gû) − γφ, ``(B, N)``.
        m2: the critic law's normalizer m² (m_σ² for (29)), ``(B,)``; σ̄ = σ/m.
        dy: time derivative of the joint state, ``(B, D)``.
        delta_points: Bellman errors δ_k at the extrapolation points, ``(B, K)`` (None
            without extrapolation).
    """

    z: torch.Tensor
    u_hat: torch.Tensor
    u: torch.Tensor
    tau: torch.Tensor
    delta: torch.Tensor
    sigma: torch.Tensor
    m2: torch.Tensor
    dy: torch.Tensor
    delta_points: torch.Tensor | None = None


@dataclass
class BellmanTerms:
    """What the learner's model gives at a set of points ``(M, n_z)``.

    Attributes:
        u_hat: actor output û (26), ``(M, m)``.
        sigma: σ = ∇φ(F + Gû) − γφ, ``(M, N)``.
        delta: Bellman error δ (28), ``(M,)``.
        D1Wa: D₁Ŵa = −2∇φGû, ``(M, N)``.
        tau_ff: the task's feed-forward input (τ_r (11) for tracking), ``(M, m)``.
        state_cost: λ_M² + zᵀQ̄z, ``(M,)``.
    """

    u_hat: torch.Tensor
    sigma: torch.Tensor
    delta: torch.Tensor
    D1Wa: torch.Tensor
    tau_ff: torch.Tensor
    state_cost: torch.Tensor


@dataclass
class PointTerms:
    """What the laws' extrapolation terms take at the K points of every member.

    Attributes:
        sigma: σ_k ``(B, K, N)``.
        delta: δ_k ``(B, K)``.
        D1Wa: D₁(z_k)Ŵa ``(B, K, N)``.
        Gamma_sigma: Γσ_k ``(B, K, N)`` (None without Γ, or where a sample's quantities
            alone were asked for: ``learning_terms(..., at_points=False)``).
        m2: the law's normalizer at the points ``(B, K)`` (None there too).
    """

    sigma: torch.Tensor
    delta: torch.Tensor
    D1Wa: torch.Tensor
    Gamma_sigma: torch.Tensor | None
    m2: torch.Tensor


@dataclass
class LearningTerms:
    """What the laws take on the trajectory (one row per member), and at the points.

    Attributes:
        u_hat: û (26) ``(B, m)``.
        sigma: σ ``(B, N)``.
        delta: δ (28) ``(B,)``.
        D1Wa: D₁Ŵa ``(B, N)``.
        Gamma_sigma: Γσ ``(B, N)`` (None without Γ).
        m2: the law's normalizer ``(B,)``.
        tau_ff: the task's feed-forward input ``(B, m)``.
        state_cost: ``(B,)``.
        points: the :class:`PointTerms` (None without extrapolation).
    """

    u_hat: torch.Tensor
    sigma: torch.Tensor
    delta: torch.Tensor
    D1Wa: torch.Tensor
    Gamma_sigma: torch.Tensor | None
    m2: torch.Tensor
    tau_ff: torch.Tensor
    state_cost: torch.Tensor
    points: PointTerms | None = None
    #: every row's Γσ ``(B, 1 + K, N)``, m² and δ ``(B, 1 + K)`` (the trajectory's first), for a
    #: law's :meth:`~mwmr_torch.learning.laws.CriticLaw.row_weights`; None without points or Γ
    rows: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None


class OnlineActorCritic(nn.Module):
    """Synchronous online actor–critic learning on a plant, as one ODE ``dy/dt = self(t, y)``.

    Args:
        plant: the simulated plant (its ``dynamics``; may slip).
        task: a :class:`~mwmr_torch.tasks.task.TrackingTask` or ``RegulationTask``; its
            ``model`` (the nominal plant) is what the learner knows.
        critic: the critic (basis, law, initial Ŵc and Γ).
        actor: the actor (same basis, law, initial Ŵa).
        cost: the running cost and discount of (14).
        probing: the probing noise added to û.
        extrapolation: Bellman-error extrapolation points (None: learn on the trajectory only).
    """

    def __init__(self, plant: ControlAffinePlant, task: nn.Module, critic: Critic, actor: Actor,
                 cost: Cost, probing: ProbingNoise, extrapolation: Extrapolation | None = None):
        super().__init__()
        self.plant, self.task, self.critic, self.actor = plant, task, critic, actor
        self.cost, self.probing, self.extrapolation = cost, probing, extrapolation
        self.basis = critic.basis
        n, nr, N = plant.state_dim, task.reference_dim, self.basis.size
        sizes = {"x": n, "xr": nr, "Wc": N, "Wa": N, "Gamma": N * N if critic.law.uses_gamma else 0, "J": 1}
        self.slices, start = {}, 0
        for key, size in sizes.items():
            self.slices[key] = slice(start, start + size)
            start += size
        self.state_dim = start

    def initial_state(self, x0: torch.Tensor, xr0: torch.Tensor) -> torch.Tensor:
        """Pack the joint initial state, ``(B, D)``.

        Args:
            x0: plant initial state ``(B, n)``.
            xr0: reference initial state ``(B, n_r)``.
        """
        B = x0.shape[0]
        parts = [x0, xr0, self.critic.W.expand(B, -1), self.actor.W.expand(B, -1)]
        if self.critic.law.uses_gamma:
            parts.append(self.critic.Gamma.expand(B, -1, -1).reshape(B, -1))
        parts.append(x0.new_zeros(B, 1))
        return torch.cat(parts, -1)

    def unpack(self, y: torch.Tensor, key: str) -> torch.Tensor:
        """One block of the joint state (``Gamma`` comes back ``(B, N, N)``).

        Args:
            y: joint state ``(B, D)``.
            key: ``x``, ``xr``, ``Wc``, ``Wa``, ``Gamma`` or ``J``.
        """
        block = y[:, self.slices[key]]
        if key == "Gamma":
            N = self.basis.size
            return block.reshape(-1, N, N) if block.shape[-1] else None
        return block

    def evaluate(self, t: float, y: torch.Tensor, rates: bool = True) -> Evaluation:
        """The right-hand side with all its intermediates.

        Args:
            t: time (s).
            y: joint state ``(B, D)``.
            rates: False: a sample's quantities only (``dy`` None; neither the laws nor Γσ at
                the extrapolation points are evaluated: half of a kept batch's evaluation).
        """
        x, xr, Wc, Wa = (self.unpack(y, k) for k in ("x", "xr", "Wc", "Wa"))
        Gamma = self.unpack(y, "Gamma")
        z = self.task.z(x, xr)
        # the trajectory's point and the K extrapolation points [24] of each member in one batch:
        # one basis and model evaluation, and Γσ for all of them as one product (ΓS, S = [σ; σ_k])
        tr = self.learning_terms(z, Wc, Wa, Gamma, rates)
        if not rates:
            u = tr.u_hat + self.probing(t)
            return Evaluation(z, tr.u_hat, u, u + tr.tau_ff, tr.delta, tr.sigma, tr.m2, None,
                              None if tr.points is None else tr.points.delta)
        law = self.critic.law
        dWa = self.actor.law(Wa, Wc, tr.D1Wa, tr.sigma, tr.m2)                          # (34)
        delta_points, weights = None, None
        if self.extrapolation is not None:
            eta2, pt = self.extrapolation.eta_c2.reshape(-1, 1), tr.points  # () or (B,): a column
            delta_points = pt.delta
            dWa = dWa + eta2 * self.actor.law.extrapolated(Wa, Wc, pt.D1Wa, pt.sigma, pt.m2)
            weights = law.row_weights(tr.rows[1], eta2) if tr.rows is not None else None
        if weights is not None:
            # (29) and the points' terms [24] at once: Ŵ̇c = −Σ_r d_r δ_r Γσ_r, and Γ̇'s rank-(1 + K)
            # part one product over the rows of ΓS (no rank-one outer product beside it)
            GS, _, delta_rows = tr.rows
            d, c, a = weights
            dWc = -((d * delta_rows).unsqueeze(1) @ GS).squeeze(1)
            dGamma = a.reshape(-1, 1, 1) * Gamma - (GS * c.unsqueeze(-1)).transpose(1, 2) @ GS
        else:
            dWc, dGamma = law(tr.sigma, tr.delta, Gamma, tr.Gamma_sigma, tr.m2)   # (29)
            if self.extrapolation is not None:
                dWc_x, dGamma_x = law.extrapolated(pt.sigma, pt.delta, Gamma, pt.Gamma_sigma, pt.m2)
                dWc = dWc + eta2 * dWc_x
                if dGamma is not None:
                    dGamma = dGamma + (eta2.unsqueeze(-1) * dGamma_x if law.gamma_points_scaled else dGamma_x)
        if dGamma is not None and self.extrapolation is not None:  # β₂ an input: added when 0 too
            beta2 = (self.extrapolation.eta_c2 * self.extrapolation.forgetting).reshape(-1, 1, 1)
            dGamma = dGamma + beta2 * Gamma  # β₂: Γ̇ += η_c2β₂Γ
        if dGamma is not None:
            dGamma = self.critic.law.bound(Gamma, dGamma)
        u = tr.u_hat + self.probing(t)
        tau = u + tr.tau_ff
        parts = [self.plant.dynamics(x, tau), self.task.reference_rhs(xr), dWc, dWa]
        if dGamma is not None:
            parts.append(dGamma.reshape(y.shape[0], -1))
        parts.append((tr.state_cost + self.cost.control_cost(u)).unsqueeze(-1))  # accumulated U along the run
        return Evaluation(z, tr.u_hat, u, tau, tr.delta, tr.sigma, tr.m2, torch.cat(parts, -1), delta_points)

    @property
    def redraws_points(self) -> bool:
        """Whether the extrapolation points are redrawn at every logging time (then a sample
        must be evaluated at once: its points change right after); no arguments."""
        return self.extrapolation is not None and self.extrapolation.redraws

    def learning_terms(self, z: torch.Tensor, Wc: torch.Tensor, Wa: torch.Tensor,
                       Gamma: torch.Tensor | None, at_points: bool = True) -> "LearningTerms":
        """Everything the laws take, on the trajectory and (with extrapolation) at the K points
        of every member, computed as one batch of B·(1 + K) points.

        Args:
            z: learner states ``(B, n_z)``.
            Wc: critic weights ``(B, N)``.
            Wa: actor weights ``(B, N)``.
            Gamma: Γ ``(B, N, N)`` or None.
            at_points: Γσ and m² at the points too (False: on the trajectory only; the points'
                ``Gamma_sigma`` and ``m2`` are None then).
        """
        B = z.shape[0]
        zz = z.unsqueeze(1)
        if self.extrapolation is not None:
            zz = torch.cat((zz, self.extrapolation.points(z, self.task.error_dim)), 1)   # (B, 1 + K, n_z)
        P = zz.shape[1]
        bt = self.bellman_terms(zz.reshape(B * P, -1), Wc.repeat_interleave(P, 0), Wa.repeat_interleave(P, 0), P)
        sigma = bt.sigma.reshape(B, P, -1)
        rows = sigma if at_points else sigma[:, :1]
        Gamma_sigma = rows @ Gamma.transpose(-1, -2) if Gamma is not None else None   # Γσ, all rows at once
        m2 = self.critic.law.normalizer(rows, Gamma_sigma)
        delta, D1Wa = bt.delta.reshape(B, P), bt.D1Wa.reshape(B, P, -1)
        first = lambda v: v.reshape(B, P, *v.shape[1:])[:, 0]  # noqa: E731 - each member's trajectory row
        points = None
        if P > 1:
            gs, m2k = (Gamma_sigma[:, 1:] if Gamma_sigma is not None else None, m2[:, 1:]) if at_points else (None, None)
            points = PointTerms(sigma[:, 1:], delta[:, 1:], D1Wa[:, 1:], gs, m2k)
        every = (Gamma_sigma, m2, delta) if P > 1 and at_points and Gamma_sigma is not None else None
        return LearningTerms(first(bt.u_hat), sigma[:, 0], delta[:, 0], D1Wa[:, 0],
                             Gamma_sigma[:, 0] if Gamma_sigma is not None else None, m2[:, 0],
                             first(bt.tau_ff), first(bt.state_cost), points, every)

    def bellman_terms(self, zk: torch.Tensor, Wc: torch.Tensor, Wa: torch.Tensor, per_member: int = 1,
                      create_graph: bool = False) -> "BellmanTerms":
        """û (26), σ, δ (28) and D₁Ŵa with the learner's model at any points: the trajectory
        (one point per member) or sampled ones (no plant involved).

        Args:
            zk: points ``(M, n_z)``; consecutive blocks of ``per_member`` rows belong to one
                batch member (for per-member discounts).
            Wc: critic weights, one row per point ``(M, N)``.
            Wa: actor weights ``(M, N)``.
            per_member: points per batch member.
            create_graph: keep δ differentiable in the basis' parameters.
        """
        F, G, tau_ff = self._model(zk, per_member)                 # (12)–(13), (11)
        # ∇φ applied to [F | G] (the basis' closed form where it has one), taken only through
        # its contractions: (∇φG)ᵀŴa, then σ and ∇φGû
        jp = self.basis.jacobian_product(zk, torch.cat((F.unsqueeze(-1), G), -1), create_graph)
        u = self.actor.weighed_control(jp.weigh(Wa, 1))            # (26)
        gamma = self.cost.discount.reshape(-1, 1)
        gamma = gamma.repeat_interleave(per_member, 0) if per_member > 1 and gamma.shape[0] > 1 else gamma
        sigma, dphi_Gu = jp.regressor(u, gamma)                    # ∇φ(F + Gû) − γφ, ∇φGû
        r = self.cost.state_cost(zk)
        delta = r + self.cost.control_cost(u) + (sigma * Wc).sum(-1)   # (28); ¼ŴaᵀD₁Ŵa = ûᵀRû
        D1Wa = -2 * dphi_Gu                                        # D₁Ŵa = −2∇φG û
        return BellmanTerms(u, sigma, delta, D1Wa, tau_ff, r)

    def _model(self, zk: torch.Tensor, per_member: int):
        """The task's model at the points; a model with per-member buffers (a plugin's
        per-member parameter) gets each member's values repeated for its points."""
        tensors = per_member_tensors(self.task) if per_member > 1 else {}
        if not tensors:
            return self.task.model(zk)
        return functional_call(self.task, {k: v.repeat_interleave(per_member, 0) for k, v in tensors.items()}, (zk,),
                               tie_weights=False)  # as in per-member stepping: a module at two paths is restored

    def extrapolated(self, z: torch.Tensor, Wc: torch.Tensor, Wa: torch.Tensor, Gamma: torch.Tensor | None):
        """The laws' extrapolation terms (before η_c2) from δ at the K points of every
        member (:meth:`learning_terms`).

        Args:
            z: learner states ``(B, n_z)``.
            Wc: critic weights ``(B, N)``.
            Wa: actor weights ``(B, N)``.
            Gamma: Γ ``(B, N, N)`` or None.

        Returns:
            (Ŵ̇c term ``(B, N)``, Γ̇ term ``(B, N, N)`` or None, Ŵ̇a term ``(B, N)``, δ_k ``(B, K)``).
        """
        pt = self.learning_terms(z, Wc, Wa, Gamma).points
        return (*self._point_rates(pt, Wc, Wa, Gamma), pt.delta)

    def _point_rates(self, pt: "PointTerms", Wc, Wa, Gamma):
        """The critic's and the actor's extrapolation terms (Ŵ̇c, Γ̇, Ŵ̇a) before η_c2."""
        dWc, dGamma = self.critic.law.extrapolated(pt.sigma, pt.delta, Gamma, pt.Gamma_sigma, pt.m2)
        return dWc, dGamma, self.actor.law.extrapolated(Wa, Wc, pt.D1Wa, pt.sigma, pt.m2)

    def member_tensors(self) -> dict[str, torch.Tensor]:
        """The per-member values of the batch (slip, gains, discount, probing scale): every
        buffer a submodule names in its ``per_member`` tuple that holds one entry per member,
        by qualified name. A solver evaluates a subset of rows by calling the learner through
        ``torch.func.functional_call`` with these tensors indexed (no arguments).
        """
        return per_member_tensors(self)

    def forward(self, t: float, y: torch.Tensor) -> torch.Tensor:
        """dy/dt, ``(B, D)``.

        Args:
            t: time (s).
            y: joint state ``(B, D)``.
        """
        return self.evaluate(t, y).dy
