"""∇φ(z)·V as the learner consumes it: whole, or kept as the two factors of a product basis.

The learner never needs ∇φ·V ``(B, N, k)`` itself (V = [F | G], the drift and the m control
directions), only its contractions: its weighing by the actor's weights ((∇φG)ᵀŴa, (26)) and
its products with the directions that make σ = ∇φ(F + Gû) − γφ and ∇φGû (in (28) and D₁Ŵa). A
basis φ = f ⊗ g (every term of F times every term of G) has ∇φ·V = (∇f·V) ⊗ g + f ⊗ (∇g·V),
and each contraction is then a product over the factors' n_F + n_G terms instead of the
n_F·n_G of the whole: optimal_q1's 147 terms from 7 and 21, at 31 points per stage.
"""
from __future__ import annotations

import torch


class JacobianProduct:
    """∇φ(z)·V held whole, ``(B, N, k)``, with φ(z) ``(B, N)``.

    Args:
        phi: φ(z), ``(B, N)``.
        dphi_V: ∇φ(z)·V, ``(B, N, k)``.
    """

    def __init__(self, phi: torch.Tensor, dphi_V: torch.Tensor):
        self.phi, self._whole = phi, dphi_V

    def whole(self) -> torch.Tensor:
        """∇φ(z)·V ``(B, N, k)`` (no arguments)."""
        return self._whole

    def column(self, j: int) -> torch.Tensor:
        """∇φ(z)·V[:, j], ``(B, N)``.

        Args:
            j: the direction.
        """
        return self._whole[..., j]

    def weigh(self, W: torch.Tensor, first: int = 0) -> torch.Tensor:
        """Σ_n W_n (∇φ·V)_n over the directions ``first:``, ``(B, k − first)``.

        Args:
            W: weights ``(B, N)`` (or ``(1, N)``).
            first: the first direction kept.
        """
        return (self._whole[..., first:] * W.unsqueeze(-1)).sum(-2)

    def apply(self, c: torch.Tensor, first: int = 0) -> torch.Tensor:
        """(∇φ·V)[..., first:] c, ``(B, N)``.

        Args:
            c: ``(B, k − first)``, one coefficient per direction.
            first: the first direction it multiplies.
        """
        return (self._whole[..., first:] * c.unsqueeze(-2)).sum(-1)

    def regressor(self, u: torch.Tensor, gamma: torch.Tensor | float) -> tuple[torch.Tensor, torch.Tensor]:
        """σ = ∇φ(F + Gû) − γφ and ∇φGû for V = [F | G], each ``(B, N)``.

        Args:
            u: the control û, ``(B, m)``.
            gamma: the discount γ, a number or ``(B, 1)``.
        """
        Gu = self.apply(u, 1)
        return self._whole[..., 0] + Gu - gamma * self.phi, Gu


class FactoredJacobianProduct(JacobianProduct):
    """∇φ·V of φ = f ⊗ g (f outer, φ_{(i, l)} = f_i g_l), from the factors and their own
    products: ∇φ·V = (∇f·V) ⊗ g + f ⊗ (∇g·V), never formed unless :meth:`whole` asks.

    Args:
        f: ``(B, n_F)``; df: ∇f·V ``(B, n_F, k)``.
        g: ``(B, n_G)``; dg: ∇g·V ``(B, n_G, k)``.
    """

    def __init__(self, f: torch.Tensor, df: torch.Tensor, g: torch.Tensor, dg: torch.Tensor):
        # one buffer for both factors and one for their products: a compiled loop would otherwise
        # recompute a factor (a gather, an activation) inside every contraction that reads it
        self._of(torch.cat((f, g), -1), torch.cat((df, dg), 1), f.shape[-1])

    @classmethod
    def joint(cls, fg: torch.Tensor, dfg: torch.Tensor, n_f: int) -> "FactoredJacobianProduct":
        """From both factors held as one: [f | g] ``(B, n_F + n_G)`` and [∇f·V | ∇g·V]
        ``(B, n_F + n_G, k)``.

        Args:
            fg: [f | g].
            dfg: [∇f·V | ∇g·V].
            n_f: n_F.
        """
        product = cls.__new__(cls)
        product._of(fg, dfg, n_f)
        return product

    def _of(self, both: torch.Tensor, dboth: torch.Tensor, n: int) -> None:
        self.f, self.g, self.df, self.dg = both[:, :n], both[:, n:], dboth[:, :n], dboth[:, n:]
        self.phi = self._outer(self.f, self.g)

    @staticmethod
    def _outer(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return (a.unsqueeze(-1) * b.unsqueeze(-2)).reshape(a.shape[0], -1)

    def whole(self) -> torch.Tensor:
        """∇φ(z)·V ``(B, N, k)`` (no arguments)."""
        d = self.df.unsqueeze(2) * self.g[:, None, :, None] + self.f[:, :, None, None] * self.dg.unsqueeze(1)
        return d.reshape(self.f.shape[0], -1, self.df.shape[-1])

    def column(self, j: int) -> torch.Tensor:
        """∇φ(z)·V[:, j] = (∇f·V_j) ⊗ g + f ⊗ (∇g·V_j), ``(B, N)``.

        Args:
            j: the direction.
        """
        return self._outer(self.df[..., j], self.g) + self._outer(self.f, self.dg[..., j])

    def weigh(self, W: torch.Tensor, first: int = 0) -> torch.Tensor:
        """Σ_{i,l} W_{il} (∇f_i·V g_l + f_i ∇g_l·V) = (∇f·V)ᵀ(W g) + (∇g·V)ᵀ(Wᵀf), ``(B, k − first)``.

        Args:
            W: weights ``(B, N)`` (or ``(1, N)``), N = n_F·n_G with f's index outer.
            first: the first direction kept.
        """
        Wm = W.reshape(W.shape[0], self.f.shape[-1], self.g.shape[-1])
        Wg = (Wm * self.g.unsqueeze(-2)).sum(-1)                    # (B, n_F)
        fW = (Wm * self.f.unsqueeze(-1)).sum(-2)                    # (B, n_G)
        return (self.df[..., first:] * Wg.unsqueeze(-1)).sum(-2) + (self.dg[..., first:] * fW.unsqueeze(-1)).sum(-2)

    def apply(self, c: torch.Tensor, first: int = 0) -> torch.Tensor:
        """(∇f·V c) ⊗ g + f ⊗ (∇g·V c) over the directions ``first:``, ``(B, N)``.

        Args:
            c: ``(B, k − first)``.
            first: the first direction it multiplies.
        """
        fc, gc = self._along(c, first)
        return self._outer(fc, self.g) + self._outer(self.f, gc)

    def _along(self, c: torch.Tensor, first: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(∇f·V)[..., first:] c ``(B, n_F)`` and (∇g·V)[..., first:] c ``(B, n_G)``."""
        c = c.unsqueeze(-2)
        return (self.df[..., first:] * c).sum(-1), (self.dg[..., first:] * c).sum(-1)

    def regressor(self, u: torch.Tensor, gamma: torch.Tensor | float) -> tuple[torch.Tensor, torch.Tensor]:
        """σ = (∇f·F + ∇f·G û − γf) ⊗ g + f ⊗ (∇g·F + ∇g·G û) and ∇φGû = (∇f·G û) ⊗ g + f ⊗ (∇g·G û),
        each ``(B, N)``: each formed as ``(B, n_F, n_G)`` and flattened once, so that the compiled
        loop writes it in rows of n_G (an n_F·n_G row indexed through a division per term does
        not vectorize).

        Args:
            u: the control û, ``(B, m)``.
            gamma: the discount γ, a number or ``(B, 1)``.
        """
        B = self.f.shape[0]
        fu, gu = self._along(u, 1)                                                   # (B, n_F), (B, n_G)
        f, g = self.f.unsqueeze(-1), self.g.unsqueeze(-2)
        Gu = fu.unsqueeze(-1) * g + f * gu.unsqueeze(-2)
        sigma = (self.df[..., 0] + fu - gamma * self.f).unsqueeze(-1) * g + f * (self.dg[..., 0] + gu).unsqueeze(-2)
        both = torch.stack((sigma, Gu), 1)
        return both[:, 0].reshape(B, -1), both[:, 1].reshape(B, -1)
