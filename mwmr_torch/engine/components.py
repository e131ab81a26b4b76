"""The built-in components, registered exactly as a plugin's ``module:Name`` would be used.

Each registry maps a config value to a class or factory; :func:`mwmr_torch.core.registry.create`
calls it with the section's ``params`` plus the section keys and context values it names:

==================  ======================  ==============================================
registry            config key              context a factory may ask for
==================  ======================  ==============================================
:data:`PLANTS`      ``plant.kind``          ``seed``
:data:`REFERENCES`  ``task.reference.kind`` ``dim`` (the plant's state size), ``seed``
:data:`BASES`       ``basis.kind``          ``z_dim``, ``error_dim``, ``seed``
:data:`CRITIC_LAWS` ``critic.law``          ``seed``
:data:`ACTOR_LAWS`  ``actor.law``           ``seed``
:data:`PROBING`     ``probing.kind``        ``input_dim``, ``seed``
:data:`LAMBDA_M`    ``cost.lambda_m.kind``  ``error_dim``, ``z_dim``, ``seed``
:data:`CONTROLLERS` ``compare.controllers`` ``task``, ``scale`` (``(B,)`` gain multipliers),
                                            ``Q``, ``R`` (numpy), ``seed``
==================  ======================  ==============================================

Gains and the other per-member keys (``plant.slip``, ``critic.eta_c``, …) arrive as ``(B,)``
tensors, one entry per batch member; a factory lists such keyword arguments in its
``per_member`` attribute (a class attribute of the built-in modules), which is also how a
plugin's own ``params`` become per-member in a sweep.
"""
from __future__ import annotations

import math

import torch

from ..bases import MLPBasis, PolynomialBasis, QuadraticMLPBasis, RBFBasis, StaFBasis, grid_centres, monomials, random_centres
from ..bases import paper51 as _paper51
from ..controllers import BacksteppingController, LQRController, PDController, RobustNNPDController
from ..core.config import ConfigError
from ..core.registry import Registry
from ..core.values import DTYPE, is_number, vector
from ..learning.laws import GradientCritic, ModifiedActor, NormalizedLeastSquares, StaFActor, StaFCritic, VL2010Actor
from ..learning.probing import NoProbing, PaperProbing, SinesProbing
from ..plants import TABLE_I, LinearPlant, Mecanum3, OscillatorPlant, VL2010Plant, Vrabie2009Plant
from ..tasks.cost import NoStateCost, QuadraticStateCost
from ..tasks.reference import HarmonicReference

PLANTS = Registry("plant")
REFERENCES = Registry("reference")
BASES = Registry("basis")
CRITIC_LAWS = Registry("critic law")
ACTOR_LAWS = Registry("actor law")
PROBING = Registry("probing")
CONTROLLERS = Registry("controller")
LAMBDA_M = Registry("λ_M² state cost")

MAX_WIDTH = 4096


# ---- plants -----------------------------------------------------------------------------

@PLANTS.register("mecanum3")
def mecanum3(slip=0.0, m=TABLE_I["m"], l=TABLE_I["l"], r=TABLE_I["r"], I_theta=TABLE_I["I_theta"],  # noqa: E741
             I_phi=TABLE_I["I_phi"], mu=TABLE_I["mu"]) -> Mecanum3:
    """The paper's robot (1)–(8); Table I values by default (``plant.params``).

    Args:
        slip: slippage ρ ∈ (−1, 1), ``(B,)`` (``plant.slip``).
        m: mass (kg).
        l: wheel distance from the centre (m).
        r: wheel radius (m).
        I_theta: moment of inertia of the body.
        I_phi: moment of inertia of a wheel.
        mu: friction coefficient.
    """
    params = {"m": m, "l": l, "r": r, "I_theta": I_theta, "I_phi": I_phi, "mu": mu}
    for k, v in params.items():
        if not is_number(v) or not v > 0:
            raise ConfigError(f"plant.params.{k}", f"must be a positive number, got {v!r}")
    slip = torch.as_tensor(slip, dtype=DTYPE)
    if not bool(((slip > -1) & (slip < 1)).all()):
        raise ConfigError("plant.slip", "the slippage ρ must lie in (−1, 1)")
    return Mecanum3(params, slip)


mecanum3.per_member = ("slip",)


@PLANTS.register("linear")
def linear(A=None, B=None) -> LinearPlant:
    """ẋ = Ax + Bu (``plant.A``, ``plant.B``).

    Args:
        A: ``(n, n)``.
        B: ``(n, m)`` (a list: one input).
    """
    if A is None or B is None:
        raise ConfigError("plant.A" if A is None else "plant.B", "the linear plant needs both A and B")
    A = torch.as_tensor(A, dtype=DTYPE)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ConfigError("plant.A", f"must be a square matrix, got shape {list(A.shape)}")
    B = torch.as_tensor(B, dtype=DTYPE)
    B = B.unsqueeze(-1) if B.ndim == 1 else B
    if B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise ConfigError("plant.B", f"must have {A.shape[0]} rows, got shape {list(B.shape)}")
    return LinearPlant(A, B)


PLANTS.register("vl2010", VL2010Plant)
PLANTS.register("vrabie2009", Vrabie2009Plant)
PLANTS.register("oscillator", OscillatorPlant)


# ---- λ_M²(z) of the cost (14) -----------------------------------------------------------

LAMBDA_M.register("none", NoStateCost)


@LAMBDA_M.register("quadratic")
def quadratic(error_dim, k=0.0) -> QuadraticStateCost:
    """λ_M² = κ‖e‖² (``cost.lambda_m.k``).

    Args:
        error_dim: n_e.
        k: κ ≥ 0.
    """
    return QuadraticStateCost(k, error_dim)


# ---- references -------------------------------------------------------------------------

@REFERENCES.register("harmonic")
def harmonic(dim, amplitude=(0.5, 1.0, 1.0), omega=(2.0, 1.0, 0.5), phase=(0.0, 0.0, 0.0)) -> HarmonicReference:
    """q_r,i = aᵢ cos(ωᵢt + φᵢ) (9), as docs/REPRODUCTION.md corrects it.

    Args:
        dim: the plant's state size (positions and velocities).
        amplitude: aᵢ (a number or one per axis).
        omega: ωᵢ (rad/s).
        phase: φᵢ (rad).
    """
    k = dim // 2
    return HarmonicReference(vector(amplitude, k, "task.reference.amplitude"),
                             vector(omega, k, "task.reference.omega"), vector(phase, k, "task.reference.phase"))


# ---- bases ------------------------------------------------------------------------------

def _is_count(v) -> bool:
    return is_number(v) and float(v).is_integer() and 1 <= v <= MAX_WIDTH


def _integers(value, lo: int, hi: int, key: str, message: str) -> list[int]:
    """One integer or a non-empty list of them, each in [lo, hi], as ints; else the key's error."""
    values = list(value) if isinstance(value, (list, tuple)) else [value]
    if not values or not all(is_number(v) and float(v).is_integer() and lo <= v <= hi for v in values):
        raise ConfigError(key, message)
    return [int(v) for v in values]


@BASES.register("paper51")
def paper51(z_dim) -> PolynomialBasis:
    """The paper's 51-term basis over z ∈ R¹² (docs/REPRODUCTION.md gives its order).

    Args:
        z_dim: n_z (must be 12).
    """
    if z_dim != 12:
        raise ConfigError("basis.kind", f"paper51 is a basis over z ∈ R¹² (the Mecanum tracking task); here z ∈ R^{z_dim}")
    return _paper51()


@BASES.register("polynomial")
def polynomial(z_dim, degrees=(2,), coords=None, coefficient=1.0, exponents=None, coefficients=None,
               times=None) -> PolynomialBasis:
    """Monomials: explicit ``exponents`` (and ``coefficients``), or all of the given
    ``degrees`` over ``coords``, each multiplied by every monomial of ``times`` (a product basis:
    e.g. every e_i e_j times 1 and each reference coordinate, so that the weights of the
    quadratic form in e may depend on x_r).

    Args:
        z_dim: n_z.
        degrees: total degrees (1–8).
        coords: 0-based coordinates the monomials run over (all by default).
        coefficient: coefficient of every term.
        exponents: ``(N, n_z)`` integers in [0, 8].
        coefficients: ``(N,)`` coefficients (with ``exponents``).
        times: ``{degrees, coords}``: the factor monomials (degree 0 is the constant 1),
            feature by feature, each followed by all the base terms (so with degree 0 first the
            base terms come first); None or ``degrees: null`` for none.
    """
    times = times or {}
    if exponents is not None and times.get("degrees") is not None:
        raise ConfigError("basis.times", "multiplies the monomials of degrees/coords, not explicit exponents")
    if exponents is not None:
        try:
            E = torch.as_tensor(exponents, dtype=torch.float64)
        except (ValueError, TypeError, RuntimeError):
            E = torch.zeros(0)
        if E.ndim != 2 or E.shape[1] != z_dim or not 1 <= E.shape[0] <= MAX_WIDTH or (E < 0).any() \
                or (E > 8).any() or (E != E.round()).any():
            raise ConfigError("basis.exponents", f"must be rows of {z_dim} integers in [0, 8]")
        coef = coefficients if coefficients is not None else coefficient
        try:
            return PolynomialBasis(E.long(), coef)
        except (ValueError, TypeError, RuntimeError) as exc:
            raise ConfigError("basis.coefficients", str(exc)) from None
    shown = list(degrees) if isinstance(degrees, (list, tuple)) else [degrees]
    degrees = _integers(degrees, 1, 8, "basis.degrees", f"must be integers in [1, 8], got {shown}")
    if coords is not None:
        coords = _integers(coords, 0, z_dim - 1, "basis.coords", f"must be integers in [0, {z_dim})")
    n_coords = len(coords) if coords is not None else z_dim
    terms = sum(math.comb(n_coords + int(d) - 1, int(d)) for d in degrees)
    factors = _factors(z_dim, times)
    if terms * len(factors) > MAX_WIDTH:
        raise ConfigError("basis.degrees", f"gives {terms * len(factors)} terms; at most {MAX_WIDTH} are allowed")
    if not is_number(coefficient):
        raise ConfigError("basis.coefficient", f"must be a number, got {coefficient!r}")
    base = monomials(z_dim, [int(d) for d in degrees], coords, coefficient)
    if times.get("degrees") is None:
        return base
    E = (factors.unsqueeze(1) + base.exponents.unsqueeze(0)).reshape(-1, z_dim)
    if E.max() > 8:
        raise ConfigError("basis.times", "gives an exponent above 8")
    return PolynomialBasis(E, coefficient)


def _factors(z_dim: int, times: dict) -> torch.Tensor:
    """The exponent rows of ``basis.times`` (one zero row when there is none), ``(F, n_z)``."""
    degrees, coords = times.get("degrees"), times.get("coords")
    if degrees is None:
        return torch.zeros(1, z_dim, dtype=torch.long)
    shown = degrees if isinstance(degrees, list) else [degrees]
    degrees = _integers(degrees, 0, 8, "basis.times.degrees", f"must be integers in [0, 8], got {shown}")
    if coords is not None:
        coords = _integers(coords, 0, z_dim - 1, "basis.times.coords", f"must be integers in [0, {z_dim})")
    n = len(coords) if coords is not None else z_dim
    if sum(math.comb(n + d - 1, d) for d in degrees) > MAX_WIDTH:
        raise ConfigError("basis.times.degrees", f"gives more than {MAX_WIDTH} factors")
    return monomials(z_dim, degrees, coords).exponents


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
    widths = _integers(widths, 1, MAX_WIDTH, "basis.widths", f"must be integers in [1, {MAX_WIDTH}], got {widths}")
    if not isinstance(linear, bool):
        raise ConfigError("basis.params.linear", f"must be true or false, got {linear!r}")
    pairs = error_dim * (error_dim + 1) // 2
    if not _is_count(size) or pairs * (1 + size + (z_dim - error_dim if linear else 0)) > MAX_WIDTH:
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
    widths = _integers(widths, 1, MAX_WIDTH, "basis.widths", f"must be integers in [1, {MAX_WIDTH}], got {shown}")
    if not _is_count(size):
        raise ConfigError("basis.size", f"must be an integer in [1, {MAX_WIDTH}], got {size}")
    return MLPBasis(z_dim, int(size), widths, activation, error_dim, seed)


@BASES.register("staf")
def staf(z_dim, offsets=None, dbar=1e-5, v2=1.0) -> StaFBasis:
    """State-following kernels (Kamalapurkar, Rosenfeld & Dixon 2016), one per offset.

    Args:
        z_dim: n_z.
        offsets: ``(L, n_z)`` offsets dᵢ (required).
        dbar: d̄ > 0.
        v2: v₂ ≥ 0.
    """
    if offsets is None:
        raise ConfigError("basis.offsets", "the staf basis needs its offsets dᵢ, e.g. [[0, 0.7], [0.606, -0.35], ...]")
    try:
        d = torch.as_tensor(offsets, dtype=DTYPE)
    except (ValueError, TypeError, RuntimeError):
        d = torch.zeros(0)
    if d.ndim != 2 or d.shape[1] != z_dim or not 1 <= d.shape[0] <= MAX_WIDTH or not bool(torch.isfinite(d).all()):
        raise ConfigError("basis.offsets", f"must be 1 to {MAX_WIDTH} rows of {z_dim} finite numbers")
    return StaFBasis(d, dbar, v2)


@BASES.register("rbf")
def rbf(z_dim, seed, centres=None, width=1.0, normalized=False, vanish="product") -> RBFBasis:
    """Gaussian RBFs, made to vanish at the origin (``vanish``).

    Args:
        z_dim: n_z.
        seed: the run's seed (for drawn centres).
        centres: a list of centres, ``{grid: k, box: b}`` (kⁿ grid points in |z_j| ≤ b) or
            ``{random: K, box: b}`` (K drawn uniform in the box) (required).
        width: w > 0.
        normalized: divide by the sum of the Gaussians.
        vanish: ``product`` (‖z‖²·g, value and gradient zero at 0) or ``subtract`` (g − g(0)).
    """
    key = "basis.centres"
    if isinstance(centres, dict):
        unknown = set(centres) - {"grid", "random", "box"}
        if unknown or len({"grid", "random"} & set(centres)) != 1:
            raise ConfigError(key, "a mapping must be {grid: k, box: b} or {random: K, box: b}")
        box = centres.get("box", 1.0)
        try:
            b = vector(box, z_dim, f"{key}.box")
        except ConfigError:
            raise
        if not bool((b > 0).all()):
            raise ConfigError(f"{key}.box", "half-widths must be positive")
        if "grid" in centres:
            k = centres["grid"]
            if not _is_count(k) or k ** z_dim > MAX_WIDTH:
                raise ConfigError(f"{key}.grid", f"must be a positive integer with grid**{z_dim} ≤ {MAX_WIDTH}, got {k!r}")
            c = grid_centres(z_dim, int(k), b)
        else:
            k = centres["random"]
            if not _is_count(k):
                raise ConfigError(f"{key}.random", f"must be an integer in [1, {MAX_WIDTH}], got {k!r}")
            c = random_centres(z_dim, int(k), b, seed)
    elif centres is None:
        raise ConfigError(key, "the rbf basis needs centres: a list, {grid: k, box: b} or {random: K, box: b}")
    else:
        try:
            c = torch.as_tensor(centres, dtype=DTYPE)
        except (ValueError, TypeError, RuntimeError):
            c = torch.zeros(0)
        if c.ndim != 2 or c.shape[1] != z_dim or not 1 <= c.shape[0] <= MAX_WIDTH:
            raise ConfigError(key, f"must be 1 to {MAX_WIDTH} rows of {z_dim} numbers")
    return RBFBasis(c, width, normalized, vanish)


# ---- laws -------------------------------------------------------------------------------

CRITIC_LAWS.register("normalized_ls", NormalizedLeastSquares)
CRITIC_LAWS.register("gradient", GradientCritic)
ACTOR_LAWS.register("modified", ModifiedActor)
ACTOR_LAWS.register("vl2010", VL2010Actor)
CRITIC_LAWS.register("staf", StaFCritic)
ACTOR_LAWS.register("staf", StaFActor)


# ---- probing ----------------------------------------------------------------------------

@PROBING.register("none")
def none(input_dim, **ignored) -> NoProbing:
    """No probing noise; the other probing keys are ignored, so that
    ``--set probing.kind=none`` switches any config's probing off.

    Args:
        input_dim: m.
        **ignored: the probing section's other keys.
    """
    return NoProbing(input_dim)


@PROBING.register("paper")
def paper(input_dim, scale=1.0, until=math.inf, channels="same", shift=5.0) -> PaperProbing:
    """The paper's probing signal (Section IV).

    Args:
        input_dim: m.
        scale: amplitude factor ``(B,)``.
        until: switch-off time (s).
        channels: ``same`` or ``shifted``.
        shift: time shift between inputs (s).
    """
    return PaperProbing(input_dim, scale=scale, until=until, channels=channels, shift=shift)


paper.per_member = ("scale",)


@PROBING.register("sines")
def sines(input_dim, amplitudes=None, frequencies=None, phases=None, decay=0.0, scale=1.0, until=math.inf,
          channels="same", shift=5.0) -> SinesProbing:
    """A sum of sines with an exponential envelope.

    Args:
        input_dim: m.
        amplitudes: a_k.
        frequencies: ω_k (rad/s).
        phases: φ_k (rad).
        decay: decay rate (1/s).
        scale: amplitude factor ``(B,)``.
        until: switch-off time (s).
        channels: ``same`` or ``shifted``.
        shift: time shift between inputs (s).
    """
    if amplitudes is None or frequencies is None:
        raise ConfigError("probing.amplitudes" if amplitudes is None else "probing.frequencies",
                          "sines probing needs amplitudes and frequencies")
    try:
        return SinesProbing(input_dim, amplitudes, frequencies, phases, decay, scale=scale, until=until,
                            channels=channels, shift=shift)
    except (ValueError, TypeError, RuntimeError) as exc:
        raise ConfigError("probing.frequencies", str(exc)) from None


sines.per_member = ("scale",)

# ---- controllers compared with the learner (compare) ------------------------------------

@CONTROLLERS.register("robust_nn_pd")
def robust_nn_pd(task, scale, kd=10.0) -> RobustNNPDController:
    """Robust NN PD [36]: kd = 10·s, Λ = 2, 20 tanh units, F = 5, κ = 0.1, k_r = 0.5.

    Args:
        task: the tracking task.
        scale: gain multipliers s ``(B,)``.
        kd: derivative gain at s = 1.
    """
    return RobustNNPDController(task, kd=kd * scale)


robust_nn_pd.label = "robust NN PD [36]"  # the comparison table's row name


@CONTROLLERS.register("backstepping")
def backstepping(task, scale, k1=2.0, k2=5.0) -> BacksteppingController:
    """Backstepping: k1 = 2·s, k2 = 5·s.

    Args:
        task: the tracking task.
        scale: gain multipliers s ``(B,)``.
        k1: first-step gain at s = 1.
        k2: second-step gain at s = 1.
    """
    return BacksteppingController(task, k1=k1 * scale, k2=k2 * scale)


@CONTROLLERS.register("pd")
def pd(task, scale, kp=25.0, kd=10.0) -> PDController:
    """PD: Kp = 25·s², Kd = 10·s.

    Args:
        task: the tracking task.
        scale: gain multipliers s ``(B,)``.
        kp: proportional gain at s = 1.
        kd: derivative gain at s = 1.
    """
    return PDController(task, kp=kp * scale * scale, kd=kd * scale)


@CONTROLLERS.register("lqr")
def lqr(task, scale, Q, R) -> LQRController:
    """LQR(Q, R) of the linearized error system, gain × s.

    Args:
        task: the tracking task.
        scale: gain multipliers s ``(B,)``.
        Q: state weight (the config's cost.Q).
        R: input weight (the config's cost.R).
    """
    return LQRController(task, Q, R, scale=scale)


#: config key of each component choice → its registry
REGISTRIES = {
    ("plant", "kind"): PLANTS,
    ("task", "reference", "kind"): REFERENCES,
    ("basis", "kind"): BASES,
    ("critic", "law"): CRITIC_LAWS,
    ("actor", "law"): ACTOR_LAWS,
    ("probing", "kind"): PROBING,
    ("cost", "lambda_m", "kind"): LAMBDA_M,
}
