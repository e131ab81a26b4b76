"""What a component must be, checked when a problem is built: a plant's shapes and its
finite start, a reference's, a basis' (an ``nn.Module`` of the task's n_z, wrapped as a
:class:`~mwmr_torch.bases.ModuleBasis` where it is not a basis), the state cost's and the
probing signal's. A breach is one :class:`~mwmr_torch.core.config.ConfigError` naming the
config key and the component's spec, the same for a built-in and a plugin.
"""
from __future__ import annotations

import torch
from torch import nn

from ..bases import Basis, ModuleBasis
from ..core.config import ConfigError
from ..core.registry import one_line
from ..core.values import DTYPE
from ..plants import ControlAffinePlant


def contract(ok: bool, key: str, spec: str, what: str) -> None:
    if not ok:
        raise ConfigError(key, f"{spec} {what}")


def check_plant_kind(plant, spec: str) -> None:
    """A plugin plant is a ControlAffinePlant with positive integer sizes."""
    key = "plant.kind"
    contract(isinstance(plant, ControlAffinePlant), key, spec, "must build a mwmr_torch.plants.ControlAffinePlant, "
              f"got {type(plant).__name__}")
    for attr in ("state_dim", "input_dim"):
        v = getattr(plant, attr, None)
        contract(isinstance(v, int) and not isinstance(v, bool) and v > 0, key, spec,
                  f"needs a positive integer {attr}, got {v!r}")


def check_plant(plant, spec: str, x0: torch.Tensor) -> None:
    """f, g and dynamics of a plant of the right kind give the right shapes at x0."""
    key = "plant.kind"
    n, m = plant.state_dim, plant.input_dim
    x, B = x0, x0.shape[0]  # every member: per-member buffers have one row each
    calls = (("f(x)", lambda: plant.f(x), (B, n)), ("g(x)", lambda: plant.g(x), (B, n, m)),
             ("dynamics(x, u)", lambda: plant.dynamics(x, x.new_zeros(B, m)), (B, n)))
    for name, call, shape in calls:
        try:
            value = call()
        except Exception as exc:  # noqa: BLE001 - the plugin's own error, as one line
            raise ConfigError(key, f"{spec}: {name} failed on x0: {one_line(exc)}") from None
        got = tuple(value.shape) if torch.is_tensor(value) else type(value).__name__
        contract(got == shape, key, spec, f"{name} must be {shape} for x of shape ({B}, {n}); got {got}")


def check_reference(ref, spec: str, n: int) -> None:
    key = "task.reference.kind"
    contract(isinstance(ref, nn.Module), key, spec, f"must build an nn.Module, got {type(ref).__name__}")
    contract(getattr(ref, "dim", None) == n, key, spec, f"needs dim = {n} (the plant's state size), "
              f"got {getattr(ref, 'dim', None)!r}")
    try:
        xr0 = ref.initial_state()
        h = ref.h(xr0.reshape(1, -1))
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(key, f"{spec} failed: {one_line(exc)}") from None
    contract(tuple(xr0.shape) == (n,), key, spec, f"initial_state() must be ({n},), got {tuple(xr0.shape)}")
    contract(tuple(h.shape) == (1, n), key, spec, f"h(xr) must be (1, {n}), got {tuple(h.shape)}")


def as_basis(obj, spec: str, z_dim: int) -> Basis:
    """A basis from any nn.Module mapping (B, n_z) to (B, N): N from ``size`` or one trial call."""
    key = "basis.kind"
    contract(isinstance(obj, nn.Module), key, spec, f"must build an nn.Module, got {type(obj).__name__}")
    try:
        out = obj(torch.zeros(2, z_dim, dtype=DTYPE) + 0.1)
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(key, f"{spec} failed on a (2, {z_dim}) batch: {one_line(exc)}") from None
    contract(torch.is_tensor(out) and out.ndim == 2 and out.shape[0] == 2, key, spec,
              f"must map (B, {z_dim}) to (B, N); got {tuple(out.shape) if torch.is_tensor(out) else type(out).__name__}")
    size = getattr(obj, "size", None)
    size = out.shape[1] if not isinstance(size, int) else size
    contract(out.shape[1] == size, key, spec, f"says size = {size} but returns {out.shape[1]} features")
    if isinstance(obj, Basis):
        contract(getattr(obj, "in_dim", z_dim) == z_dim, key, spec, f"takes z ∈ R^{obj.in_dim}, the task has n_z = {z_dim}")
        return obj
    return ModuleBasis(obj, z_dim, size)


def check_lambda_m(lam, spec: str, z_dim: int) -> None:
    """λ_M² is an nn.Module mapping (B, n_z) to (B,), non-negative at a few trial states."""
    key = "cost.lambda_m.kind"
    contract(isinstance(lam, nn.Module), key, spec, f"must build an nn.Module, got {type(lam).__name__}")
    z = (2 * torch.rand(8, z_dim, generator=torch.Generator().manual_seed(0), dtype=DTYPE) - 1)
    try:
        with torch.no_grad():
            v = lam(z)
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(key, f"{spec} failed on a (8, {z_dim}) batch: {one_line(exc)}") from None
    got = tuple(v.shape) if torch.is_tensor(v) else type(v).__name__
    contract(got == (8,), key, spec, f"must map (B, {z_dim}) to (B,); got {got}")
    contract(bool(torch.isfinite(v).all() and (v >= 0).all()), key, spec, "must be finite and ≥ 0 (a state cost)")


def check_probing(probing, spec: str, m: int, B: int) -> None:
    key = "probing.kind"
    contract(isinstance(probing, nn.Module), key, spec, f"must build an nn.Module, got {type(probing).__name__}")
    n = probing(0.0)
    got = tuple(n.shape) if torch.is_tensor(n) else type(n).__name__
    contract(got in ((1, m), (B, m)), key, spec, f"forward(t) must be (1, {m}) or ({B}, {m}); got {got}")
