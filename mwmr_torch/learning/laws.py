"""Learning laws for the critic weights Ŵc (with gain Γ) and the actor weights Ŵa.

Every law takes its gains as floats or ``(B,)`` tensors (one per batch member).

Critic laws (``Ŵ̇c, Γ̇`` from σ = ∇φ(F + Gû) − γφ and the Bellman error δ (28)):

* :class:`NormalizedLeastSquares` — eq. (29), after Kamalapurkar et al. [29].
* :class:`GradientCritic` — normalized gradient descent of Vamvoudakis & Lewis (2010).
* :class:`StaFCritic` — the law of Kamalapurkar, Rosenfeld & Dixon (2016) as their StaF code
  has it (normalizer 1 + νσᵀσ, Γ̇ unscaled by ηc, ρ² in Γ̇, Γ bounded by Γ̄).

Actor laws (``Ŵ̇a``):

* :class:`ModifiedActor` — eq. (34).
* :class:`VL2010Actor` — the actor law of Vamvoudakis & Lewis (2010).
* :class:`StaFActor` — the actor law of the same StaF code.

Both actor laws use the critic law's normalizer m² (m_σ² for (29), (σᵀσ + 1)² for the
gradient law), so ``σᵀŴc/m²`` is σ̄ᵀŴc/m_σ in (34) and m̄ᵀŴc in VL2010.
"""
from __future__ import annotations

import abc

import torch
from torch import nn

from ..core.config import param
from ..core.registry import ACTOR_LAWS, CRITIC_LAWS


def _gain(value) -> torch.Tensor:
    return torch.as_tensor(value, dtype=torch.float64)


def _col(gain: torch.Tensor) -> torch.Tensor:
    """A ``()`` or ``(B,)`` gain as a column that broadcasts against ``(B, N)``."""
    return gain.reshape(-1, 1)


#: the check of a gain (the schema entry of each law's ηs, β, ν)
NON_NEGATIVE = param(bound="non_negative")


class CriticLaw(nn.Module, abc.ABC):
    """Base of critic laws. ``uses_gamma`` says whether Γ is part of the state."""

    uses_gamma: bool = False
    #: whether the learner multiplies the points' Γ̇ term by η_c2 (as it does their Ŵ̇c term)
    gamma_points_scaled: bool = True

    #: Γ̄: Γ̇ stops while ‖Γ‖₂ > Γ̄ (``critic.gamma_bar``; inf: no bound)
    gamma_bar: float = float("inf")

    def bound(self, Gamma: torch.Tensor, dGamma: torch.Tensor) -> torch.Tensor:
        """The total Γ̇ times 1[‖Γ‖₂ ≤ Γ̄] (the StaF code's ``GammaBar``; no bound by default).

        Args:
            Gamma: ``(B, N, N)``.
            dGamma: the total Γ̇, ``(B, N, N)``.
        """
        if self.gamma_bar == float("inf"):
            return dGamma
        keep = torch.linalg.matrix_norm(Gamma, ord=2) <= self.gamma_bar
        return dGamma * keep.to(dGamma.dtype).reshape(-1, 1, 1)

    def row_weights(self, m2: torch.Tensor, eta_c2: torch.Tensor):
        """The trajectory's and the K points' rates at once, as weighted sums over the 1 + K
        rows r of ΓS: Ŵ̇c = −Σ_r d_r δ_r Γσ_r and Γ̇ = −Σ_r c_r Γσ_r(Γσ_r)ᵀ + aΓ, the points'
        gain η_c2 applied as the learner applies it — one product over all rows instead of the
        trajectory's rank-one outer product beside the points' (the learner adds the points'
        forgetting η_c2β₂Γ and the bound Γ̄ itself). Returns ``(d (B, 1 + K), c (B, 1 + K),
        a (B,) or ())``, or None (the default): then the learner adds :meth:`forward`'s and
        :meth:`extrapolated`'s rates, as it does for every law without this form.

        Args:
            m2: the normalizer at every row ``(B, 1 + K)``, the trajectory's first.
            eta_c2: the points' gain η_c2, ``(1, 1)`` or ``(B, 1)``.
        """
        return None

    def extrapolated(self, sigma, delta, Gamma, Gamma_sigma, m2):
        """Bellman-error extrapolation terms (Ŵ̇c, Γ̇) over K points, before the gain η_c2;
        laws that support ``critic.extrapolation`` override it.

        Args:
            sigma: ``(B, K, N)``.
            delta: ``(B, K)``.
            Gamma: ``(B, N, N)`` or None.
            Gamma_sigma: ``(B, K, N)`` or None.
            m2: ``(B, K)``.
        """
        raise NotImplementedError(f"{type(self).__name__} has no Bellman-error extrapolation term")

    @abc.abstractmethod
    def normalizer(self, sigma: torch.Tensor, Gamma_sigma: torch.Tensor | None) -> torch.Tensor:
        """m², ``(B,)``.

        Args:
            sigma: regressor σ, ``(B, N)``.
            Gamma_sigma: Γσ, ``(B, N)``, or None for laws without Γ.
        """

    @abc.abstractmethod
    def forward(self, sigma, delta, Gamma, Gamma_sigma, m2):
        """(Ŵ̇c ``(B, N)``, Γ̇ ``(B, N, N)`` or None).

        Args:
            sigma: regressor σ, ``(B, N)``.
            delta: Bellman error δ, ``(B,)``.
            Gamma: Γ, ``(B, N, N)`` or None.
            Gamma_sigma: Γσ, ``(B, N)`` or None.
            m2: normalizer m², ``(B,)``.
        """


def _mean_k(x: torch.Tensor) -> torch.Tensor:
    return x.mean(1)


class NormalizedLeastSquares(CriticLaw):
    """Normalized least squares with forgetting, eq. (29):

        Ŵ̇c = −ηc Γσδ/m²,   Γ̇ = −ηc(−βΓ + Γσσᵀ Γ/m²),   m² = 1 + νσᵀΓσ.

    Args:
        eta_c: ηc > 0.
        beta: forgetting factor β ∈ [0, 1).
        nu: ν > 0.
        gamma_bar: Γ̄ > 0: Γ̇ stops while ‖Γ‖₂ > Γ̄ (inf: no bound, as (29)).
    """

    uses_gamma = True
    per_member = ("eta_c", "beta", "nu")
    schema = {"eta_c": NON_NEGATIVE, "beta": param(bound="fraction"), "nu": NON_NEGATIVE, "gamma_bar": param(bound="positive")}

    def __init__(self, eta_c=1.0, beta=0.001, nu=1.0, gamma_bar=float("inf")):
        super().__init__()
        self.gamma_bar = float(gamma_bar)
        self.register_buffer("eta_c", _gain(eta_c))
        self.register_buffer("beta", _gain(beta))
        self.register_buffer("nu", _gain(nu))

    def normalizer(self, sigma, Gamma_sigma):
        """m_σ² = 1 + νσᵀΓσ.

        Args:
            sigma: ``(B, N)`` (or ``(B, K, N)``).
            Gamma_sigma: Γσ, same shape.
        """
        nu = self.nu.reshape(-1, *[1] * (sigma.dim() - 2))  # σ may carry a points axis (B, K, N)
        return 1 + nu * (sigma * Gamma_sigma).sum(-1)

    def forward(self, sigma, delta, Gamma, Gamma_sigma, m2):
        """Rates of (29); Γσσᵀ Γ = (Γσ)(Γσ)ᵀ since Γ stays symmetric.

        Args:
            sigma: ``(B, N)``.
            delta: ``(B,)``.
            Gamma: ``(B, N, N)``.
            Gamma_sigma: ``(B, N)``.
            m2: ``(B,)``.
        """
        eta = _col(self.eta_c)
        dW = -eta * Gamma_sigma * (delta / m2).unsqueeze(-1)
        outer = Gamma_sigma.unsqueeze(-1) * Gamma_sigma.unsqueeze(-2) / m2.reshape(-1, 1, 1)
        dGamma = -eta.unsqueeze(-1) * (outer - self.beta.reshape(-1, 1, 1) * Gamma)
        return dW, dGamma

    def row_weights(self, m2, eta_c2):
        """(29) on the trajectory's row (d = c = ηc/m², a = ηcβ) and the points' terms with
        η_c2 (d = c = η_c2/(K m_k²)).

        Args:
            m2: ``(B, 1 + K)``.
            eta_c2: η_c2.
        """
        K = m2.shape[1] - 1
        w = torch.cat(((_col(self.eta_c) / m2[:, :1]), (eta_c2 / K) / m2[:, 1:]), 1)
        return w, w, self.eta_c * self.beta

    def extrapolated(self, sigma, delta, Gamma, Gamma_sigma, m2):
        """The extrapolation terms of Kamalapurkar et al. (2016) in the form of (29), before
        the gain η_c2: −(1/K)Σ_k Γσ_kδ_k/m_k² and −(1/K)Σ_k Γσ_kσ_kᵀΓ/m_k².

        Args:
            sigma: σ_k, ``(B, K, N)``.
            delta: δ_k, ``(B, K)``.
            Gamma: ``(B, N, N)``.
            Gamma_sigma: Γσ_k, ``(B, K, N)``.
            m2: m_k², ``(B, K)``.
        """
        w = (1 / m2).unsqueeze(-1)                                   # (B, K, 1)
        dW = -_mean_k(Gamma_sigma * delta.unsqueeze(-1) * w)
        dGamma = -(Gamma_sigma * w).transpose(1, 2) @ Gamma_sigma / sigma.shape[1]
        return dW, dGamma


class GradientCritic(CriticLaw):
    """Normalized gradient descent on δ²/2 (Vamvoudakis & Lewis 2010, eq. (46)):

        Ŵ̇c = −ηc σ δ/(σᵀσ + 1)².

    Args:
        eta_c: ηc > 0 (their a₁).
    """

    per_member = ("eta_c",)
    schema = {"eta_c": NON_NEGATIVE}

    def __init__(self, eta_c=1.0):
        super().__init__()
        self.register_buffer("eta_c", _gain(eta_c))

    def normalizer(self, sigma, Gamma_sigma):
        """(σᵀσ + 1)².

        Args:
            sigma: ``(B, N)``.
            Gamma_sigma: unused (None).
        """
        return (1 + (sigma * sigma).sum(-1)) ** 2

    def forward(self, sigma, delta, Gamma, Gamma_sigma, m2):
        """Rates; Γ is not used.

        Args:
            sigma: ``(B, N)``.
            delta: ``(B,)``.
            Gamma: unused.
            Gamma_sigma: unused.
            m2: ``(B,)``.
        """
        return -_col(self.eta_c) * sigma * (delta / m2).unsqueeze(-1), None

    def extrapolated(self, sigma, delta, Gamma, Gamma_sigma, m2):
        """−(1/K)Σ_k σ_kδ_k/(σ_kᵀσ_k + 1)², before the gain η_c2 (Γ unused).

        Args:
            sigma: ``(B, K, N)``.
            delta: ``(B, K)``.
            Gamma: unused.
            Gamma_sigma: unused.
            m2: ``(B, K)``.
        """
        return -_mean_k(sigma * (delta / m2).unsqueeze(-1)), None


class StaFCritic(CriticLaw):
    """The critic law of Kamalapurkar, Rosenfeld & Dixon (2016) as their code has it
    (``Two-State-System``, scc-lab/publications-code), with ω = σ (no discount):

        Ŵ̇c = −ηc1 Γσδ/ρ − (η_c2/K)Σ_k Γσ_kδ_k/ρ_k
        Γ̇  = (βΓ − ΓσσᵀΓ/ρ² − (1/K)Σ_k Γσ_kσ_kᵀΓ/ρ_k²)·1[‖Γ‖₂ ≤ Γ̄]

    with ρ = 1 + νσᵀσ (``normalizer: plain``, their StaF model) or 1 + νσᵀΓσ
    (``normalizer: gamma``, their model without StaF). Where it differs from (29): Γ̇ is not
    scaled by ηc, it divides by ρ² not m², the points' Γ̇ term has no gain η_c2 (and with
    ``gamma_points: false``, as in their model without StaF, none at all), and Γ stops growing
    once its spectral norm passes Γ̄.

    Args:
        eta_c: ηc1 ≥ 0 (the trajectory's gain).
        beta: β ≥ 0 (Γ's growth; not scaled by ηc).
        nu: ν ≥ 0.
        gamma_bar: Γ̄ > 0 (inf: no bound).
        normalizer: ``plain`` or ``gamma``.
        gamma_points: the points' term in Γ̇.
    """

    uses_gamma = True
    gamma_points_scaled = False
    per_member = ("eta_c", "beta", "nu")
    schema = {"eta_c": NON_NEGATIVE, "beta": NON_NEGATIVE, "nu": NON_NEGATIVE, "gamma_bar": param(bound="positive"),
              "normalizer": param("choice", "plain", "gamma"), "gamma_points": param("bool")}

    def __init__(self, eta_c=1.0, beta=0.0, nu=1.0, gamma_bar=float("inf"), normalizer="plain", gamma_points=True):
        super().__init__()
        if normalizer not in ("plain", "gamma"):
            raise ValueError(f"normalizer must be plain or gamma, got {normalizer!r}")
        self.register_buffer("eta_c", _gain(eta_c))
        self.register_buffer("beta", _gain(beta))
        self.register_buffer("nu", _gain(nu))
        self.gamma_bar, self.plain, self.gamma_points = float(gamma_bar), normalizer == "plain", bool(gamma_points)

    def normalizer(self, sigma, Gamma_sigma):
        """ρ = 1 + νσᵀσ (plain) or 1 + νσᵀΓσ (gamma).

        Args:
            sigma: ``(B, N)`` (or ``(B, K, N)``).
            Gamma_sigma: Γσ, same shape.
        """
        nu = self.nu.reshape(-1, *[1] * (sigma.dim() - 2))
        return 1 + nu * (sigma * (sigma if self.plain else Gamma_sigma)).sum(-1)

    def forward(self, sigma, delta, Gamma, Gamma_sigma, m2):
        """The trajectory's rates (Γ's growth βΓ included here).

        Args:
            sigma: ``(B, N)``.
            delta: ``(B,)``.
            Gamma: ``(B, N, N)``.
            Gamma_sigma: ``(B, N)``.
            m2: ρ, ``(B,)``.
        """
        dW = -_col(self.eta_c) * Gamma_sigma * (delta / m2).unsqueeze(-1)
        outer = Gamma_sigma.unsqueeze(-1) * Gamma_sigma.unsqueeze(-2) / (m2 * m2).reshape(-1, 1, 1)
        return dW, self.beta.reshape(-1, 1, 1) * Gamma - outer

    def row_weights(self, m2, eta_c2):
        """The trajectory's row (d = ηc1/ρ, c = 1/ρ², a = β) and the points' (d = η_c2/(Kρ_k),
        c = 1/(Kρ_k²), not scaled by η_c2; 0 with ``gamma_points: false``).

        Args:
            m2: ρ at every row, ``(B, 1 + K)``.
            eta_c2: η_c2.
        """
        K = m2.shape[1] - 1
        lead, pts = m2[:, :1], m2[:, 1:]
        d = torch.cat((_col(self.eta_c) / lead, (eta_c2 / K) / pts), 1)
        c = torch.cat((1 / (lead * lead), 1 / (K * pts * pts) if self.gamma_points else torch.zeros_like(pts)), 1)
        return d, c, self.beta

    def extrapolated(self, sigma, delta, Gamma, Gamma_sigma, m2):
        """−(1/K)Σ_k Γσ_kδ_k/ρ_k (the learner multiplies it by η_c2) and −(1/K)Σ_k Γσ_kσ_kᵀΓ/ρ_k²
        (not multiplied; zero with ``gamma_points: false``).

        Args:
            sigma: ``(B, K, N)``.
            delta: ``(B, K)``.
            Gamma: ``(B, N, N)``.
            Gamma_sigma: ``(B, K, N)``.
            m2: ρ_k, ``(B, K)``.
        """
        dW = -_mean_k(Gamma_sigma * (delta / m2).unsqueeze(-1))
        if not self.gamma_points:
            return dW, torch.zeros_like(Gamma)
        dGamma = -(Gamma_sigma / (m2 * m2).unsqueeze(-1)).transpose(1, 2) @ Gamma_sigma / sigma.shape[1]
        return dW, dGamma


def _stabilizing_at_points(eta_a, Wc, D1Wa, sigma, m2) -> torch.Tensor:
    """(ηa/4)(1/K)Σ_k D₁(z_k)Ŵa σ_kᵀŴc/m_k²: both actor laws' stabilizing term at the points."""
    s = ((sigma * Wc.unsqueeze(1)).sum(-1) / m2).unsqueeze(-1)
    return _col(eta_a) / 4 * _mean_k(D1Wa * s)


class ActorLaw(nn.Module, abc.ABC):
    """Base of actor laws."""

    def extrapolated(self, Wa, Wc, D1Wa, sigma, m2):
        """The actor's term matching the critic's extrapolation, before η_c2; laws that
        support ``critic.extrapolation`` override it.

        Args:
            Wa: ``(B, N)``.
            Wc: ``(B, N)``.
            D1Wa: ``(B, K, N)``.
            sigma: ``(B, K, N)``.
            m2: ``(B, K)``.
        """
        raise NotImplementedError(f"{type(self).__name__} has no Bellman-error extrapolation term")

    @abc.abstractmethod
    def forward(self, Wa, Wc, D1Wa, sigma, m2):
        """Ŵ̇a, ``(B, N)``.

        Args:
            Wa: actor weights ``(B, N)``.
            Wc: critic weights ``(B, N)``.
            D1Wa: D₁Ŵa = ∇φ G R⁻¹ Gᵀ ∇φᵀ Ŵa, ``(B, N)``.
            sigma: regressor σ ``(B, N)``.
            m2: the critic law's normalizer m² ``(B,)``.
        """


class ModifiedActor(ActorLaw):
    """The modified actor law (34):

        Ŵ̇a = −ηa1(Ŵa − Ŵc) − ηa2 Ŵa + (ηa/4) D₁Ŵa (σ̄ᵀ/m_σ) Ŵc.

    Args:
        eta_a1: ηa1 > 0, pull towards the critic.
        eta_a2: ηa2 ≥ 0, leakage.
        eta_a: ηa ≥ 0, the stabilizing term's gain.
    """

    per_member = ("eta_a1", "eta_a2", "eta_a")
    schema = {"eta_a1": NON_NEGATIVE, "eta_a2": NON_NEGATIVE, "eta_a": NON_NEGATIVE}

    def __init__(self, eta_a1=1.0, eta_a2=0.0, eta_a=0.0):
        super().__init__()
        self.register_buffer("eta_a1", _gain(eta_a1))
        self.register_buffer("eta_a2", _gain(eta_a2))
        self.register_buffer("eta_a", _gain(eta_a))

    def forward(self, Wa, Wc, D1Wa, sigma, m2):
        """Rate of (34).

        Args:
            Wa: ``(B, N)``.
            Wc: ``(B, N)``.
            D1Wa: ``(B, N)``.
            sigma: ``(B, N)``.
            m2: ``(B,)``.
        """
        s = ((sigma * Wc).sum(-1) / m2).unsqueeze(-1)
        return -_col(self.eta_a1) * (Wa - Wc) - _col(self.eta_a2) * Wa + _col(self.eta_a) / 4 * D1Wa * s

    def extrapolated(self, Wa, Wc, D1Wa, sigma, m2):
        """The matching term at the points: (ηa/4)(1/K)Σ_k D₁(z_k)Ŵa σ_kᵀŴc/m_k², before η_c2.

        Args:
            Wa: ``(B, N)``.
            Wc: ``(B, N)``.
            D1Wa: D₁(z_k)Ŵa, ``(B, K, N)``.
            sigma: ``(B, K, N)``.
            m2: ``(B, K)``.
        """
        return _stabilizing_at_points(self.eta_a, Wc, D1Wa, sigma, m2)


class VL2010Actor(ActorLaw):
    """Actor law of Vamvoudakis & Lewis (2010), eq. (47), with F₂ = ηa1·I and the
    F₁σ̄ᵀŴc term written F₂Ŵc (as most reproductions do):

        Ŵ̇a = −ηa [ηa1 (Ŵa − Ŵc) − ¼ D₁Ŵa m̄ᵀŴc],   m̄ = σ/(σᵀσ + 1)².

    Args:
        eta_a: ηa > 0 (their a₂).
        eta_a1: ηa1 > 0 (their F₂).
    """

    per_member = ("eta_a", "eta_a1")
    schema = {"eta_a": NON_NEGATIVE, "eta_a1": NON_NEGATIVE}

    def __init__(self, eta_a=1.0, eta_a1=1.0):
        super().__init__()
        self.register_buffer("eta_a", _gain(eta_a))
        self.register_buffer("eta_a1", _gain(eta_a1))

    def forward(self, Wa, Wc, D1Wa, sigma, m2):
        """Rate of VL2010 (47).

        Args:
            Wa: ``(B, N)``.
            Wc: ``(B, N)``.
            D1Wa: ``(B, N)``.
            sigma: ``(B, N)``.
            m2: ``(B,)``.
        """
        s = ((sigma * Wc).sum(-1) / m2).unsqueeze(-1)
        return -_col(self.eta_a) * (_col(self.eta_a1) * (Wa - Wc) - D1Wa * s / 4)

    def extrapolated(self, Wa, Wc, D1Wa, sigma, m2):
        """The matching term at the points: (ηa/4)(1/K)Σ_k D₁(z_k)Ŵa m̄_kᵀŴc, before η_c2.

        Args:
            Wa: ``(B, N)``.
            Wc: ``(B, N)``.
            D1Wa: ``(B, K, N)``.
            sigma: ``(B, K, N)``.
            m2: ``(B, K)``.
        """
        return _stabilizing_at_points(self.eta_a, Wc, D1Wa, sigma, m2)


class StaFActor(ActorLaw):
    """The actor law of Kamalapurkar, Rosenfeld & Dixon (2016) as their StaF code has it:

        Ŵ̇a = −ηa1(Ŵa − Ŵc) − ηa2Ŵa + ηc1 D₁Ŵa σᵀŴc/(4ρ) + (η_c2/K)Σ_k D₁(z_k)Ŵa σ_kᵀŴc/(4ρ_k)

    (D₁Ŵa = G_σŴa, G_σ = ∇φGR⁻¹Gᵀ∇φᵀ). The points' term has gain η_c2 alone, the trajectory's
    ηc1 (``actor.eta_a``: set it to the critic's ηc1). Their model without StaF has the
    opposite sign on the trajectory term (``trajectory_sign: -1``).

    Args:
        eta_a1: ηa1 ≥ 0.
        eta_a2: ηa2 ≥ 0.
        eta_a: ηc1 ≥ 0, the trajectory term's gain.
        trajectory_sign: +1 (their StaF model, the paper) or −1 (their model without StaF).
    """

    per_member = ("eta_a1", "eta_a2", "eta_a")
    schema = {"eta_a1": NON_NEGATIVE, "eta_a2": NON_NEGATIVE, "eta_a": NON_NEGATIVE, "trajectory_sign": param("scalar")}

    def __init__(self, eta_a1=1.0, eta_a2=0.0, eta_a=0.0, trajectory_sign=1):
        super().__init__()
        if trajectory_sign not in (1, -1):
            raise ValueError(f"trajectory_sign must be 1 or -1, got {trajectory_sign!r}")
        self.register_buffer("eta_a1", _gain(eta_a1))
        self.register_buffer("eta_a2", _gain(eta_a2))
        self.register_buffer("eta_a", _gain(eta_a))
        self.sign = float(trajectory_sign)

    def forward(self, Wa, Wc, D1Wa, sigma, m2):
        """The trajectory's rate.

        Args:
            Wa: ``(B, N)``.
            Wc: ``(B, N)``.
            D1Wa: ``(B, N)``.
            sigma: ``(B, N)``.
            m2: ρ, ``(B,)``.
        """
        s = ((sigma * Wc).sum(-1) / m2).unsqueeze(-1)
        return (-_col(self.eta_a1) * (Wa - Wc) - _col(self.eta_a2) * Wa
                + self.sign * _col(self.eta_a) / 4 * D1Wa * s)

    def extrapolated(self, Wa, Wc, D1Wa, sigma, m2):
        """(1/K)Σ_k D₁(z_k)Ŵa σ_kᵀŴc/(4ρ_k), before η_c2.

        Args:
            Wa: ``(B, N)``.
            Wc: ``(B, N)``.
            D1Wa: ``(B, K, N)``.
            sigma: ``(B, K, N)``.
            m2: ``(B, K)``.
        """
        return _stabilizing_at_points(self.eta_a.new_ones(()), Wc, D1Wa, sigma, m2)


# ---- registered for configs (the same way a plugin is used) ----

CRITIC_LAWS.register("normalized_ls", NormalizedLeastSquares)
CRITIC_LAWS.register("gradient", GradientCritic)
CRITIC_LAWS.register("staf", StaFCritic)
ACTOR_LAWS.register("modified", ModifiedActor)
ACTOR_LAWS.register("vl2010", VL2010Actor)
ACTOR_LAWS.register("staf", StaFActor)
