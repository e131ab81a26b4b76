"""From validated configs to a ready-to-integrate problem (one config or a batch of them).

Members of a batch may differ in the per-member keys (:data:`PER_MEMBER`: slip, initial
state and weights, gains, discount, probing scale); every other key must agree.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch

from .actor import Actor
from .bases import Basis, MLPBasis, PolynomialBasis, monomials, paper51
from .bases.training import BellmanTrainer
from .config import ConfigError
from .cost import Cost
from .critic import Critic
from .extrapolation import Extrapolation
from .laws import GradientCritic, ModifiedActor, NormalizedLeastSquares, VL2010Actor
from .learner import OnlineActorCritic
from .plants import TABLE_I, ControlAffinePlant, LinearPlant, Mecanum3, VL2010Plant
from .probing import NoProbing, PaperProbing, SinesProbing
from .reference import HarmonicReference
from .solvers import Solver, make_solver
from .tasks import RegulationTask, TrackingTask

DTYPE = torch.float64

PER_MEMBER = [
    ("plant", "slip"), ("plant", "x0"), ("cost", "discount"),
    ("critic", "W0"), ("critic", "Gamma0"), ("critic", "eta_c"), ("critic", "beta"), ("critic", "nu"),
    ("actor", "W0"), ("actor", "eta_a1"), ("actor", "eta_a2"), ("actor", "eta_a"), ("probing", "scale"),
]
IGNORED_FOR_BATCH = [("name",), ("seed",)]


@dataclass
class Problem:
    """Everything one integration needs.

    Attributes:
        learner: the closed-loop ODE.
        solver: the stepper.
        y0: joint initial state ``(B, D)``.
        configs: the member configs.
        trainer: the slow-time-scale trainer of the basis' hidden layers (None: fixed).
    """

    learner: OnlineActorCritic
    solver: Solver
    y0: torch.Tensor
    configs: list
    trainer: BellmanTrainer | None = None


def _get(cfg, path):
    for p in path:
        cfg = cfg[p]
    return cfg


def _set(cfg, path, value):
    for p in path[:-1]:
        cfg = cfg[p]
    cfg[path[-1]] = value


def vector(value, n: int, key: str) -> torch.Tensor:
    """A scalar (repeated) or a list of length n as an ``(n,)`` tensor.

    Args:
        value: number or list.
        n: required length.
        key: config key for messages.
    """
    try:
        t = torch.as_tensor(value, dtype=DTYPE)
    except (ValueError, TypeError):
        raise ConfigError(key, f"needs a number or a list of {n} numbers") from None
    if t.ndim == 0:
        return t.expand(n).clone()
    if t.shape != (n,):
        raise ConfigError(key, f"needs a number or a list of {n} numbers, got shape {list(t.shape)}")
    return t


def matrix(value, n: int, key: str) -> torch.Tensor:
    """A scalar (times I), a list (diagonal) or an n×n matrix as ``(n, n)``.

    Args:
        value: number, list or nested list.
        n: size.
        key: config key for messages.
    """
    try:
        t = torch.as_tensor(value, dtype=DTYPE)
    except (ValueError, TypeError):
        raise ConfigError(key, "must be a number, a list or a matrix (list of equal-length rows)") from None
    if t.ndim == 0:
        return t * torch.eye(n, dtype=DTYPE)
    if t.ndim == 1 and t.shape[0] == n:
        return torch.diag(t)
    if t.shape == (n, n):
        return t
    raise ConfigError(key, f"needs a number, a list of {n} or a {n}×{n} matrix; got shape {list(t.shape)}")


def _check_psd(M: torch.Tensor, key: str, strict: bool) -> None:
    if not torch.allclose(M, M.T, rtol=1e-10, atol=1e-12):
        raise ConfigError(key, "must be symmetric")
    low = float(torch.linalg.eigvalsh(M).min())
    if strict and not low > 0:
        raise ConfigError(key, f"must be positive definite (smallest eigenvalue {low:.3g})")
    if not strict and low < -1e-12 * max(1.0, float(M.abs().max())):
        raise ConfigError(key, f"must be positive semi-definite (smallest eigenvalue {low:.3g})")


def build_plant(cfg: dict, slip) -> ControlAffinePlant:
    """The simulated plant of a config.

    Args:
        cfg: validated config.
        slip: slip value(s) (``()`` or ``(B,)``).
    """
    p = cfg["plant"]
    if p["kind"] == "mecanum3":
        unknown = set(p["params"]) - set(TABLE_I)
        if unknown:
            raise ConfigError(f"plant.params.{sorted(unknown)[0]}", f"unknown parameter; known: {', '.join(TABLE_I)}")
        if not bool(((slip > -1) & (slip < 1)).all()):
            raise ConfigError("plant.slip", "the slippage ρ must lie in (−1, 1)")
        for k, v in p["params"].items():
            if not v > 0:
                raise ConfigError(f"plant.params.{k}", f"must be positive, got {v}")
        return Mecanum3(p["params"], slip)
    if bool((slip != 0).any()):
        raise ConfigError("plant.slip", f"slip applies to the mecanum3 plant only, not {p['kind']}")
    if p["params"]:
        raise ConfigError("plant.params", f"parameters apply to the mecanum3 plant only, not {p['kind']}")
    if p["kind"] == "vl2010":
        return VL2010Plant()
    if p["A"] is None or p["B"] is None:
        raise ConfigError("plant.A" if p["A"] is None else "plant.B", "the linear plant needs both A and B")
    A = torch.as_tensor(p["A"], dtype=DTYPE)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ConfigError("plant.A", f"must be a square matrix, got shape {list(A.shape)}")
    B = torch.as_tensor(p["B"], dtype=DTYPE)
    B = B.unsqueeze(-1) if B.ndim == 1 else B
    if B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise ConfigError("plant.B", f"must have {A.shape[0]} rows, got shape {list(B.shape)}")
    return LinearPlant(A, B)


def build_task(cfg: dict, model: ControlAffinePlant):
    """Tracking (augmented system) or regulation task on the nominal model.

    Args:
        cfg: validated config.
        model: the learner's nominal plant.
    """
    if cfg["task"]["kind"] == "regulation":
        return RegulationTask(model)
    r = cfg["task"]["reference"]
    n = model.state_dim
    if n % 2:
        raise ConfigError("task.kind", f"tracking needs a (position, velocity) state; this plant has {n} states")
    ref = HarmonicReference(vector(r["amplitude"], n // 2, "task.reference.amplitude"),
                            vector(r["omega"], n // 2, "task.reference.omega"),
                            vector(r["phase"], n // 2, "task.reference.phase"))
    return TrackingTask(model, ref)


MAX_WIDTH = 4096


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_count(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and float(v).is_integer() and 1 <= v <= MAX_WIDTH


def build_basis(cfg: dict, z_dim: int) -> Basis:
    """The basis φ of a config.

    Args:
        cfg: validated config.
        z_dim: length of the learner state z.
    """
    b = cfg["basis"]
    if b["kind"] == "mlp":
        widths = b["widths"] if isinstance(b["widths"], list) else [b["widths"]]
        if not widths or not all(_is_count(w) for w in widths):
            raise ConfigError("basis.widths", f"must be integers in [1, {MAX_WIDTH}], got {b['widths']}")
        if not _is_count(b["size"]):
            raise ConfigError("basis.size", f"must be an integer in [1, {MAX_WIDTH}], got {b['size']}")
        vanish = z_dim // 2 if cfg["task"]["kind"] == "tracking" else z_dim
        return MLPBasis(z_dim, int(b["size"]), [int(w) for w in widths], b["activation"], vanish, cfg["seed"])
    if b["kind"] == "paper51":
        if z_dim != 12:
            raise ConfigError("basis.kind", f"paper51 is a basis over z ∈ R¹² (the Mecanum tracking task); here z ∈ R^{z_dim}")
        return paper51()
    if b["exponents"] is not None:
        try:
            E = torch.as_tensor(b["exponents"], dtype=torch.float64)
        except (ValueError, TypeError):
            E = torch.zeros(0)
        if E.ndim != 2 or E.shape[1] != z_dim or not 1 <= E.shape[0] <= MAX_WIDTH or (E < 0).any() \
                or (E > 8).any() or (E != E.round()).any():
            raise ConfigError("basis.exponents", f"must be rows of {z_dim} integers in [0, 8]")
        coef = b["coefficients"] if b["coefficients"] is not None else b["coefficient"]
        try:
            return PolynomialBasis(E.long(), coef)
        except ValueError as exc:
            raise ConfigError("basis.coefficients", str(exc)) from None
    degrees = b["degrees"] if isinstance(b["degrees"], list) else [b["degrees"]]
    if not degrees or not all(_is_count(d) and d <= 8 for d in degrees):
        raise ConfigError("basis.degrees", f"must be integers in [1, 8], got {b['degrees']}")
    coords = b["coords"]
    if coords is not None:
        coords = coords if isinstance(coords, list) else [coords]
        if not coords or not all(_is_count(c + 1) and c < z_dim for c in coords if _is_number(c)) \
                or not all(_is_number(c) for c in coords):
            raise ConfigError("basis.coords", f"must be integers in [0, {z_dim})")
        coords = [int(c) for c in coords]
    n_coords = len(coords) if coords is not None else z_dim
    terms = sum(math.comb(n_coords + int(d) - 1, int(d)) for d in degrees)
    if terms > MAX_WIDTH:
        raise ConfigError("basis.degrees", f"gives {terms} terms; at most {MAX_WIDTH} are allowed")
    return monomials(z_dim, [int(d) for d in degrees], coords, b["coefficient"])


def _member_tensors(cfgs: list[dict], n: int, N: int) -> dict:
    """Stack the per-member values: each ``(B, ...)``."""
    out = {}
    out["slip"] = torch.tensor([float(c["plant"]["slip"]) for c in cfgs], dtype=DTYPE)
    x0s = []
    for c in cfgs:
        x0 = c["plant"]["x0"]
        x0s.append(torch.zeros(n, dtype=DTYPE) if x0 is None else vector(x0, n, "plant.x0"))
    out["x0"] = torch.stack(x0s)
    out["Wc0"] = torch.stack([vector(c["critic"]["W0"], N, "critic.W0") for c in cfgs])
    out["Wa0"] = torch.stack([vector(c["actor"]["W0"], N, "actor.W0") for c in cfgs])
    gammas = []
    for c in cfgs:
        G0 = matrix(c["critic"]["Gamma0"], N, "critic.Gamma0")
        if c["critic"]["law"] == "normalized_ls":
            _check_psd(G0, "critic.Gamma0", strict=True)
        gammas.append(G0)
    out["Gamma0"] = torch.stack(gammas)
    for sec, key in [("cost", "discount"), ("critic", "eta_c"), ("critic", "beta"), ("critic", "nu"),
                     ("actor", "eta_a1"), ("actor", "eta_a2"), ("actor", "eta_a"), ("probing", "scale")]:
        out[key] = torch.tensor([float(c[sec][key]) for c in cfgs], dtype=DTYPE)
    return out


def _check_shared(cfgs: list[dict]) -> None:
    def strip(c):
        c = copy.deepcopy(c)
        for path in PER_MEMBER + IGNORED_FOR_BATCH:
            _set(c, path, None)
        return c

    first = strip(cfgs[0])
    for i, c in enumerate(cfgs[1:], 1):
        other = strip(c)
        if other != first:
            diff = _first_difference(first, other)
            raise ConfigError(diff, f"differs between batch members 0 and {i}; only {', '.join('.'.join(p) for p in PER_MEMBER)} may")


def _first_difference(a, b, path=()):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in a:
            if a[k] != b.get(k):
                return _first_difference(a[k], b.get(k), path + (k,))
    return ".".join(path)


def build_extrapolation(cfg: dict, task) -> Extrapolation | None:
    """The Bellman-error extrapolation points of a config (None when ``points`` is 0).

    Args:
        cfg: validated config.
        task: the built task (for n_z and the error dimension).
    """
    ex = cfg["critic"]["extrapolation"]
    if not ex["points"]:
        return None
    dim = task.z_dim if ex["sampler"] == "box" else task.error_dim
    widths = vector(ex["box"], dim, "critic.extrapolation.box")
    if not bool((widths > 0).all()) or not bool(torch.isfinite(widths).all()):
        raise ConfigError("critic.extrapolation.box", "half-widths must be positive and finite")
    return Extrapolation(ex["points"], dim, widths, ex["sampler"], ex["eta_c2"], ex["resample"], cfg["seed"])


def build(cfgs: dict | list[dict], basis: Basis | None = None) -> Problem:
    """Build the problem of one validated config or a batch of them.

    Args:
        cfgs: a config dict (batch of one) or a list of configs that differ only in
            :data:`PER_MEMBER` keys.
        basis: a basis to use instead of the config's ``basis`` section (any
            :class:`~mwmr_torch.bases.Basis`, e.g. a wrapped user ``nn.Module``); its
            ``in_dim`` must be the task's n_z.

    Raises:
        ConfigError: for any value that does not fit the problem (shapes, definiteness).
    """
    cfgs = [cfgs] if isinstance(cfgs, dict) else list(cfgs)
    _check_shared(cfgs)
    cfg = cfgs[0]
    torch.manual_seed(cfg["seed"])
    slip0 = torch.tensor([float(c["plant"]["slip"]) for c in cfgs], dtype=DTYPE)
    plant = build_plant(cfg, slip0)
    model = build_plant(cfg, torch.zeros(1, dtype=DTYPE)) if cfg["plant"]["kind"] == "mecanum3" else plant
    task = build_task(cfg, model)
    if basis is None:
        basis = build_basis(cfg, task.z_dim)
    elif basis.in_dim != task.z_dim:
        raise ConfigError("basis", f"the given basis takes z ∈ R^{basis.in_dim}, the task has n_z = {task.z_dim}")
    n, m, N = plant.state_dim, plant.input_dim, basis.size
    mt = _member_tensors(cfgs, n, N)

    Q = matrix(cfg["cost"]["Q"], task.error_dim, "cost.Q")
    _check_psd(Q, "cost.Q", strict=False)
    R = matrix(cfg["cost"]["R"], m, "cost.R")
    _check_psd(R, "cost.R", strict=True)
    lam = cfg["cost"]["lambda_m"]
    cost = Cost(Q, R, mt["discount"], lam["kind"], lam["k"])

    if cfg["critic"]["law"] == "normalized_ls":
        critic_law = NormalizedLeastSquares(mt["eta_c"], mt["beta"], mt["nu"])
    else:
        critic_law = GradientCritic(mt["eta_c"])
    if cfg["actor"]["law"] == "modified":
        actor_law = ModifiedActor(mt["eta_a1"], mt["eta_a2"], mt["eta_a"])
    else:
        actor_law = VL2010Actor(mt["eta_a"], mt["eta_a1"])
    critic = Critic(basis, critic_law, mt["Wc0"], mt["Gamma0"])
    actor = Actor(basis, actor_law, mt["Wa0"], cost.R_inv)

    pr = cfg["probing"]
    common = dict(scale=mt["scale"], until=pr["until"], channels=pr["channels"], shift=pr["shift"])
    if pr["kind"] == "none":
        probing = NoProbing(m)
    elif pr["kind"] == "paper":
        probing = PaperProbing(m, **common)
    else:
        if pr["amplitudes"] is None or pr["frequencies"] is None:
            raise ConfigError("probing.amplitudes" if pr["amplitudes"] is None else "probing.frequencies",
                              "sines probing needs amplitudes and frequencies")
        try:
            probing = SinesProbing(m, pr["amplitudes"], pr["frequencies"], pr["phases"], pr["decay"], **common)
        except ValueError as exc:
            raise ConfigError("probing.frequencies", str(exc)) from None

    learner = OnlineActorCritic(plant, task, critic, actor, cost, probing, build_extrapolation(cfg, task))
    s = cfg["solver"]
    if s["method"] != "dopri5" and s["dt"] is None:
        raise ConfigError("solver.dt", f"the fixed-step method {s['method']} needs a step dt")
    solver = make_solver(s["method"], s["dt"], s["rtol"], s["atol"], s["max_step"], s["min_step"], s["compile"],
                         s["step_size"])
    xr0 = task.reference.initial_state().expand(len(cfgs), -1) if task.reference_dim else mt["x0"][:, :0]
    y0 = learner.initial_state(mt["x0"], xr0)
    return Problem(learner, solver, y0, cfgs, build_trainer(cfg, learner, len(cfgs)))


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
