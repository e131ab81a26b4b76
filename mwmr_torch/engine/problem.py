"""From validated configs to a ready-to-integrate problem (one config or a batch of them).

Every component is resolved through its registry (:mod:`mwmr_torch.engine.components`): a built-in
name or ``module:Name``, called with its section's ``params``. Members of a batch may differ
in the per-member keys (:func:`per_member_keys`: initial state and weights, Γ₀, discount,
and whatever each chosen component declares per member — slip, gains, probing scale); every
other key must agree. Everything is built in float64 on the CPU, checked against its
contract, then moved to the config's ``device`` and ``dtype``.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from ..analysis.optimum import KnownOptimum, known_optimum, region_value_error
from ..bases import Basis, ModuleBasis
from ..bases.polynomial import quadratic_form_weights
from ..bases.training import BellmanTrainer
from ..core.config import DEFAULTS, PER_MEMBER, ConfigError, dotted
from ..core.registry import Component, Registry, create, one_line
from ..core.values import DTYPE, check_psd, matrix, vector
from ..learning.actor import Actor
from ..learning.critic import Critic
from ..learning.extrapolation import Extrapolation
from ..learning.laws import ActorLaw, CriticLaw
from ..learning.learner import OnlineActorCritic
from ..plants import ControlAffinePlant
from ..solvers import RK4, Solver, make_solver
from ..tasks.cost import Cost
from ..tasks.task import RegulationTask, TrackingTask
from .components import REGISTRIES

__all__ = ["Problem", "build", "build_extrapolation", "build_trainer", "per_member_keys", "matrix", "vector"]

#: Per-member keys of the framework itself (marked in the schema: the learner's initial state
#: and weights, Γ₀, the discount); a component adds the arguments its ``per_member`` lists.
FRAMEWORK_PER_MEMBER = PER_MEMBER
IGNORED_FOR_BATCH = [("name",), ("seed",)]

#: component choice → (its section, the section's keys that the framework consumes itself)
SECTIONS = {
    ("plant", "kind"): (("plant",), {"kind", "params", "x0"}),
    ("task", "reference", "kind"): (("task", "reference"), {"kind", "params"}),
    ("basis", "kind"): (("basis",), {"kind", "params", "train"}),
    ("critic", "law"): (("critic",), {"law", "params", "W0", "Gamma0", "extrapolation"}),
    ("actor", "law"): (("actor",), {"law", "params", "W0"}),
    ("probing", "kind"): (("probing",), {"kind", "params"}),
    ("cost", "lambda_m", "kind"): (("cost", "lambda_m"), {"kind", "params"}),
}

DTYPES = {"float64": torch.float64, "float32": torch.float32}


@dataclass
class Problem:
    """Everything one integration needs.

    Attributes:
        learner: the closed-loop ODE.
        solver: the stepper.
        y0: joint initial state ``(B, D)``.
        configs: the member configs.
        trainer: the slow-time-scale trainer of the basis' hidden layers (None: fixed).
        components: where each component came from, by config key
            (``{"builtin": name}`` or ``{"module", "name", "file"}``; ``{"given": class}`` for
            a basis passed from Python).
        optimum: the problem's known optimum V*, u* (:mod:`mwmr_torch.analysis.optimum`), or None.
        optimum_note: where the optimum comes from, or why there is none.
    """

    learner: OnlineActorCritic
    solver: Solver
    y0: torch.Tensor
    configs: list
    trainer: BellmanTrainer | None = None
    components: dict = field(default_factory=dict)
    optimum: KnownOptimum | None = None
    optimum_note: str = ""


def region_value_error_of(problem: "Problem", member: int):
    """The region value error of member ``member`` (:func:`~mwmr_torch.analysis.optimum.region_value_error`
    over the box |x_i| ≤ ‖x0‖∞, the bench's default region; 1 where x0 = 0), or None without a
    known optimum.

    Args:
        problem: the built problem.
        member: the batch member (its x0 sets the box).
    """
    if problem.optimum is None:
        return None
    L = problem.learner
    x0 = problem.y0[member, L.slices["x"]]
    largest = float(x0.abs().max()) if x0.numel() else 0.0
    return region_value_error(L.basis, L.task, problem.optimum, largest if largest > 0 else 1.0,
                              problem.configs[member]["seed"], problem.y0.dtype)


def applicable(cfg: dict) -> dict:
    """The config with only the keys that apply to the run's components, for HParams: of each
    component's section the framework's own keys and those its factory takes (a ``**kwargs``
    factory: those the config sets), the extrapolation section only with points, no ``compare``
    section (it is compare's). The same rule for built-ins and plugins.

    Args:
        cfg: a resolved config.
    """
    out = copy.deepcopy(cfg)
    for key, comp in resolve_components(cfg).items():
        path, framework = SECTIONS[key]
        section, defaults = _get(out, path), _get(DEFAULTS, path)
        names, any_kw = comp.signature()
        for name in list(section):
            if name in framework or name in names:
                continue
            if not (any_kw and name in defaults and section[name] != defaults[name]):
                del section[name]
    if not out["critic"]["extrapolation"]["points"]:
        out["critic"]["extrapolation"] = {"points": 0}
    out.pop("compare", None)
    return out


def _get(cfg, path):
    for p in path:
        cfg = cfg[p]
    return cfg


def _set(cfg, path, value):
    for p in path[:-1]:
        cfg = cfg[p]
    cfg[path[-1]] = value


def resolve_components(cfg: dict) -> dict[tuple, Component]:
    """Every component choice of a config, resolved (imports plugins; nothing is built).

    Args:
        cfg: validated config.

    Raises:
        ConfigError: an unknown name or a ``module:Name`` that cannot be imported.
    """
    return {key: REGISTRIES[key].resolve(_get(cfg, key), dotted(key), cfg["plugin_path"]) for key in SECTIONS}


def per_member_keys(cfg: dict, components: dict | None = None) -> list[tuple]:
    """The keys batch members may differ in: the framework's (:data:`FRAMEWORK_PER_MEMBER`)
    and each chosen component's ``per_member`` arguments (section keys or ``params``).

    Args:
        cfg: validated config.
        components: its resolved components (resolved here when None).
    """
    components = components or resolve_components(cfg)
    keys = list(FRAMEWORK_PER_MEMBER)
    for ckey, comp in components.items():
        path, framework = SECTIONS[ckey]
        section = _get(cfg, path)
        for name in comp.per_member:
            if name in section["params"]:
                keys.append(path + ("params", name))
            elif name in section and name not in framework:
                keys.append(path + (name,))
    return keys


def _per_member_value(cfgs, path):
    try:
        return torch.tensor([float(_get(c, path)) for c in cfgs], dtype=DTYPE)
    except (TypeError, ValueError):
        raise ConfigError(dotted(path), "is a per-member value: it must be a single number") from None


def _component(cfgs: list[dict], ckey: tuple, comp: Component, context: dict):
    """Build one component for a batch: section keys and params, per-member ones stacked."""
    path, framework = SECTIONS[ckey]
    section, defaults = _get(cfgs[0], path), _get(DEFAULTS, path)
    per = set(comp.per_member)
    kwargs = {}
    for name in section:
        if name in framework:
            continue
        value = _per_member_value(cfgs, path + (name,)) if name in per else section[name]
        kwargs[name] = (value, any(_get(c, path)[name] != defaults[name] for c in cfgs))
    params = {k: (_per_member_value(cfgs, path + ("params", k)) if k in per else v)
              for k, v in section["params"].items()}
    return create(comp, dotted(ckey), params, kwargs, {**context, "seed": cfgs[0]["seed"]})


def _check_shared(cfgs: list[dict], keys: list[tuple]) -> None:
    def strip(c):
        c = copy.deepcopy(c)
        for path in keys + IGNORED_FOR_BATCH:
            _set(c, path, None)
        return c

    first = strip(cfgs[0])
    for i, c in enumerate(cfgs[1:], 1):
        other = strip(c)
        if other != first:
            diff = _first_difference(first, other)
            raise ConfigError(diff, f"differs between batch members 0 and {i}; only {', '.join(map(dotted, keys))} may")


def _first_difference(a, b, path=()):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in a:
            if a[k] != b.get(k):
                return _first_difference(a[k], b.get(k), path + (k,))
    return ".".join(path)


def _contract(ok: bool, key: str, spec: str, what: str) -> None:
    if not ok:
        raise ConfigError(key, f"{spec} {what}")


def _check_plant_kind(plant, spec: str) -> None:
    """A plugin plant is a ControlAffinePlant with positive integer sizes."""
    key = "plant.kind"
    _contract(isinstance(plant, ControlAffinePlant), key, spec, "must build a mwmr_torch.plants.ControlAffinePlant, "
              f"got {type(plant).__name__}")
    for attr in ("state_dim", "input_dim"):
        v = getattr(plant, attr, None)
        _contract(isinstance(v, int) and not isinstance(v, bool) and v > 0, key, spec,
                  f"needs a positive integer {attr}, got {v!r}")


def _check_plant(plant, spec: str, x0: torch.Tensor) -> None:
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
        _contract(got == shape, key, spec, f"{name} must be {shape} for x of shape ({B}, {n}); got {got}")


def _check_reference(ref, spec: str, n: int) -> None:
    key = "task.reference.kind"
    _contract(isinstance(ref, nn.Module), key, spec, f"must build an nn.Module, got {type(ref).__name__}")
    _contract(getattr(ref, "dim", None) == n, key, spec, f"needs dim = {n} (the plant's state size), "
              f"got {getattr(ref, 'dim', None)!r}")
    try:
        xr0 = ref.initial_state()
        h = ref.h(xr0.reshape(1, -1))
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(key, f"{spec} failed: {one_line(exc)}") from None
    _contract(tuple(xr0.shape) == (n,), key, spec, f"initial_state() must be ({n},), got {tuple(xr0.shape)}")
    _contract(tuple(h.shape) == (1, n), key, spec, f"h(xr) must be (1, {n}), got {tuple(h.shape)}")


def _as_basis(obj, spec: str, z_dim: int) -> Basis:
    """A basis from any nn.Module mapping (B, n_z) to (B, N): N from ``size`` or one trial call."""
    key = "basis.kind"
    _contract(isinstance(obj, nn.Module), key, spec, f"must build an nn.Module, got {type(obj).__name__}")
    try:
        out = obj(torch.zeros(2, z_dim, dtype=DTYPE) + 0.1)
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(key, f"{spec} failed on a (2, {z_dim}) batch: {one_line(exc)}") from None
    _contract(torch.is_tensor(out) and out.ndim == 2 and out.shape[0] == 2, key, spec,
              f"must map (B, {z_dim}) to (B, N); got {tuple(out.shape) if torch.is_tensor(out) else type(out).__name__}")
    size = getattr(obj, "size", None)
    size = out.shape[1] if not isinstance(size, int) else size
    _contract(out.shape[1] == size, key, spec, f"says size = {size} but returns {out.shape[1]} features")
    if isinstance(obj, Basis):
        _contract(getattr(obj, "in_dim", z_dim) == z_dim, key, spec, f"takes z ∈ R^{obj.in_dim}, the task has n_z = {z_dim}")
        return obj
    return ModuleBasis(obj, z_dim, size)


def _check_lambda_m(lam, spec: str, z_dim: int) -> None:
    """λ_M² is an nn.Module mapping (B, n_z) to (B,), non-negative at a few trial states."""
    key = "cost.lambda_m.kind"
    _contract(isinstance(lam, nn.Module), key, spec, f"must build an nn.Module, got {type(lam).__name__}")
    z = (2 * torch.rand(8, z_dim, generator=torch.Generator().manual_seed(0), dtype=DTYPE) - 1)
    try:
        with torch.no_grad():
            v = lam(z)
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(key, f"{spec} failed on a (8, {z_dim}) batch: {one_line(exc)}") from None
    got = tuple(v.shape) if torch.is_tensor(v) else type(v).__name__
    _contract(got == (8,), key, spec, f"must map (B, {z_dim}) to (B,); got {got}")
    _contract(bool(torch.isfinite(v).all() and (v >= 0).all()), key, spec, "must be finite and ≥ 0 (a state cost)")


def _check_probing(probing, spec: str, m: int, B: int) -> None:
    key = "probing.kind"
    _contract(isinstance(probing, nn.Module), key, spec, f"must build an nn.Module, got {type(probing).__name__}")
    n = probing(0.0)
    got = tuple(n.shape) if torch.is_tensor(n) else type(n).__name__
    _contract(got in ((1, m), (B, m)), key, spec, f"forward(t) must be (1, {m}) or ({B}, {m}); got {got}")


def build(cfgs: dict | list[dict], basis: Basis | nn.Module | None = None) -> Problem:
    """Build the problem of one validated config or a batch of them.

    Args:
        cfgs: a config dict (batch of one) or a list of configs that differ only in
            :func:`per_member_keys`.
        basis: a basis to use instead of the config's ``basis`` section (any
            :class:`~mwmr_torch.bases.Basis` or ``nn.Module`` mapping ``(B, n_z)`` to
            ``(B, N)``); its ``in_dim`` must be the task's n_z.

    Raises:
        ConfigError: for any value that does not fit the problem (shapes, definiteness,
            a plugin that breaks its contract), before anything runs.
    """
    cfgs = [cfgs] if isinstance(cfgs, dict) else list(cfgs)
    cfg = cfgs[0]
    comps = resolve_components(cfg)
    _check_shared(cfgs, per_member_keys(cfg, comps))
    origins = {dotted(k): c.origin for k, c in comps.items()}
    torch.manual_seed(cfg["seed"])
    B = len(cfgs)

    plant = _component(cfgs, ("plant", "kind"), comps[("plant", "kind")], {})
    spec = comps[("plant", "kind")].spec
    _check_plant_kind(plant, spec)
    n = plant.state_dim
    x0 = torch.stack([torch.zeros(n, dtype=DTYPE) if c["plant"]["x0"] is None else vector(c["plant"]["x0"], n, "plant.x0")
                      for c in cfgs])
    _check_plant(plant, spec, x0)
    # the learner's model: the nominal plant (a slipping robot's model has no slip)
    slipping = "slip" in comps[("plant", "kind")].per_member
    model = _component([dict(c, plant=dict(c["plant"], slip=0.0)) for c in cfgs[:1]], ("plant", "kind"),
                       comps[("plant", "kind")], {}) if slipping else plant
    m = plant.input_dim

    if cfg["task"]["kind"] == "regulation":
        task = RegulationTask(model)
    else:
        if n % 2:
            raise ConfigError("task.kind", f"tracking needs a (position, velocity) state; this plant has {n} states")
        rspec = comps[("task", "reference", "kind")]
        ref = _component(cfgs, ("task", "reference", "kind"), rspec, {"dim": n})
        _check_reference(ref, rspec.spec, n)
        task = TrackingTask(model, ref)

    if basis is None:
        bspec = comps[("basis", "kind")]
        basis = _as_basis(_component(cfgs, ("basis", "kind"), bspec, {"z_dim": task.z_dim, "error_dim": task.error_dim}),
                          bspec.spec, task.z_dim)
    else:
        origins["basis.kind"] = {"given": type(basis).__qualname__}
        if not isinstance(basis, Basis) and getattr(basis, "in_dim", task.z_dim) == task.z_dim:
            basis = _as_basis(basis, type(basis).__qualname__, task.z_dim)
        elif basis.in_dim != task.z_dim:
            raise ConfigError("basis", f"the given basis takes z ∈ R^{basis.in_dim}, the task has n_z = {task.z_dim}")
    N = basis.size

    Q = matrix(cfg["cost"]["Q"], task.error_dim, "cost.Q")
    check_psd(Q, "cost.Q", strict=False)
    R = matrix(cfg["cost"]["R"], m, "cost.R")
    check_psd(R, "cost.R", strict=True)
    lspec = comps[("cost", "lambda_m", "kind")]
    lam = _component(cfgs, ("cost", "lambda_m", "kind"), lspec, {"error_dim": task.error_dim, "z_dim": task.z_dim})
    _check_lambda_m(lam, lspec.spec, task.z_dim)
    cost = Cost(Q, R, _per_member_value(cfgs, ("cost", "discount")), lam)

    critic_law = _component(cfgs, ("critic", "law"), comps[("critic", "law")], {})
    _contract(isinstance(critic_law, CriticLaw), "critic.law", comps[("critic", "law")].spec,
              "must build a mwmr_torch.learning.laws.CriticLaw")
    actor_law = _component(cfgs, ("actor", "law"), comps[("actor", "law")], {})
    _contract(isinstance(actor_law, ActorLaw), "actor.law", comps[("actor", "law")].spec,
              "must build a mwmr_torch.learning.laws.ActorLaw")
    Wc0 = torch.stack([initial_weights(c["critic"]["W0"], basis, task, cost, c, "critic.W0") for c in cfgs])
    Wa0 = torch.stack([initial_weights(c["actor"]["W0"], basis, task, cost, c, "actor.W0") for c in cfgs])
    gammas = []
    for c in cfgs:
        G0 = matrix(c["critic"]["Gamma0"], N, "critic.Gamma0")
        if critic_law.uses_gamma:
            check_psd(G0, "critic.Gamma0", strict=True)
        gammas.append(G0)
    critic = Critic(basis, critic_law, Wc0, torch.stack(gammas))
    actor = Actor(basis, actor_law, Wa0, cost.R_inv)

    pspec = comps[("probing", "kind")]
    probing = _component(cfgs, ("probing", "kind"), pspec, {"input_dim": m})
    _check_probing(probing, pspec.spec, m, B)

    if cfg["critic"]["extrapolation"]["forgetting"] and not critic_law.uses_gamma:
        raise ConfigError("critic.extrapolation.forgetting", "forgets Γ, and this critic law has none")
    learner = OnlineActorCritic(plant, task, critic, actor, cost, probing, build_extrapolation(cfg, task))
    optimum, optimum_note = known_optimum(task, cost)
    s = cfg["solver"]
    if s["method"] != "dopri5" and s["dt"] is None:
        raise ConfigError("solver.dt", f"the fixed-step method {s['method']} needs a step dt")
    solver = make_solver(s["method"], s["dt"], s["rtol"], s["atol"], s["max_step"], s["min_step"], s["compile"],
                         s["step_size"], s["loop"])
    solver.compile_budget = s["compile_budget"]
    solver.dense_output = s["dense_output"]
    xr0 = task.reference.initial_state().expand(B, -1) if task.reference_dim else x0[:, :0]
    y0 = learner.initial_state(x0, xr0)
    device, dtype = torch.device(cfg["device"]), DTYPES[cfg["dtype"]]
    learner.to(device=device, dtype=dtype)
    y0 = y0.to(device=device, dtype=dtype)
    return Problem(learner, solver, y0, cfgs, build_trainer(cfg, learner, B), origins, optimum, optimum_note)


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
    γ (the CARE of (A − γI/2, B)): the Mecanum robot's tracking error system, or a linear
    plant's regulation.

    Args:
        task: the built task.
        cost: the built cost.
        cfg: the member's config (for γ).
        key: the config key, for messages.
    """
    from ..controllers.lqr import care, linearization, linearized_error_system
    from ..plants import LinearPlant, Mecanum3

    plant = task.plant
    if isinstance(plant, Mecanum3) and isinstance(task, TrackingTask):
        A, B = linearized_error_system(plant)
    elif isinstance(plant, LinearPlant) and isinstance(task, RegulationTask):
        A, B = plant.A.cpu().numpy(), plant.B.cpu().numpy()
    else:  # any other plant: its error dynamics linearized at e = 0 (and x_r(0)) by autograd
        A, B = (M.numpy() for M in linearization(task))
    gamma = float(cfg["cost"]["discount"])
    try:
        return care(A - gamma / 2 * np.eye(len(A)), B, cost.Q.cpu().numpy(), cost.R.cpu().numpy())
    except ValueError as exc:
        raise ConfigError(key, f"lqr: {exc}") from None


def build_extrapolation(cfg: dict, task) -> Extrapolation | None:
    """The Bellman-error extrapolation points of a config (None when ``points`` is 0).

    Args:
        cfg: validated config.
        task: the built task (for n_z and the error dimension).
    """
    ex = cfg["critic"]["extrapolation"]
    if not ex["points"]:
        return None
    dim = task.z_dim if ex["sampler"] in ("box", "grid") else task.error_dim
    if ex["sampler"] == "grid" and round(ex["points"] ** (1 / dim)) ** dim != ex["points"]:
        raise ConfigError("critic.extrapolation.points", f"the grid sampler needs k**{dim} points (k per axis), "
                                                         f"got {ex['points']}")
    widths = vector(ex["box"], dim, "critic.extrapolation.box")
    if not bool((widths > 0).all()) or not bool(torch.isfinite(widths).all()):
        raise ConfigError("critic.extrapolation.box", "half-widths must be positive and finite")
    orbit = None
    if ex["sampler"] == "orbit":
        if not task.reference_dim:
            raise ConfigError("critic.extrapolation.sampler", "orbit draws reference states: it needs a tracking task")
        orbit = reference_orbit(task.reference, float(cfg["duration"]))
    if not ex["forgetting"] < 1:
        raise ConfigError("critic.extrapolation.forgetting", f"must be in [0, 1), got {ex['forgetting']}")
    spread = ex["spread"]
    if spread["dbar"] is not None and ex["sampler"] != "state":
        raise ConfigError("critic.extrapolation.spread.dbar", "scales the points of the state sampler only")
    return Extrapolation(ex["points"], dim, widths, ex["sampler"], ex["eta_c2"], ex["resample"], cfg["seed"], orbit,
                         ex["forgetting"], None if spread["dbar"] is None else (spread["dbar"], spread["v2"]))


def reference_orbit(reference, duration: float, every: float = 0.05) -> torch.Tensor:
    """The reference's states x_r(t) on a grid over [0, duration] (RK4 at ``every`` s, any
    reference that has ``h`` and ``initial_state``), ``(M, n_r)``.

    Args:
        reference: the task's reference.
        duration: the run's duration.
        every: grid step (s).
    """
    steps = max(1, int(math.ceil(duration / every)))
    dt = duration / steps
    solver = RK4(dt)

    def h(t, y):
        return reference.h(y)

    with torch.no_grad():
        st = solver.init(h, 0.0, reference.initial_state().to(DTYPE).reshape(1, -1))
        rows = [st.y]
        for k in range(1, steps + 1):  # once, at build time
            st = solver.step(h, st, k * dt)
            rows.append(st.y)
    return torch.cat(rows)


def build_trainer(cfg: dict, learner: OnlineActorCritic, batch: int) -> BellmanTrainer | None:
    """The hidden-layer trainer of ``basis.train`` (None when ``lr`` is 0).

    Args:
        cfg: validated config.
        learner: the built closed loop.
        batch: number of members (trained features cannot be shared by a batch).
    """
    tr = cfg["basis"]["train"]
    if not tr["lr"]:
        return None
    if batch > 1:
        raise ConfigError("basis.train.lr", "trained hidden layers would be shared by every member of a batch; "
                                            "train members one at a time (mwmr-torch train)")
    try:
        return BellmanTrainer(learner, tr["lr"], tr["every"], tr["optimizer"], tr["steps"])
    except ValueError as exc:
        raise ConfigError("basis.train.lr", str(exc)) from None
