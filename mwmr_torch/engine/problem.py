"""From validated configs to a ready-to-integrate problem (one config or a batch of them).

Every component is resolved through its registry (:mod:`mwmr_torch.engine.components`): a built-in
name or ``module:Name``, called with its section's ``params``. Members of a batch may differ
in the per-member keys (:func:`per_member_keys`: initial state and weights, Γ₀, discount,
and whatever each chosen component declares per member — slip, gains, probing scale); every
other key must agree. Everything is built in float64 on the CPU, checked against its
contract (:mod:`.contracts`), given its initial weights (:mod:`.starts`) and extrapolation
points (:mod:`.points`), then moved to the config's ``device`` and ``dtype``.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

import torch
from torch import nn

from ..bases import Basis
from ..bases.training import BellmanTrainer
from ..core.config import DEFAULTS, PER_MEMBER, ConfigError, check_param, dotted, dump
from ..core.registry import REQUIRED, Component, create
from ..core.values import DTYPE, check_psd, matrix, vector
from ..learning.actor import Actor
from ..learning.critic import Critic
from ..learning.laws import ActorLaw, CriticLaw
from ..learning.learner import OnlineActorCritic
from ..optimal.known import KnownOptimum, known_optimum, region_value_error
from ..solvers import Solver, make_solver
from ..tasks.cost import Cost
from ..tasks.task import RegulationTask, TrackingTask
from .components import REGISTRIES
from .contracts import as_basis, check_lambda_m, check_plant, check_plant_kind, check_probing, check_reference, contract
from .points import build_extrapolation
from .starts import initial_weights

__all__ = ["Problem", "applicable", "batch_key", "build", "effective", "build_trainer", "per_member_keys", "matrix", "vector"]

#: Per-member keys of the framework itself (marked in the schema: the learner's initial state
#: and weights, Γ₀, the discount); a component adds the arguments its ``per_member`` lists.
FRAMEWORK_PER_MEMBER = PER_MEMBER
IGNORED_FOR_BATCH = [("name",), ("seed",)]

def _get(cfg, path):
    for p in path:
        cfg = cfg[p]
    return cfg


#: component choice → (its section, the section's keys that the framework consumes itself: those
#: of the schema; every other key of the section is the component's parameter)
SECTIONS = {ckey: (ckey[:-1], set(_get(DEFAULTS, ckey[:-1]))) for ckey in REGISTRIES}
#: what the problem gives each kind of component (never set in a config); the seed goes to all
CONTEXT = {("task", "reference", "kind"): {"dim"}, ("basis", "kind"): {"z_dim", "error_dim"},
           ("probing", "kind"): {"input_dim"}, ("cost", "lambda_m", "kind"): {"error_dim", "z_dim"}}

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
        optimum: the problem's known optimum V*, u* (:mod:`mwmr_torch.optimal.known`), or None.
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
    """The region value error of member ``member`` (:func:`~mwmr_torch.optimal.known.region_value_error`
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


def effective(cfg: dict) -> dict:
    """The config with each component's section holding the parameters the run uses: the ones the
    config sets (in the section or its ``params``, merged into the section) and the factory's
    defaults for the rest (a ``**kwargs`` factory: those the config sets). The same rule for
    built-ins and plugins; what a script that re-implements a run reads.

    Args:
        cfg: a resolved config.
    """
    out = copy.deepcopy(cfg)
    for key, comp in resolve_components(cfg).items():
        path, framework = SECTIONS[key]
        section = _get(out, path)
        given = {**_set_in(section, framework, False), **_set_in(section, framework, True)}
        context = CONTEXT.get(key, set()) | {"seed"}
        used = {n: d for n, d in comp.parameters().items() if n not in context and d is not REQUIRED}
        used.update(given)
        kept = {n: v for n, v in section.items() if n in framework and n != "params"}
        _set(out, path, {**kept, "params": {}, **used})
    return out


def applicable(cfg: dict) -> dict:
    """:func:`effective`'s config with only what applies to the run, for HParams: no ``params``
    mappings (merged into their sections), the extrapolation section only with points, no
    ``compare`` section (it is compare's).

    Args:
        cfg: a resolved config.
    """
    out = effective(cfg)
    for path, _ in SECTIONS.values():
        _get(out, path).pop("params")
    if not out["critic"]["extrapolation"]["points"]:
        out["critic"]["extrapolation"] = {"points": 0}
    out.pop("compare", None)
    return out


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


def batch_key(cfg: dict) -> str:
    """What configs must share to run as one batch: the config with its per-member keys
    (:func:`per_member_keys`) and the keys a batch ignores blanked, as text (a sweep groups its
    members by it and their seed).

    Args:
        cfg: a resolved config.
    """
    c = copy.deepcopy(cfg)
    for path in per_member_keys(cfg) + IGNORED_FOR_BATCH:
        node = c
        for p in path[:-1]:
            node = node[p]
        node[path[-1]] = None
    return dump(c)


def _per_member_value(cfgs, path):
    try:
        return torch.tensor([float(_get(c, path)) for c in cfgs], dtype=DTYPE)
    except (TypeError, ValueError):
        raise ConfigError(dotted(path), "is a per-member value: it must be a single number") from None


def _component(cfgs: list[dict], ckey: tuple, comp: Component, sizes: dict):
    """Build one component for a batch: its parameters (in the section or its ``params``; null:
    the component's default) checked against its ``schema``, per-member ones stacked; the
    problem's ``sizes`` that :data:`CONTEXT` names for its kind (and the seed) passed with them."""
    path, framework = SECTIONS[ckey]
    per, schema = set(comp.per_member), comp.schema
    built = []
    for inside in (False, True):
        where = path + ("params",) if inside else path
        members = [_set_in(_get(c, path), framework, inside) for c in cfgs]
        for name in members[0]:
            for found in (members if name in per else members[:1]):
                if name in schema:
                    check_param(found.get(name), schema[name], dotted(where + (name,)))
        built.append({n: (_per_member_value(cfgs, where + (n,)) if n in per else v) for n, v in members[0].items()})
    section, params = built
    context = {name: sizes[name] for name in CONTEXT.get(ckey, ())}
    return create(comp, dotted(ckey), params, section, {**context, "seed": cfgs[0]["seed"]})


def _set_in(section: dict, framework: set, inside: bool) -> dict:
    """The component parameters a section sets, nulls left out (the component's default): those
    written in the section itself, or (``inside``) those in its ``params`` mapping."""
    found = section["params"] if inside else {n: v for n, v in section.items() if n not in framework}
    return {n: v for n, v in found.items() if v is not None}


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

    sizes: dict = {}  # what the problem gives its components (CONTEXT), as it learns it
    plant = _component(cfgs, ("plant", "kind"), comps[("plant", "kind")], sizes)
    spec = comps[("plant", "kind")].spec
    check_plant_kind(plant, spec)
    n = plant.state_dim
    x0 = torch.stack([torch.zeros(n, dtype=DTYPE) if c["plant"]["x0"] is None else vector(c["plant"]["x0"], n, "plant.x0")
                      for c in cfgs])
    check_plant(plant, spec, x0)
    # the learner's model: the nominal plant (a slipping robot's model has no slip)
    slipping = "slip" in comps[("plant", "kind")].per_member
    nominal = [dict(c, plant=dict(c["plant"], slip=0.0, params={k: v for k, v in c["plant"]["params"].items() if k != "slip"}))
               for c in cfgs[:1]]
    model = _component(nominal, ("plant", "kind"),
                       comps[("plant", "kind")], sizes) if slipping else plant
    m = plant.input_dim
    sizes.update(dim=n, input_dim=m)

    if cfg["task"]["kind"] == "regulation":
        task = RegulationTask(model)
    else:
        if n % 2:
            raise ConfigError("task.kind", f"tracking needs a (position, velocity) state; this plant has {n} states")
        rspec = comps[("task", "reference", "kind")]
        ref = _component(cfgs, ("task", "reference", "kind"), rspec, sizes)
        check_reference(ref, rspec.spec, n)
        task = TrackingTask(model, ref)

    sizes.update(z_dim=task.z_dim, error_dim=task.error_dim)
    if basis is None:
        bspec = comps[("basis", "kind")]
        basis = as_basis(_component(cfgs, ("basis", "kind"), bspec, sizes), bspec.spec, task.z_dim)
    else:
        origins["basis.kind"] = {"given": type(basis).__qualname__}
        if not isinstance(basis, Basis) and getattr(basis, "in_dim", task.z_dim) == task.z_dim:
            basis = as_basis(basis, type(basis).__qualname__, task.z_dim)
        elif basis.in_dim != task.z_dim:
            raise ConfigError("basis", f"the given basis takes z ∈ R^{basis.in_dim}, the task has n_z = {task.z_dim}")
    N = basis.size

    Q = matrix(cfg["cost"]["Q"], task.error_dim, "cost.Q")
    check_psd(Q, "cost.Q", strict=False)
    R = matrix(cfg["cost"]["R"], m, "cost.R")
    check_psd(R, "cost.R", strict=True)
    lspec = comps[("cost", "lambda_m", "kind")]
    lam = _component(cfgs, ("cost", "lambda_m", "kind"), lspec, sizes)
    check_lambda_m(lam, lspec.spec, task.z_dim)
    cost = Cost(Q, R, _per_member_value(cfgs, ("cost", "discount")), lam)

    critic_law = _component(cfgs, ("critic", "law"), comps[("critic", "law")], sizes)
    contract(isinstance(critic_law, CriticLaw), "critic.law", comps[("critic", "law")].spec,
              "must build a mwmr_torch.learning.laws.CriticLaw")
    actor_law = _component(cfgs, ("actor", "law"), comps[("actor", "law")], sizes)
    contract(isinstance(actor_law, ActorLaw), "actor.law", comps[("actor", "law")].spec,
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
    probing = _component(cfgs, ("probing", "kind"), pspec, sizes)
    check_probing(probing, pspec.spec, m, B)

    if cfg["critic"]["extrapolation"]["forgetting"] and not critic_law.uses_gamma:
        raise ConfigError("critic.extrapolation.forgetting", "forgets Γ, and this critic law has none")
    points = build_extrapolation(cfg, task, _per_member_value(cfgs, ("critic", "extrapolation", "eta_c2")))
    learner = OnlineActorCritic(plant, task, critic, actor, cost, probing, points)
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
