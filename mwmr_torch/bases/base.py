"""Abstract basis φ: R^{n_z} → R^N, with its Jacobian ∇φ from autograd."""
from __future__ import annotations

import abc

import torch
from torch import nn
from torch.func import jvp

from . import traced
from .products import FactoredJacobianProduct, JacobianProduct


class Basis(nn.Module, abc.ABC):
    """A per-sample feature map z ↦ φ(z).

    Subclasses implement ``forward`` on a batch ``(B, n_z) → (B, N)`` where row b depends
    on z[b] alone (no batch-norm or other mixing). ``value_and_jacobian`` then gives
    φ and ∇φ = ∂φ/∂z by automatic differentiation, and ``value_and_jacobian_product`` the
    product ∇φ·V that the learner needs (∇φ F and ∇φ G); a basis may override either with a
    closed form (a speed-up, as the built-in ones do). Inside a compiled loop autograd's ∇φ·V
    comes from a plain aten graph of two reverse-mode passes, traced ahead of the export
    (:mod:`~mwmr_torch.bases.traced`), so a forward-only basis compiles too.

    Any ``nn.Module`` with this forward can be wrapped with :class:`ModuleBasis`.

    Attributes:
        in_dim: n_z.
        size: N.
        jacobian_mode: ``"forward"`` (n_z tangents, one JVP on a batch repeated n_z
            times), ``"reverse"`` (one VJP on a batch repeated N times) or ``"auto"``
            (reverse while B·N ≤ 2048, where its lower overhead wins; measured on CPU).
    """

    in_dim: int
    size: int
    jacobian_mode: str = "auto"

    @property
    def autograd_jacobian(self) -> bool:
        """Whether ∇φ comes from autograd (no closed form in this ``jacobian_mode``): then a
        compiled loop traces it (:mod:`~mwmr_torch.bases.traced`). No arguments."""
        if self.jacobian_mode != "auto":
            return True
        if isinstance(self, ProductBasis):
            return False
        return type(self).value_and_jacobian is Basis.value_and_jacobian  # else a closed form of its own

    @abc.abstractmethod
    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """φ(z).

        Args:
            z: ``(B, n_z)``.

        Returns:
            ``(B, N)``.
        """

    def value_and_jacobian(self, z: torch.Tensor, create_graph: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """φ(z) ``(B, N)`` and ∇φ(z) ``(B, N, n_z)`` by autograd.

        Args:
            z: ``(B, n_z)``.
            create_graph: keep both differentiable with respect to the basis' parameters
                (to train hidden layers on a loss built from ∇φ); uses the reverse mode.
        """
        if not create_graph and torch.compiler.is_compiling():
            return traced.product(self, z, torch.eye(z.shape[-1], dtype=z.dtype, device=z.device))
        B, nz = z.shape
        mode = self.jacobian_mode
        if mode == "auto":
            mode = "reverse" if B * self.size <= 2048 or create_graph else "forward"
        if mode == "forward":
            eye = torch.eye(nz, dtype=z.dtype, device=z.device)
            # copy k of the batch carries tangent e_k: one JVP gives every column
            phi, dphi = jvp(self, (z.repeat(nz, 1),), (eye.repeat_interleave(B, 0),))
            return phi[:B], dphi.reshape(nz, B, -1).permute(1, 2, 0)
        if mode == "reverse":
            N = self.size
            with torch.enable_grad():
                zz = z.detach().repeat(N, 1).requires_grad_(True)
                out = self(zz).reshape(N, B, N)
                # copy n of the batch keeps output n: one VJP gives every row
                phi = torch.diagonal(out, dim1=0, dim2=2)
                (dphi,) = torch.autograd.grad(phi.sum(), zz, create_graph=create_graph)
            if not create_graph:
                phi = phi.detach()
            return phi, dphi.reshape(N, B, nz).transpose(0, 1)
        raise ValueError(f"unknown jacobian_mode {self.jacobian_mode!r}")

    def value_and_jacobian_product(self, z: torch.Tensor, V: torch.Tensor,
                                   create_graph: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """φ(z) ``(B, N)`` and ∇φ(z)·V ``(B, N, k)``: the Jacobian applied to k directions per
        row (the learner's [F | G], 1 + m of them), without forming ∇φ where a basis can.

        Args:
            z: ``(B, n_z)``.
            V: ``(B, n_z, k)`` (or ``(n_z, k)``, the same for every row).
            create_graph: as :meth:`value_and_jacobian`.
        """
        if not create_graph and torch.compiler.is_compiling() and traced.needs_trace(self):
            return traced.product(self, z, V)
        phi, dphi = self.value_and_jacobian(z, create_graph)
        return phi, dphi @ V

    def jacobian_product(self, z: torch.Tensor, V: torch.Tensor, create_graph: bool = False) -> JacobianProduct:
        """φ(z) and ∇φ(z)·V as the contractions the learner takes of it
        (:class:`~mwmr_torch.bases.products.JacobianProduct`): here the whole product of
        :meth:`value_and_jacobian_product`; a basis whose product has a cheaper form returns
        that (a product basis keeps its two factors).

        Args:
            z: ``(B, n_z)``.
            V: ``(B, n_z, k)`` (or ``(n_z, k)``).
            create_graph: as :meth:`value_and_jacobian`.
        """
        return JacobianProduct(*self.value_and_jacobian_product(z, V, create_graph))


class ProductBasis(Basis):
    """A basis that writes ∇φ·V in closed form (:meth:`closed_form_product`), used in mode
    ``"auto"`` for both ∇φ·V and ∇φ (the product with the identity); ``jacobian_mode``
    ``"forward"`` or ``"reverse"`` asks autograd instead. The closed forms are
    differentiable in the basis' parameters as they are (``create_graph`` needs nothing).
    A basis of two factors φ = f ⊗ g also writes :meth:`factored_product`, which the learner's
    contractions then use (:meth:`jacobian_product`)."""

    def factored_product(self, z: torch.Tensor, V: torch.Tensor) -> FactoredJacobianProduct | None:
        """φ and ∇φ·V kept as the two factors' (:class:`~mwmr_torch.bases.products.FactoredJacobianProduct`),
        or None (the default: no product form).

        Args:
            z: ``(B, n_z)``.
            V: ``(B, n_z, k)``, in z's dtype.
        """
        return None

    def jacobian_product(self, z: torch.Tensor, V: torch.Tensor, create_graph: bool = False) -> JacobianProduct:
        """φ(z) and ∇φ(z)·V: :meth:`factored_product` in mode ``"auto"`` where the basis has one,
        else the whole product (:meth:`Basis.jacobian_product`).

        Args:
            z: ``(B, n_z)``.
            V: ``(B, n_z, k)`` or ``(n_z, k)``.
            create_graph: as :meth:`Basis.value_and_jacobian`.
        """
        if self.jacobian_mode == "auto":
            factored = self.factored_product(z, V.to(z.dtype).expand(z.shape[0], *V.shape[-2:]))
            if factored is not None:
                return factored
        return super().jacobian_product(z, V, create_graph)

    @abc.abstractmethod
    def closed_form_product(self, z: torch.Tensor, V: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """φ(z) ``(B, N)`` and ∇φ(z)·V ``(B, N, k)``.

        Args:
            z: ``(B, n_z)``.
            V: ``(B, n_z, k)``, in z's dtype.
        """

    def value_and_jacobian(self, z: torch.Tensor, create_graph: bool = False):
        """φ(z) ``(B, N)`` and ∇φ(z) ``(B, N, n_z)``: closed form in mode ``"auto"``.

        Args:
            z: ``(B, n_z)``.
            create_graph: as :meth:`Basis.value_and_jacobian`.
        """
        if self.jacobian_mode != "auto":
            return super().value_and_jacobian(z, create_graph)
        return self.value_and_jacobian_product(z, torch.eye(z.shape[-1], dtype=z.dtype, device=z.device))

    def value_and_jacobian_product(self, z: torch.Tensor, V: torch.Tensor, create_graph: bool = False):
        """φ(z) and ∇φ(z)·V: :meth:`closed_form_product` in mode ``"auto"``.

        Args:
            z: ``(B, n_z)``.
            V: ``(B, n_z, k)`` or ``(n_z, k)``.
            create_graph: as :meth:`Basis.value_and_jacobian`.
        """
        if self.jacobian_mode != "auto":
            return super().value_and_jacobian_product(z, V, create_graph)
        return self.closed_form_product(z, V.to(z.dtype).expand(z.shape[0], *V.shape[-2:]))


class ModuleBasis(Basis):
    """Wrap any ``nn.Module`` mapping ``(B, n_z) → (B, N)`` as a basis.

    Args:
        module: the feature map.
        in_dim: n_z.
        size: N.
    """

    def __init__(self, module: nn.Module, in_dim: int, size: int):
        super().__init__()
        self.module = module
        self.in_dim = in_dim
        self.size = size

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """φ(z) = module(z).

        Args:
            z: ``(B, n_z)``.
        """
        return self.module(z)
