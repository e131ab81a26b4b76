"""A basis of your own: tensor-product Chebyshev polynomials, written with ``forward`` only.

φ(z) holds T_i(z₁/s)·T_j(z₂/s) for 1 ≤ i + j ≤ degree (T₀ = 1, T₁ = x, T_{k+1} = 2xT_k − T_{k−1};
the constant T₀T₀ left out: its gradient is zero, so the Bellman error never sees it). Nothing
else is needed: ∇φ comes from autograd, in eager steps and inside the compiled stepping loop
(mwmr_torch traces it into plain aten operations before the loop is exported).
"""
import torch
from torch import nn

from mwmr_torch.core.config import param


class TensorChebyshev(nn.Module):
    """Products of Chebyshev polynomials of two coordinates.

    Args:
        degree: the largest total degree i + j.
        scale: s, the half-width of the region the polynomials are scaled to.
    """

    # optional: how the config's values are checked before anything is built (the defaults are
    # the signature's); `basis.degree: 0` is then one line naming the key, as for a built-in
    schema = {"degree": param("integer", range=(1, 12)), "scale": param(bound="positive")}

    def __init__(self, degree: int = 4, scale: float = 1.0):
        super().__init__()
        self.degree, self.scale = int(degree), float(scale)
        self.pairs = [(i, j) for i in range(degree + 1) for j in range(degree + 1) if 1 <= i + j <= degree]
        self.size = len(self.pairs)  # N: 14 for degree 4

    def _chebyshev(self, x):
        """T_0 … T_degree of x ``(B,)``, ``(B, degree + 1)``."""
        T = [torch.ones_like(x), x]
        for _ in range(2, self.degree + 1):
            T.append(2 * x * T[-1] - T[-2])
        return torch.stack(T[: self.degree + 1], -1)

    def forward(self, z):
        """φ(z), ``(B, N)``, from z ``(B, 2)``."""
        T1, T2 = self._chebyshev(z[:, 0] / self.scale), self._chebyshev(z[:, 1] / self.scale)
        i = torch.tensor([p[0] for p in self.pairs], device=z.device)
        j = torch.tensor([p[1] for p in self.pairs], device=z.device)
        return T1[:, i] * T2[:, j]
