"""Deep bases: φ(z) = (h(z) − h(z₀))² with h an MLP (fixed random features for now).

z₀ is z with its first ``vanish_dims`` coordinates set to zero (the error e for tracking,
the whole state for regulation), so φ(0, x_r) = 0, ∇_e φ(0, x_r) = 0 and φ ≥ 0: V̂ = Ŵᵀφ
has the shape a value function needs at e = 0. ∇φ is carried forward through the layers in
closed form (:func:`forward_tangents`: no autograd, so the compiled loop exports it);
``jacobian_mode: forward | reverse`` asks autograd instead.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from ..core.config import param
from ..core.errors import ConfigError
from ..core.registry import BASES
from ..core.values import MAX_WIDTH, integers, is_count
from .base import ProductBasis
from .products import FactoredJacobianProduct

ACTIVATIONS = {"tanh": nn.Tanh, "softplus": nn.Softplus, "silu": nn.SiLU, "sigmoid": nn.Sigmoid}


def random_mlp(in_dim: int, widths: Sequence[int], out_dim: int, activation: str, seed: int) -> nn.Sequential:
    """A float64 MLP drawn from ``seed`` (without touching the global random state), its
    parameters fixed (random features; ``basis.train`` switches them on to train them).

    Args:
        in_dim: input width.
        widths: hidden-layer widths.
        out_dim: output width.
        activation: ``tanh``, ``softplus``, ``silu`` or ``sigmoid``.
        seed: seed of the initialization.
    """
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; known: {', '.join(ACTIVATIONS)}")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        layers, width = [], in_dim
        for w in widths:
            layers += [nn.Linear(width, int(w), dtype=torch.float64), ACTIVATIONS[activation]()]
            width = int(w)
        layers.append(nn.Linear(width, out_dim, dtype=torch.float64))
        net = nn.Sequential(*layers)
    for p in net.parameters():
        p.requires_grad_(False)
    return net


def _slope(act: nn.Module, pre: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """The activation's derivative at ``pre`` (``out`` = act(pre))."""
    if isinstance(act, nn.Tanh):
        return 1 - out * out
    if isinstance(act, nn.Sigmoid):
        return out * (1 - out)
    if isinstance(act, nn.Softplus):
        return torch.sigmoid(pre * act.beta)
    if isinstance(act, nn.SiLU):
        s = torch.sigmoid(pre)
        return s * (1 + pre * (1 - s))
    raise NotImplementedError(f"no closed-form derivative for {type(act).__name__}")


def forward_tangents(net: nn.Sequential, x: torch.Tensor, T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """h(x) and the Jacobian applied to k directions, J_h(x)·T, carried layer by layer
    (forward mode in closed form: a linear layer maps the directions by its weight, an
    activation scales them by its slope).

    Args:
        net: a ``Sequential`` of ``Linear`` layers and Tanh/Sigmoid/Softplus/SiLU activations.
        x: ``(B, in)``.
        T: ``(B, in, k)``.

    Returns:
        ``((B, out), (B, out, k))``.
    """
    for layer in net:
        if isinstance(layer, nn.Linear):
            x = layer(x)
            T = layer.weight.to(T.dtype) @ T                         # (out, in) @ (B, in, k)
        else:
            out = layer(x)
            T = T * _slope(layer, x, out).unsqueeze(-1)
            x = out
    return x, T


class MLPBasis(ProductBasis):
    """An MLP feature map made to vanish where the value must.

    Args:
        in_dim: n_z.
        size: N, the number of features (the MLP's output width).
        widths: hidden-layer widths, e.g. ``[32, 32]``.
        activation: a smooth activation: ``tanh``, ``softplus``, ``silu`` or ``sigmoid``.
        vanish_dims: leading coordinates zeroed in z₀ (n_z by default).
        seed: seed of the random initialization.
    """

    def __init__(self, in_dim: int, size: int, widths: Sequence[int] = (32,), activation: str = "tanh",
                 vanish_dims: int | None = None, seed: int = 0):
        super().__init__()
        self.net = random_mlp(in_dim, widths, size, activation, seed)
        self.in_dim, self.size = in_dim, size
        self.vanish_dims = in_dim if vanish_dims is None else vanish_dims
        mask = torch.ones(in_dim, dtype=torch.float64)
        mask[: self.vanish_dims] = 0
        self.register_buffer("anchor_mask", mask)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """φ(z) = (h(z) − h(z₀))².

        Args:
            z: ``(B, n_z)``.
        """
        d = self.net(z) - self.net(z * self.anchor_mask.to(z.dtype))
        return d * d

    def closed_form_product(self, z: torch.Tensor, V: torch.Tensor):
        """φ(z) and ∇φ(z)·V = 2(h(z) − h(z₀))·(J_h(z)V − J_h(z₀)MV), M the anchor mask.

        Args:
            z: ``(B, n_z)``.
            V: ``(B, n_z, k)``.
        """
        mask = self.anchor_mask.to(z.dtype)
        h, T = forward_tangents(self.net, z, V)
        h0, T0 = forward_tangents(self.net, z * mask, V * mask.unsqueeze(-1))
        d = h - h0
        return d * d, 2 * d.unsqueeze(-1) * (T - T0)


class QuadraticMLPBasis(ProductBasis):
    """A quadratic form in the error whose coefficients are functions of the reference state:
    φ(z) = (e_i e_j)_{i≤j} ⊗ (1, h(x_r)) (or ⊗ (1, x_r, h(x_r)) with ``linear``), so
    V̂ = Σ_{ij} e_i e_j (w_ij + Σ_f w_ijf h_f(x_r)) with
    h an MLP of x_r (fixed random features). V̂(0, x_r) = 0 and ∇_e V̂(0, x_r) = 0 by
    construction; the LQR's eᵀPe is the first block (h's weights 0), and a value that
    depends on where the reference is (the flagship's, where the heading error rotates the
    feed-forward torque) is within reach.

    Args:
        in_dim: n_z = n_e + n_r.
        error_dim: n_e, the leading error coordinates.
        size: F, the number of features h of x_r (N = n_e(n_e + 1)/2 · (1 + F)).
        widths: hidden-layer widths of h.
        activation: ``tanh``, ``softplus``, ``silu`` or ``sigmoid``.
        seed: seed of the random initialization.
        linear: also x_r itself among the features (a skip connection: (1, x_r, h(x_r)), so
            the span holds every coefficient linear in x_r, which random features alone do not).
    """

    def __init__(self, in_dim: int, error_dim: int, size: int = 6, widths: Sequence[int] = (16,),
                 activation: str = "tanh", seed: int = 0, linear: bool = False):
        super().__init__()
        if not 0 < error_dim < in_dim:
            raise ValueError(f"needs reference coordinates after the {error_dim} error coordinates; n_z = {in_dim}")
        self.h = random_mlp(in_dim - error_dim, widths, int(size), activation, seed)
        I, J = torch.triu_indices(error_dim, error_dim)
        self.register_buffer("pair_i", I.clone())  # rows of one tensor: apart, or they alias
        self.register_buffer("pair_j", J.clone())
        self.error_dim, self.in_dim, self.linear = error_dim, in_dim, bool(linear)
        self.pairs = len(I)
        self.size = self.pairs * (1 + int(size) + (in_dim - error_dim if linear else 0))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """φ(z), feature-major: the e_i e_j block first, then the block times h_1, ….

        Args:
            z: ``(B, n_z)``.
        """
        e, xr = z[:, : self.error_dim], z[:, self.error_dim:]
        quad = e[:, self.pair_i] * e[:, self.pair_j]                          # (B, P)
        h = torch.cat((torch.ones_like(xr[:, :1]), *((xr,) if self.linear else ()), self.h(xr)), -1)  # (B, 1 [+ n_r] + F)
        return (h.unsqueeze(-1) * quad.unsqueeze(1)).reshape(z.shape[0], -1)

    def closed_form_product(self, z: torch.Tensor, V: torch.Tensor):
        """φ(z) and ∇φ(z)·V: (1, x_r, h) ⊗ ∂(e_i e_j)·V_e + ∂(1, x_r, h)·V_r ⊗ e_i e_j.

        Args:
            z: ``(B, n_z)``.
            V: ``(B, n_z, k)``.
        """
        factored = self.factored_product(z, V)
        return factored.phi, factored.whole()

    def factored_product(self, z: torch.Tensor, V: torch.Tensor) -> FactoredJacobianProduct:
        """φ(z) and ∇φ(z)·V kept as the two factors' (the features (1, x_r, h) outer, the e_i e_j
        inner).

        Args:
            z: ``(B, n_z)``.
            V: ``(B, n_z, k)``.
        """
        n = self.error_dim
        e, xr, Ve, Vr = z[:, :n], z[:, n:], V[:, :n], V[:, n:]
        I, J = self.pair_i, self.pair_j
        quad = e[:, I] * e[:, J]                                              # (B, P)
        dquad = e[:, I].unsqueeze(-1) * Ve[:, J] + e[:, J].unsqueeze(-1) * Ve[:, I]   # (B, P, k)
        h, dh = forward_tangents(self.h, xr, Vr)
        ext = torch.cat((torch.ones_like(xr[:, :1]), *((xr,) if self.linear else ()), h), -1)     # (B, F1)
        dext = torch.cat((torch.zeros_like(Vr[:, :1]), *((Vr,) if self.linear else ()), dh), 1)    # (B, F1, k)
        return FactoredJacobianProduct(ext, dext, quad, dquad)

    def quadratic_index(self, i: int, j: int) -> tuple[int, float] | None:
        """Where the term e_i e_j (no other factor) is, and its coefficient.

        Args:
            i: error coordinate.
            j: error coordinate.
        """
        i, j = min(i, j), max(i, j)
        hit = torch.nonzero((self.pair_i == i) & (self.pair_j == j)).flatten()
        return (int(hit[0]), 1.0) if len(hit) else None


# ---- registered for configs (the same way a plugin is used) ----

@BASES.register("quadratic_mlp")
def quadratic_mlp(z_dim, error_dim, seed, widths=(16,), size=6, activation="tanh", linear=False) -> QuadraticMLPBasis:
    """A quadratic form in e with coefficients linear in MLP features of x_r
    (:class:`~mwmr_torch.bases.mlp.QuadraticMLPBasis`), for tracking tasks.

    Args:
        z_dim: n_z.
        error_dim: n_e.
        seed: the run's seed (the random features).
        widths: hidden-layer widths of the x_r network.
        size: number of x_r features F (N = n_e(n_e + 1)/2 · (1 + F), plus n_r with ``linear``).
        activation: tanh, softplus, silu or sigmoid.
        linear: x_r itself among the features too (a skip connection).
    """
    if error_dim >= z_dim:
        raise ConfigError("basis.kind", "quadratic_mlp needs reference coordinates in z (a tracking task)")
    widths = integers(widths, 1, MAX_WIDTH, "basis.widths", f"must be integers in [1, {MAX_WIDTH}], got {widths}")
    if not isinstance(linear, bool):
        raise ConfigError("basis.params.linear", f"must be true or false, got {linear!r}")
    pairs = error_dim * (error_dim + 1) // 2
    if not is_count(size) or pairs * (1 + size + (z_dim - error_dim if linear else 0)) > MAX_WIDTH:
        raise ConfigError("basis.size", f"must be a positive integer giving at most {MAX_WIDTH} terms, got {size}")
    return QuadraticMLPBasis(z_dim, error_dim, int(size), widths, activation, seed, linear)


@BASES.register("mlp")
def mlp(z_dim, error_dim, seed, widths=(32,), size=16, activation="tanh") -> MLPBasis:
    """φ = (h(z) − h(z₀))², h an MLP with fixed random (or trained) hidden layers.

    Args:
        z_dim: n_z.
        error_dim: leading coordinates of z zeroed in z₀ (the error), so φ(e = 0) = 0.
        seed: seed of the initialization.
        widths: hidden widths.
        size: N.
        activation: ``tanh``, ``softplus``, ``silu`` or ``sigmoid``.
    """
    shown = list(widths) if isinstance(widths, (list, tuple)) else [widths]
    widths = integers(widths, 1, MAX_WIDTH, "basis.widths", f"must be integers in [1, {MAX_WIDTH}], got {shown}")
    if not is_count(size):
        raise ConfigError("basis.size", f"must be an integer in [1, {MAX_WIDTH}], got {size}")
    return MLPBasis(z_dim, int(size), widths, activation, error_dim, seed)


ACTIVATION = param("choice", *ACTIVATIONS)
quadratic_mlp.schema = {"activation": ACTIVATION, "linear": param("bool")}
mlp.schema = {"activation": ACTIVATION}
