"""Initial weights Ŵ(0) (``critic.W0``, ``actor.W0``): a number, a list, ``{P: …}`` (V₀ = eᵀPe on
a polynomial basis' quadratic terms), ``lqr`` (the LQR's P of the linearized error system) and
fair starts ``{fit: lqr}`` / ``{fit: module:Name}``: a value and its policy fitted by least
squares on any basis, at points drawn in the extrapolation box.
"""
from __future__ import annotations

import torch

from ..bases import Basis
from ..bases.polynomial import quadratic_form_weights
from ..core.config import ConfigError
from ..core.registry import Registry, one_line
from ..core.values import DTYPE, matrix, vector
from ..tasks.cost import Cost
from ..tasks.task import TrackingTask


def initial_weights(value, basis: Basis, task, cost: Cost, cfg: dict, key: str) -> torch.Tensor:
    """Ŵ(0) from ``critic.W0`` / ``actor.W0``: a number (every weight), a list of N, ``{P: …}``
    (the weights of V₀ = eᵀPe on a polynomial basis' e_i e_j terms; P a number, a diagonal or
    a matrix) or ``lqr`` (the same with the P of the LQR of the linearized error system for the
    config's Q, R and discount: a start AT the answer, named as such in the config).

    Args:
        value: the config value.
        basis: the built basis.
        task: the built task (the error dimension, the model for ``lqr``).
        cost: the built cost (Q, R, γ for ``lqr``).
        cfg: the member's config.
        key: the config key, for messages.
    """
    if not isinstance(value, (str, dict)):
        return vector(value, basis.size, key)
    if isinstance(value, dict) and "fit" in value:
        return fitted_start(value, basis, task, cost, cfg, key)
    ne = task.error_dim
    if isinstance(value, str):
        if value != "lqr":
            raise ConfigError(key, f"must be a number, a list of {basis.size}, {{P: matrix}} or lqr; got {value!r}")
        P = torch.as_tensor(lqr_value(task, cost, cfg, key))
    else:
        if set(value) != {"P"}:
            raise ConfigError(key, f"a mapping must be {{P: matrix}} (V₀ = eᵀPe) or {{fit: lqr | module:Name}}; "
                                   f"got keys {sorted(value)}")
        P = matrix(value["P"], ne, f"{key}.P")
        if not torch.allclose(P, P.T):
            raise ConfigError(f"{key}.P", "must be symmetric")
    if not hasattr(basis, "exponents") and not hasattr(basis, "quadratic_index"):
        return fitted_quadratic_weights(basis, task, P.to(DTYPE), cfg, key)
    try:
        return quadratic_form_weights(basis, P.to(DTYPE))
    except ValueError as exc:
        raise ConfigError(key, str(exc)) from None


#: points of the least-squares fit of a quadratic start on a basis without e_i e_j terms
FIT_POINTS = 2048


def fit_points(task, cfg: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """The seeded points of a fitted start: z = (e, x_r(0)), e uniform in the box of
    ``critic.extrapolation.box`` (half-widths; where that box is over all of z, its error part):
    ``(FIT_POINTS, n_z)`` and their e ``(FIT_POINTS, n_e)``.

    Args:
        task: the built task.
        cfg: the member's config (its box and seed).
    """
    ne = task.error_dim
    raw = torch.as_tensor(cfg["critic"]["extrapolation"]["box"], dtype=DTYPE).reshape(-1)
    box = raw.expand(ne) if raw.numel() == 1 else raw[:ne]
    if box.numel() != ne or not bool((box > 0).all()):
        raise ConfigError("critic.extrapolation.box", f"a fitted start needs {ne} positive half-widths")
    g = torch.Generator().manual_seed(int(cfg["seed"]))
    e = (2 * torch.rand(FIT_POINTS, ne, generator=g, dtype=DTYPE) - 1) * box
    xr = task.reference.initial_state().to(DTYPE).expand(FIT_POINTS, -1) if task.reference_dim else e[:, :0]
    return torch.cat((e, xr), -1), e


def _lstsq(A: torch.Tensor, b: torch.Tensor, key: str) -> torch.Tensor:
    W = torch.linalg.lstsq(A, b.reshape(-1, 1), driver="gelsd").solution.reshape(-1)
    if not bool(torch.isfinite(W).all()):
        raise ConfigError(key, "the least-squares fit of the start on this basis failed (non-finite weights)")
    return W


def _actor_fit(basis: Basis, G: torch.Tensor, cost: Cost, z: torch.Tensor, u: torch.Tensor, key: str) -> torch.Tensor:
    """The Ŵa whose û(z) = −½R⁻¹(∇φ G)ᵀŴa (26) is the least-squares fit of u ``(P, m)`` at z (G = G(z))."""
    with torch.no_grad():
        _, dphi_G = basis.value_and_jacobian_product(z, G.to(z))
        A = -0.5 * torch.einsum("ij,pnj->pin", cost.R_inv.to(DTYPE), dphi_G.to(DTYPE))  # (P, m, N)
    return _lstsq(A.reshape(-1, A.shape[-1]), u.to(DTYPE), key)


def fitted_start(value: dict, basis: Basis, task, cost: Cost, cfg: dict, key: str) -> torch.Tensor:
    """Ŵ(0) from ``W0: {fit: lqr}`` or ``{fit: "module:Name"}``: a fair start on any basis.

    * ``lqr``: V₀ = eᵀPe with P the LQR's of the linearized error system (as ``W0: lqr``). The
      critic gets the weights of V₀ (exact on a basis holding the e_i e_j terms, else the
      least-squares fit at :func:`fit_points`); the actor the weights whose û matches V₀'s own
      policy −½R⁻¹G(z)ᵀ∇V₀ = −R⁻¹G(z)ᵀ(Pe; 0) — the LQR's −Ke where G is the linearization's —
      exact on a basis holding the quadratics (there both equal today's ``W0: lqr``), else fitted.
    * ``module:Name``: a plugin class (no arguments) with ``value(z) → (B,)``, a policy's value,
      and ``control(z) → (B, m)``, that stabilizing policy (u, the feedback part of τ); the
      critic is fitted to its value, the actor to its control, at :func:`fit_points`.

    Args:
        value: the ``{fit: …}`` mapping.
        basis: the built basis.
        task: the built task.
        cost: the built cost.
        cfg: the member's config.
        key: ``critic.W0`` or ``actor.W0``.
    """
    if set(value) != {"fit"}:
        raise ConfigError(key, f"a fitted start is {{fit: lqr}} or {{fit: module:Name}}; got keys {sorted(value)}")
    spec, actor = value["fit"], key.startswith("actor")
    z, e = fit_points(task, cfg)
    if spec == "lqr":
        P = torch.as_tensor(lqr_value(task, cost, cfg, key + ".fit"), dtype=DTYPE)
        try:
            return quadratic_form_weights(basis, P)  # exact: the basis holds V₀ and so its policy
        except (ValueError, AttributeError, TypeError):
            pass
        if not actor:
            return fitted_quadratic_weights(basis, task, P, cfg, key)
        _, G, _ = task.model(z)
        u = -(G[:, : task.error_dim].transpose(-1, -2) @ (e @ P).unsqueeze(-1)).squeeze(-1) @ cost.R_inv.T.to(DTYPE)
        return _actor_fit(basis, G, cost, z, u, key)
    if not isinstance(spec, str) or spec.count(":") != 1:
        raise ConfigError(key + ".fit", f"must be lqr or 'module:Name'; got {spec!r}")
    factory = Registry("fitted start").resolve(spec, key + ".fit", cfg["plugin_path"]).factory
    try:
        start = factory()
        with torch.no_grad():
            target = start.control(z) if actor else start.value(z)
        target = torch.as_tensor(target, dtype=DTYPE)
    except Exception as exc:  # noqa: BLE001 - the plugin's own error is the user's to see
        raise ConfigError(key + ".fit", f"{spec} failed: {one_line(exc)}") from None
    want = (FIT_POINTS, cost.R.shape[0]) if actor else (FIT_POINTS,)
    if tuple(target.shape) != want:
        raise ConfigError(key + ".fit", f"{spec}.{'control' if actor else 'value'} must give shape {want}, "
                                        f"got {tuple(target.shape)}")
    if actor:
        return _actor_fit(basis, task.model(z)[1], cost, z, target, key)
    with torch.no_grad():
        return _lstsq(basis(z).to(DTYPE), target, key)


def fitted_quadratic_weights(basis: Basis, task, P: torch.Tensor, cfg: dict, key: str) -> torch.Tensor:
    """The least-squares weights W with Wᵀφ(z) ≈ eᵀPe, for a basis without e_i e_j terms of its
    own (RBF, StaF, MLP): fitted at 2,048 seeded points z = (e, x_r(0)), e uniform in the
    box of ``critic.extrapolation.box`` (half-widths; where that box is over all of z, its
    error part) — the region the learner is asked to know. The fit's relative rms error
    is not zero: a start near, not at, V₀.

    Args:
        basis: the built basis.
        task: the built task.
        P: symmetric ``(n_e, n_e)``.
        cfg: the member's config.
        key: the config key, for messages.
    """
    z, e = fit_points(task, cfg)
    with torch.no_grad():
        return _lstsq(basis(z).to(DTYPE), ((e @ P) * e).sum(-1), key)


def lqr_value(task, cost: Cost, cfg: dict, key: str):
    """P of the LQR of the task's linearized error system for the config's Q, R and discount
    γ (the CARE of (A − γI/2, B)): the plant's closed form where it has one
    (``error_linearization``: the robot's tracking, a linear plant's regulation), else the
    task's error dynamics linearized by autograd.

    Args:
        task: the built task.
        cost: the built cost.
        cfg: the member's config (for γ).
        key: the config key, for messages.
    """
    from ..controllers.lqr import care, linearization

    # the plant's closed form where it has one (the robot's tracking, a linear plant's
    # regulation), else its error dynamics linearized at e = 0 (and x_r(0)) by autograd
    closed = task.plant.error_linearization(isinstance(task, TrackingTask))
    A, B = closed if closed is not None else (M.numpy() for M in linearization(task))
    gamma = float(cfg["cost"]["discount"])
    try:
        return care(A, B, cost.Q.cpu().numpy(), cost.R.cpu().numpy(), gamma)
    except ValueError as exc:
        raise ConfigError(key, f"lqr: {exc}") from None
