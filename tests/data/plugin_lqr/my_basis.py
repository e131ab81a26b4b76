"""A basis written outside mwmr_torch: a plain nn.Module (no Basis subclass); ∇φ by autograd."""
import torch
from torch import nn


class Quadratic(nn.Module):
    """φ(x) = (x1², x1x2, x2²): N = 3, from ``size``.

    Args:
        scale: coefficient of every term.
    """

    size = 3

    def __init__(self, scale=1.0):
        super().__init__()
        self.scale = float(scale)

    def forward(self, x):
        x1, x2 = x[:, 0], x[:, 1]
        return self.scale * torch.stack((x1 * x1, x1 * x2, x2 * x2), -1)
