"""The robot bench's RBF variant, a plugin basis (``basis.kind: 'quadratic_rbf:QuadraticRBF'``):
a quadratic form in the tracking error whose coefficients are Gaussian RBFs of the reference
state, φ(z) = (e_i e_j)_{i≤j} ⊗ (1, g_1(x_r), …, g_K(x_r)),
g_k(x_r) = exp(−‖x_r − c_k‖² / (2w²)), the K centres drawn uniform in |x_r,j| ≤ box.

Plain RBFs over all of z do not serve a tracking task: ‖z‖²·g does not vanish at e = 0 while
x_r ≠ 0, and a grid over the twelve coordinates of z has 3¹² points. This basis keeps V̂(0, x_r)
= 0 and ∇_e V̂(0, x_r) = 0 as the product bases do, and writes only ``forward``: its ∇φ is
autograd's, inside the compiled loop too (docs/PLUGINS.md).
"""
import torch
from torch import nn


class QuadraticRBF(nn.Module):
    """e_i e_j ⊗ (1, Gaussian RBFs of x_r).

    Args:
        z_dim: n_z = n_e + n_r (given by the framework).
        error_dim: n_e, the leading error coordinates (given).
        seed: the run's seed: it draws the centres (given).
        size: K, the number of centres (N = n_e(n_e + 1)/2 · (1 + K)).
        width: w, the Gaussians' width.
        box: half-width of the box the centres are drawn in.
    """

    def __init__(self, z_dim, error_dim, seed, size=6, width=1.0, box=1.0):
        super().__init__()
        n_r = z_dim - error_dim
        g = torch.Generator().manual_seed(int(seed))
        self.register_buffer("centres", (2 * torch.rand(int(size), n_r, generator=g, dtype=torch.float64) - 1) * box)
        I, J = torch.triu_indices(error_dim, error_dim)
        self.register_buffer("pair_i", I.clone())
        self.register_buffer("pair_j", J.clone())
        self.error_dim, self.width = int(error_dim), float(width)
        self.size = len(I) * (1 + int(size))

    def forward(self, z):
        e, xr = z[:, : self.error_dim], z[:, self.error_dim:]
        quad = e[:, self.pair_i] * e[:, self.pair_j]                                      # (B, P)
        d2 = ((xr.unsqueeze(1) - self.centres.to(xr)) ** 2).sum(-1)                       # (B, K)
        h = torch.cat((torch.ones_like(xr[:, :1]), torch.exp(-d2 / (2 * self.width ** 2))), -1)  # (B, 1 + K)
        return (h.unsqueeze(-1) * quad.unsqueeze(1)).reshape(z.shape[0], -1)
