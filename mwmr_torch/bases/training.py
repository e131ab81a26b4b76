"""The slow time scale: training a basis' hidden layers on the squared Bellman error.

Two time scales (``basis.train``): the output weights Ŵc, Ŵa follow their continuous-time
laws inside the ODE (fast), while every ``every`` simulated seconds the integration pauses
and a torch optimizer takes ``steps`` steps on the basis' own parameters θ (slow), minimizing

    L(θ) = mean_j δ(z_j; θ)²,   δ = r(z_j, û_j) + Ŵcᵀ(∇φ_θ(z_j)(F + Gû_j) − γφ_θ(z_j))

over the learner states logged since the last update and, when configured, the
Bellman-error extrapolation points, with Ŵc and Ŵa held at their current values. The rate
of θ is lr/every per simulated second; keep it well below the critic's rate (ηc) so the
output weights track the slowly moving features. The integration restarts from the same
state after each update (the right-hand side changed).
"""
from __future__ import annotations

import torch

OPTIMIZERS = {"adam": torch.optim.Adam, "sgd": torch.optim.SGD}


class BellmanTrainer:
    """Optimizer steps on a basis' parameters against the mean squared Bellman error.

    Args:
        learner: the closed loop (its basis, model, cost and extrapolation points).
        lr: learning rate, > 0.
        every: simulated seconds between updates.
        optimizer: ``adam`` or ``sgd``.
        steps: optimizer steps per update.
    """

    def __init__(self, learner, lr: float, every: float, optimizer: str = "adam", steps: int = 1):
        self.learner, self.every, self.steps = learner, float(every), int(steps)
        self.params = [p for p in learner.basis.parameters()]
        if not self.params:
            raise ValueError("basis.train needs a basis with parameters (kind: mlp or a user nn.Module)")
        self.opt = OPTIMIZERS[optimizer](self.params, lr=lr)
        self.samples: list[torch.Tensor] = []
        self.next_update = self.every

    def observe(self, z: torch.Tensor) -> None:
        """Keep the learner states of one logging time for the next update.

        Args:
            z: ``(B, n_z)`` (B = 1: trained features are not shared across a batch).
        """
        self.samples.append(z.detach().clone())

    def due(self, t: float) -> bool:
        """Whether an update is due at simulated time t.

        Args:
            t: time (s).
        """
        return t >= self.next_update - 1e-9

    def loss(self, y: torch.Tensor) -> torch.Tensor:
        """L(θ) at the kept samples (and the extrapolation points around the last one).

        Args:
            y: joint state ``(1, D)`` (for Ŵc, Ŵa).
        """
        L = self.learner
        Wc, Wa = L.unpack(y, "Wc").detach(), L.unpack(y, "Wa").detach()
        z = torch.cat(self.samples) if self.samples else L.task.z(L.unpack(y, "x"), L.unpack(y, "xr"))
        if L.extrapolation is not None:
            z = torch.cat((z, L.extrapolation.points(z[-1:], L.task.error_dim)[0]))
        M = z.shape[0]
        delta = L.bellman_terms(z, Wc.expand(M, -1), Wa.expand(M, -1), M, create_graph=True).delta
        return delta.pow(2).mean()

    def update(self, t: float, y: torch.Tensor) -> float:
        """Take the optimizer steps; returns the loss before them.

        Args:
            t: time of the update (s).
            y: joint state ``(1, D)``.
        """
        first = None
        for p in self.params:
            p.requires_grad_(True)
        try:
            with torch.enable_grad():
                for _ in range(self.steps):
                    self.opt.zero_grad()
                    loss = self.loss(y)
                    loss.backward()
                    self.opt.step()
                    first = float(loss.detach()) if first is None else first
        finally:
            for p in self.params:
                p.requires_grad_(False)
                p.grad = None
        self.samples.clear()
        while self.next_update <= t + 1e-9:
            self.next_update += self.every
        return first

    def state_dict(self) -> dict:
        """Parameters, optimizer state and schedule, for checkpoints (no arguments)."""
        return {"basis": {k: v.clone() for k, v in self.learner.basis.state_dict().items()},
                "optimizer": self.opt.state_dict(), "next_update": self.next_update,
                "samples": [s.clone() for s in self.samples]}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` saved.

        Args:
            state: a saved state.
        """
        self.learner.basis.load_state_dict(state["basis"])
        self.opt.load_state_dict(state["optimizer"])
        self.next_update = float(state["next_update"])
        self.samples = [s.clone() for s in state["samples"]]
