"""Autograd's φ and ∇φ·V of a forward-only basis as a plain aten graph, for compiled loops.

The exporter (``torch.export``, strict) cannot capture ``torch.autograd.grad`` or functorch's
transforms inside a ``while_loop`` body. ``make_fx`` runs autograd's ∇φ·V once, ahead of the
export, and records the plain aten operations it dispatches: a graph that the exporter inlines
like any other code (reverse mode twice,
:func:`product_by_reverse_mode`). The graph takes the basis'
own tensors as inputs (so the loop's values, and a checkpoint's, flow through it) and its row
count and k are symbolic (so one trace serves every call site: the trajectory, the
extrapolation points, the actor's ∇φG, per-member batches of any size).

:func:`prepared` traces every forward-only basis of a module before a compile;
:func:`product` is what :class:`~mwmr_torch.bases.base.Basis` calls while compiling.
"""
from __future__ import annotations

import contextlib
import functools
import warnings
import weakref

import torch
from torch import nn
from torch.func import functional_call

from ..core.errors import BasisTraceError  # noqa: F401 - its home, re-exported

#: example sizes of the symbolic trace: primes that no basis' own tensor sizes are likely to
#: equal (make_fx assumes sizes equal at the trace are equal always)
_ROWS, _DIRECTIONS = 1009, 1013

_GRAPHS: "weakref.WeakKeyDictionary[nn.Module, dict]" = weakref.WeakKeyDictionary()


def product_by_reverse_mode(basis, z: torch.Tensor, V: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """φ(z) ``(B, N)`` and ∇φ(z)·V ``(B, N, k)`` by reverse-mode autograd alone: w = ∇φᵀu is
    linear in u, so the gradient of w·v in u is ∇φ·v (two backward passes, on z repeated k
    times, one copy per direction). Reverse mode because ``make_fx`` traces it with symbolic
    sizes faithfully (as AOTAutograd does), where forward mode bakes a size into its zero
    tangents.

    Args:
        basis: the feature map ``(B, n_z) → (B, N)``.
        z: ``(B, n_z)``.
        V: ``(B, n_z, k)``.
    """
    B, n, k = V.shape
    with torch.enable_grad():
        zz = z.detach().repeat(k, 1).requires_grad_(True)
        phi = basis(zz)
        u = torch.zeros_like(phi).requires_grad_(True)
        (w,) = torch.autograd.grad(phi, zz, u, create_graph=True)            # ∇φᵀu
        (dphi_V,) = torch.autograd.grad(w, u, V.permute(2, 0, 1).reshape(k * B, n))   # ∇φ·v
    return phi[:B].detach(), dphi_V.reshape(k, B, -1).permute(1, 2, 0)


def _own_tensors(basis: nn.Module) -> tuple[list[str], list[torch.Tensor]]:
    named = list(basis.named_parameters()) + list(basis.named_buffers())
    return [n for n, _ in named], [v for _, v in named]


def trace(basis: nn.Module, dtype: torch.dtype, device) -> tuple[list[str], torch.fx.GraphModule]:
    """The aten graph of :func:`product_by_reverse_mode` over the basis' own tensors: ``(names, graph)``,
    ``graph(*tensors, z, V) → (φ, ∇φ·V)`` for any row count and k.

    Args:
        basis: a basis with ``in_dim``.
        dtype: the dtype of z and V.
        device: their device.

    Raises:
        BasisTraceError: ``forward`` cannot be traced (said in one line, with the cause).
    """
    from torch.fx.experimental.proxy_tensor import make_fx

    names, tensors = _own_tensors(basis)

    def product(*args):
        *values, z, V = args
        params = dict(zip(names, values))
        return product_by_reverse_mode(lambda zz: functional_call(basis, params, (zz,)), z, V)

    nz = int(basis.in_dim)
    z = torch.zeros(_ROWS, nz, dtype=dtype, device=device)
    V = torch.zeros(_ROWS, nz, _DIRECTIONS, dtype=dtype, device=device)
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch's notes on the way (a tensor turned to a scalar: the error says it)
            graph = make_fx(product, tracing_mode="symbolic")(*[t.detach() for t in tensors], z, V)
    except Exception as exc:  # noqa: BLE001 - told whole, in one line
        cause = " ".join(str(exc).split())[:400]
        raise BasisTraceError(
            f"the basis {type(basis).__name__} cannot be traced for the compiled loop: its forward depends on "
            f"tensor values in Python (a branch, a loop or .item() on a tensor, a NumPy call) or calls what "
            f"autograd cannot differentiate twice ({type(exc).__name__}: {cause})") from None
    return names, graph


def needs_trace(basis: nn.Module) -> bool:
    """Whether ``basis`` takes ∇φ from autograd (no closed form for it): a
    :class:`~mwmr_torch.bases.base.Basis` whose :attr:`~mwmr_torch.bases.base.Basis.autograd_jacobian` says so.

    Args:
        basis: any module.
    """
    return bool(getattr(basis, "autograd_jacobian", False))


@contextlib.contextmanager
def prepared(module: nn.Module, dtype: torch.dtype, device):
    """Trace every basis inside ``module`` that takes ∇φ from autograd, for a compile of it in
    ``dtype`` on ``device``; the traces are dropped on leaving.

    Args:
        module: the right-hand side (or any module holding bases).
        dtype: the state's dtype.
        device: the state's device.

    Raises:
        BasisTraceError: a basis cannot be traced.
    """
    bases = _traced_into(module, dtype, device)
    try:
        yield bases
    finally:
        for b in bases:
            _GRAPHS.get(b, {}).pop((dtype, str(device)), None)


def keep(module: nn.Module, dtype: torch.dtype, device) -> None:
    """:func:`prepared` without the drop: the traces stay while the bases live (for a
    ``torch.compile`` that traces lazily, at its first call).

    Args:
        module: the module holding bases.
        dtype: the state's dtype.
        device: the state's device.
    """
    _traced_into(module, dtype, device)


def _traced_into(module: nn.Module, dtype: torch.dtype, device) -> list:
    """Trace the bases inside ``module`` that need it and are not traced for ``dtype`` on
    ``device`` yet; returns every basis inside it that needs a trace."""
    bases = [m for m in module.modules() if needs_trace(m)]
    for b in bases:
        if (dtype, str(device)) not in _GRAPHS.get(b, {}):
            _GRAPHS.setdefault(b, {})[(dtype, str(device))] = trace(b, dtype, device)
    return bases


def product(basis: nn.Module, z: torch.Tensor, V: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """φ(z) and ∇φ(z)·V through the basis' traced graph, with its current tensors (inside
    ``functional_call``: the compiled loop's inputs).

    Args:
        basis: a basis traced by :func:`prepared` for z's dtype and device.
        z: ``(B, n_z)``.
        V: ``(B, n_z, k)`` or ``(n_z, k)``.
    """
    got = _GRAPHS.get(basis, {}).get((z.dtype, str(z.device)))
    if got is None:
        raise BasisTraceError(f"the basis {type(basis).__name__} takes ∇φ from autograd and was not traced for "
                              f"this compile (mwmr_torch.bases.traced.prepared)")
    names, graph = got
    V = V.to(z.dtype).expand(z.shape[0], *V.shape[-2:])
    values = [functools.reduce(getattr, n.split("."), basis) for n in names]
    return tuple(graph(*values, z, V))
