"""Known optima V*(x), u*(x) of regulation problems: what a learned value and policy are
scored against.

Where one comes from, in order:

* **The plant's own**: a plant (built-in or plugin) that defines ``optimal_value(x) → (B,)``
  (and optionally ``optimal_control(x) → (B, m)``; else u* = −½R⁻¹gᵀ∇V* by autograd). Its
  ``optimal_cost`` — ``{"Q": matrix, "R": matrix}`` or ``{"q": callable x → (B,), "R": matrix}``
  — names the running cost V* is optimal for; the config's cost (Q, λ_M², R) is checked
  against it at random states, and a different cost has no known optimum (a policy could
  beat a V* of another cost). A plant without ``optimal_cost`` is taken at its word.
* **A linear plant** (``linear``, or any plant with buffers ``A``, ``B`` whose f and g are Ax
  and B): V*(x) = xᵀPx with P the CARE's for the config's cost, whenever the config's state
  cost (Q and λ_M²) is a quadratic form — found by polarization and checked at random states.

Only undiscounted regulation has one here (a discount or a tracking task changes the
problem; the flagship is scored against its LQR instead, docs/RESEARCH.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from ..core.values import DTYPE

#: states drawn to compare costs: uniform in this box (a cost that matches there matches)
CHECK_BOX = 2.0
CHECK_POINTS = 64


@dataclass
class KnownOptimum:
    """V* and u* of a problem.

    Attributes:
        value: ``x (B, n) → (B,)``.
        control: ``x (B, n) → (B, m)``.
        source: ``"plant"`` (its ``optimal_value``) or ``"care"`` (a linear plant's Riccati).
        checked: whether the config's cost was checked against the one V* is optimal for.
        P: the CARE's P for ``"care"`` (as a list), else None.
    """

    value: Callable[[torch.Tensor], torch.Tensor]
    control: Callable[[torch.Tensor], torch.Tensor]
    source: str
    checked: bool
    P: list | None = None


def _draw(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (2 * torch.rand(CHECK_POINTS, n, generator=g, dtype=DTYPE) - 1) * CHECK_BOX


def known_optimum(task, cost) -> tuple[KnownOptimum | None, str]:
    """The known optimum of a task under a cost, or None with the reason there is none.

    Args:
        task: the built task (its ``plant`` is the model the optimum is of).
        cost: the built :class:`~mwmr_torch.tasks.cost.Cost`.

    Returns:
        (the optimum or None, a one-line reason or note).
    """
    from ..tasks.task import RegulationTask

    if not isinstance(task, RegulationTask):
        return None, "only regulation tasks have a known optimum here (tracking is scored against its LQR)"
    if bool((cost.discount != 0).any()):
        return None, "the cost is discounted: the known optima are of undiscounted costs"
    plant = task.plant
    if callable(getattr(plant, "optimal_value", None)):
        return _from_plant(plant, cost)
    if _is_linear(plant):
        return _from_care(plant, cost)
    return None, f"{type(plant).__name__} defines no optimal_value and is not linear"


def _state_cost(cost, x: torch.Tensor) -> torch.Tensor:
    return cost.state_cost(x.to(cost.Q))


def _from_plant(plant, cost) -> tuple[KnownOptimum | None, str]:
    spec = getattr(plant, "optimal_cost", None)
    n = plant.state_dim
    checked = spec is not None
    if checked:
        x = _draw(n)
        if "q" in spec:
            want = torch.as_tensor(spec["q"](x), dtype=DTYPE)
        else:
            Q = torch.as_tensor(spec["Q"], dtype=DTYPE)
            want = ((x @ Q) * x).sum(-1)
        R = torch.as_tensor(spec["R"], dtype=DTYPE).reshape(cost.R.shape)
        got = _state_cost(cost, x).to(DTYPE)
        if not torch.allclose(got, want, rtol=1e-9, atol=1e-12) or not torch.allclose(cost.R.to(DTYPE), R):
            return None, (f"the config's cost differs from the one {type(plant).__name__}'s V* is optimal for "
                          f"(its optimal_cost {_show(spec)})")
    control = getattr(plant, "optimal_control", None)
    if not callable(control):
        def control(x, _plant=plant, _cost=cost):
            return hjb_control(_plant, _cost.R_inv.to(x), _plant.optimal_value, x)
    note = "V* of the plant" + ("" if checked else " (its cost unchecked: the plant names no optimal_cost)")
    return KnownOptimum(plant.optimal_value, control, "plant", checked), note


def _show(spec: dict) -> str:
    return "{" + ", ".join(f"{k}: {'<function>' if callable(v) else v}" for k, v in spec.items()) + "}"


def _is_linear(plant) -> bool:
    A, B = getattr(plant, "A", None), getattr(plant, "B", None)
    if not (torch.is_tensor(A) and torch.is_tensor(B)) or A.ndim != 2 or B.ndim != 2:
        return False
    x = _draw(plant.state_dim, 1).to(A)
    with torch.no_grad():
        return torch.allclose(plant.f(x), x @ A.T) and torch.allclose(plant.g(x), B.expand(x.shape[0], -1, -1))


def quadratic_state_cost(cost, n: int) -> torch.Tensor | None:
    """The matrix Q with state_cost(x) = xᵀQx for every x (polarization, checked at random
    states), or None where the config's state cost (Q, λ_M²) is not a quadratic form.

    Args:
        cost: the built cost.
        n: the state dimension.
    """
    eye = torch.eye(n, dtype=DTYPE)
    with torch.no_grad():
        d = _state_cost(cost, eye).to(DTYPE)
        pairs = _state_cost(cost, (eye.unsqueeze(0) + eye.unsqueeze(1)).reshape(-1, n)).to(DTYPE).reshape(n, n)
        Q = (pairs - d.unsqueeze(0) - d.unsqueeze(1)) / 2
        x = _draw(n, 2)
        ok = torch.allclose(_state_cost(cost, x).to(DTYPE), ((x @ Q) * x).sum(-1), rtol=1e-9, atol=1e-12)
    return Q if ok else None


def _from_care(plant, cost) -> tuple[KnownOptimum | None, str]:
    from ..controllers.lqr import care

    Q = quadratic_state_cost(cost, plant.state_dim)
    if Q is None:
        return None, "the linear plant's state cost (Q and λ_M²) is not a quadratic form: no CARE optimum"
    A, B = plant.A.detach().cpu().to(DTYPE), plant.B.detach().cpu().to(DTYPE)
    try:
        P = torch.as_tensor(care(A.numpy(), B.numpy(), Q.numpy(), cost.R.cpu().to(DTYPE).numpy()))
    except ValueError as exc:
        return None, f"the CARE has no stabilizing solution: {exc}"
    K = torch.linalg.solve(cost.R.cpu().to(DTYPE), B.T @ P)  # u* = −R⁻¹BᵀPx

    def value(x):
        return ((x @ P.to(x)) * x).sum(-1)

    def control(x):
        return -x @ K.T.to(x)

    return KnownOptimum(value, control, "care", True, P.tolist()), "V* = xᵀPx of the CARE"


#: points of a region above two dimensions (seeded uniform); a 41×41 grid in two, 61 in one
REGION_POINTS = 4096
REGION_GRID = 41


def region_points(n: int, region, seed: int = 0) -> torch.Tensor:
    """The fixed evaluation set of a region |x_i| ≤ b_i: a 41×41 grid for n = 2 (61 points on a
    line for n = 1), else 4,096 seeded uniform points, ``(M, n)``.

    Args:
        n: the state dimension.
        region: the box half-widths (a number or n of them), positive.
        seed: the draw's seed (n > 2).
    """
    b = torch.as_tensor(region, dtype=DTYPE).reshape(-1)
    b = b.expand(n) if b.numel() == 1 else b
    if n <= 2:
        axis = torch.linspace(-1, 1, REGION_GRID if n == 2 else 61, dtype=DTYPE)
        unit = torch.stack(torch.meshgrid(*[axis] * n, indexing="ij"), -1).reshape(-1, n)
    else:
        g = torch.Generator().manual_seed(seed)
        unit = 2 * torch.rand(REGION_POINTS, n, generator=g, dtype=DTYPE) - 1
    return unit * b


def region_value_error(basis, task, optimum: KnownOptimum, region, seed: int = 0,
                       dtype: torch.dtype = DTYPE) -> Callable:
    """``Wc (N,) → rms(V̂ − V*) / rms V*`` over :func:`region_points` of the region: how well
    the critic knows V* where the learner is asked to, not only along its own trajectory.

    Args:
        basis: the learner's basis.
        task: the regulation task (z = x).
        optimum: the known optimum.
        region: the box half-widths.
        seed: the draw's seed (n > 2).
        dtype: the basis' dtype.
    """
    x = region_points(task.error_dim, region, seed).to(dtype)
    with torch.no_grad():
        Phi = basis(task.z(x, x[:, :0]))
        V = optimum.value(x).to(Phi)
        scale = float(V.pow(2).mean().sqrt())

    def error(Wc) -> float:
        W = torch.as_tensor(Wc, dtype=Phi.dtype).reshape(-1)
        with torch.no_grad():
            return float((Phi @ W - V).pow(2).mean().sqrt()) / scale

    return error


def hjb_control(plant, R_inv: torch.Tensor, value: Callable, x: torch.Tensor) -> torch.Tensor:
    """u = −½R⁻¹g(x)ᵀ∇V(x), ∇V by autograd, ``(B, m)``.

    Args:
        plant: the plant (its g).
        R_inv: R⁻¹ ``(m, m)``.
        value: V, ``x (B, n) → (B,)``.
        x: states ``(B, n)``.
    """
    dV = value_gradient(value, x)
    return -0.5 * ((plant.g(x).transpose(-1, -2) @ dV.unsqueeze(-1)).squeeze(-1) @ R_inv.T)


def value_gradient(value: Callable, x: torch.Tensor) -> torch.Tensor:
    """∇V(x) by autograd, ``(B, n)``.

    Args:
        value: V, ``x (B, n) → (B,)``.
        x: states ``(B, n)``.
    """
    with torch.enable_grad():
        x = x.detach().requires_grad_(True)
        (dV,) = torch.autograd.grad(value(x).sum(), x)
    return dV


def hjb_residual(plant, cost, value: Callable, x: torch.Tensor) -> torch.Tensor:
    """q(x) + ∇Vᵀf − ¼∇VᵀgR⁻¹gᵀ∇V at x, ``(B,)``: zero for the optimal value (the HJB
    equation of an undiscounted control-affine problem).

    Args:
        plant: the plant (f, g).
        cost: the cost (its state cost q and R).
        value: V, ``x (B, n) → (B,)``.
        x: states ``(B, n)``.
    """
    dV = value_gradient(value, x)
    gdV = (plant.g(x).transpose(-1, -2) @ dV.unsqueeze(-1)).squeeze(-1)   # (B, m)
    return cost.state_cost(x) + (dV * plant.f(x)).sum(-1) - 0.25 * ((gdV @ cost.R_inv.T.to(x)) * gdV).sum(-1)
