"""A plant written outside mwmr_torch: a damped double integrator, named in YAML as
``my_plant:DampedDoubleIntegrator`` and built from ``plant.params``."""
import torch

from mwmr_torch.plants import ControlAffinePlant


class DampedDoubleIntegrator(ControlAffinePlant):
    """q̈ = −k q − c q̇ + b u; state (q, q̇).

    ``k`` is declared per member: a sweep over ``plant.params.k`` runs as one batch, each
    member with its own stiffness (a ``(B,)`` buffer).

    Args:
        k: stiffness (a number, or one per batch member).
        c: damping.
        b: input gain.
    """

    state_dim = 2
    input_dim = 1
    per_member = ("k",)

    def __init__(self, k=1.0, c=0.5, b=1.0):
        super().__init__()
        self.register_buffer("k", torch.as_tensor(k, dtype=torch.float64))
        self.register_buffer("B", torch.tensor([[0.0], [b]], dtype=torch.float64))
        self.c = float(c)

    def f(self, x):
        return torch.stack((x[:, 1], -self.k * x[:, 0] - self.c * x[:, 1]), -1)

    def g(self, x):
        return self.B.expand(x.shape[0], -1, -1)
