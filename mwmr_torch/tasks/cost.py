"""The discounted cost (14): V = ∫ e^{−γ(s−t)} U ds,  U = λ_M²(z) + zᵀQ̄z + uᵀRu."""
from __future__ import annotations

import torch
from torch import nn


class Cost(nn.Module):
    """Running cost U(z, u) of (14) and its discount γ.

    Q̄ = blockdiag(Q, 0) weighs only the first ``Q.shape[0]`` entries of z: the tracking
    error e for tracking tasks, the whole state for regulation.

    λ_M²(z) stands for the disturbance bound of Theorem 2 (λ_M² ≥ τ_dᵀRτ_d); the paper
    never gives d_M. Options:

    * ``"none"``: λ_M² = 0 (the cost is the plain LQ-type cost).
    * ``"quadratic"``: λ_M² = κ‖e‖², which is the same as using Q + κI. It vanishes at
      e = 0, as every term of the paper's basis does; a λ_M² that does not vanish at
      e = 0 cannot be represented by that basis.

    Args:
        Q: ``(n_e, n_e)`` symmetric positive semi-definite state weight.
        R: ``(m, m)`` symmetric positive definite input weight.
        discount: γ ≥ 0, a float or ``(B,)`` tensor.
        lambda_m: ``"none"`` or ``"quadratic"``.
        kappa: κ for ``lambda_m="quadratic"``.
    """

    per_member = ("discount",)

    def __init__(self, Q, R, discount=0.0, lambda_m: str = "none", kappa: float = 0.0):
        super().__init__()
        if lambda_m not in ("none", "quadratic"):
            raise ValueError(f"unknown lambda_m kind {lambda_m!r}")
        R = torch.as_tensor(R, dtype=torch.float64)
        self.register_buffer("Q", torch.as_tensor(Q, dtype=torch.float64))
        self.register_buffer("R", R)
        self.register_buffer("R_inv", torch.linalg.inv(R))
        self.register_buffer("discount", torch.as_tensor(discount, dtype=torch.float64))
        self.lambda_m = lambda_m
        self.kappa = float(kappa) if lambda_m == "quadratic" else 0.0

    def state_cost(self, z: torch.Tensor) -> torch.Tensor:
        """λ_M²(z) + zᵀQ̄z, ``(B,)``.

        Args:
            z: learner state ``(B, n_z)``.
        """
        e = z[..., : self.Q.shape[0]]
        c = ((e @ self.Q) * e).sum(-1)
        if self.kappa:
            c = c + self.kappa * (e * e).sum(-1)
        return c

    def control_cost(self, u: torch.Tensor) -> torch.Tensor:
        """uᵀRu, ``(B,)``.

        Args:
            u: input ``(B, m)``.
        """
        return ((u @ self.R) * u).sum(-1)
