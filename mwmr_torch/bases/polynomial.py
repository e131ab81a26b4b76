"""Polynomial bases φ_n(z) = c_n ∏_j z_j^{E_nj}, and the paper's 51-term basis."""
from __future__ import annotations

import itertools
import math
from typing import Sequence

import torch

from ..core.config import param
from ..core.errors import ConfigError
from ..core.registry import BASES
from ..core.values import MAX_WIDTH, integers, is_number
from .base import ProductBasis
from .products import FactoredJacobianProduct


class PolynomialBasis(ProductBasis):
    """Monomials from an exponent matrix with one coefficient per term.

    ``jacobian_mode`` ``"auto"`` (default) computes ∇φ in closed form from the same power
    table as φ, d(z_j^e) = e z_j^(e−1) (a tested shortcut: fewer, fused ops than
    autograd); ``"forward"`` and ``"reverse"`` use autograd as every other basis does.

    A product basis (``split``: every monomial of F times every monomial of G, F's outer,
    as ``basis.times`` builds it) computes φ = f ⊗ g and ∇φ·V = (∇f·V) ⊗ g + f ⊗ (∇g·V) from
    the two factors' own slots: n_F + n_G terms gathered instead of n_F·n_G (optimal_q1's 147
    terms from 7 and 21: its compiled step spent a fifth of its time gathering slots).

    Args:
        exponents: ``(N, n_z)`` non-negative integers E.
        coefficients: ``(N,)`` coefficients c, or a scalar for all terms (default 1).
        split: ``(F, G)``, exponent matrices ``(n_F, n_z)`` and ``(n_G, n_z)`` with
            E = [F_i + G_k] (i outer) and every coefficient equal; None: no product form.
        min_slots: factor slots per term at least (pads of z⁰ beyond the active factors).
    """

    def __init__(self, exponents, coefficients=1.0, split=None, *, min_slots: int = 1):
        super().__init__()
        E = torch.as_tensor(exponents, dtype=torch.long)
        if E.ndim != 2 or (E < 0).any():
            raise ValueError("exponents must be an (N, n_z) matrix of non-negative integers")
        c = torch.as_tensor(coefficients, dtype=torch.float64)
        c = c.expand(E.shape[0]).clone() if c.ndim == 0 else c
        if c.shape != (E.shape[0],):
            raise ValueError(f"need {E.shape[0]} coefficients, got shape {tuple(c.shape)}")
        self.size, self.in_dim = E.shape
        self.register_buffer("exponents", E)
        self.register_buffer("coefficients", c)
        self.max_degree = int(E.max()) if E.numel() else 0
        self.factors, self.n_outer = None, 0
        if split is not None:
            F, G = (torch.as_tensor(m, dtype=torch.long) for m in split)
            if F.ndim != 2 or G.ndim != 2 or not torch.equal((F.unsqueeze(1) + G.unsqueeze(0)).reshape(-1, self.in_dim), E):
                raise ValueError("split: the exponents must be every row of F plus every row of G, F's outer")
            if not bool((c == c[0]).all()):
                raise ValueError("split: a product form needs one coefficient for every term")
            # both factors' terms as one basis [f | g] (g's rows carry the coefficient): one gather of
            # their slots and one buffer for f, g and one for their products. Two slots at least, so
            # that ∇f·V is a sum over slots, a buffer of its own: with one slot the compiler fused f's
            # slot arithmetic into the product's loop, once per g_k
            ones = torch.ones(len(F), dtype=torch.float64)
            self.factors = PolynomialBasis(torch.cat((F, G)), torch.cat((ones, c[0] * torch.ones(len(G), dtype=torch.float64))),
                                           min_slots=2)
            self.n_outer = len(F)
            return  # the factors hold the slots: none of the N terms' own (they were inputs of every call)
        # Each term multiplies only its active factors z_j^k, gathered from a power
        # table [z⁰ | z¹ | … | z^K] (flattened as k·n_z + j); z⁰ = 1 pads short terms.
        active = max(min_slots, int((E > 0).sum(1).max()) if E.numel() else 1)
        index = torch.zeros(self.size, active, dtype=torch.long)
        for n in range(self.size):  # once, at construction
            cols = torch.nonzero(E[n]).flatten()
            index[n, : len(cols)] = E[n, cols] * self.in_dim + cols
        self.register_buffer("factor_index", index)
        # for the closed-form ∇φ: slot k of term n is z_j^e with j = index % n_z, e = index // n_z
        self.register_buffer("factor_power", (index // self.in_dim).to(torch.float64))
        # the coordinate each slot differentiates; a pad (power 0) adds its 0 to coordinate 0
        self.register_buffer("factor_col", index % self.in_dim)

    def _powers(self, z: torch.Tensor) -> torch.Tensor:
        """The power table [z⁰ | z¹ | … | z^K], ``(B, (K + 1)·n_z)``."""
        powers = [torch.ones_like(z), z]
        for _ in range(self.max_degree - 1):
            powers.append(powers[-1] * z)
        return torch.cat(powers, -1)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """φ(z).

        Args:
            z: ``(B, n_z)``.

        Returns:
            ``(B, N)``.
        """
        if self.factors is not None:
            fg, n = self.factors(z), self.n_outer
            return (fg[:, :n].unsqueeze(-1) * fg[:, n:].unsqueeze(-2)).reshape(z.shape[0], -1)
        factors = self._powers(z)[:, self.factor_index]  # (B, N, active)
        # a product over the few factor slots, unrolled: Tensor.prod's derivative is slow
        out = self.coefficients.to(z.dtype) * factors[..., 0]
        for k in range(1, factors.shape[-1]):
            out = out * factors[..., k]
        return out

    def _slots(self, z: torch.Tensor):
        """φ ``(B, N)`` and each factor slot's derivative ``(B, N, a)``: slot k of term n
        holds z_j^e (j = ``factor_col[n, k]``), whose derivative is c_n e z_j^(e−1) times the
        term's other factors (a pad slot, power 0, gives 0)."""
        table = self._powers(z)
        factors = table[:, self.factor_index]                     # (B, N, a): z_j^e per slot
        lower = table[:, (self.factor_index - self.in_dim).clamp(min=0)]   # z_j^(e−1)
        a = factors.shape[-1]
        c = self.coefficients.to(z.dtype)
        # products of all slots but k, from prefix and suffix products (a is small)
        prefix = [torch.ones_like(factors[..., 0])]
        for k in range(a - 1):
            prefix.append(prefix[-1] * factors[..., k])
        suffix = [torch.ones_like(factors[..., 0])]
        for k in range(a - 1, 0, -1):
            suffix.insert(0, suffix[0] * factors[..., k])
        others = torch.stack([p * q for p, q in zip(prefix, suffix)], -1)   # (B, N, a)
        phi = c * prefix[-1] * factors[..., -1]
        return phi, c.unsqueeze(-1) * self.factor_power.to(z.dtype) * lower * others

    def factored_product(self, z: torch.Tensor, V: torch.Tensor) -> FactoredJacobianProduct | None:
        """φ(z) and ∇φ(z)·V of a product basis (``split``) kept as its two factors', so that the
        learner's contractions run over n_F + n_G terms, not N; None without ``split``.

        Args:
            z: ``(B, n_z)``.
            V: ``(B, n_z, k)``.
        """
        if self.factors is None:
            return None
        return FactoredJacobianProduct.joint(*self.factors.closed_form_product(z, V), self.n_outer)

    def closed_form_product(self, z: torch.Tensor, V: torch.Tensor):
        """φ(z) ``(B, N)`` and ∇φ(z)·V ``(B, N, k)`` from the factor slots alone:
        ∂φ_n/∂z_j = c_n e z_j^(e−1) ∏(other factors of term n) for the slot holding z_j^e, so
        term n's row is Σ_slots (slot derivative)·V[col] — a term's few factors, not all n_z
        coordinates (3 of 12 for the paper's terms; no scatter, which the compiled loop ran 5×
        slower).

        Args:
            z: ``(B, n_z)``.
            V: ``(B, n_z, k)``.
        """
        if self.factors is not None:  # ∇(f ⊗ g)·V = (∇f·V) ⊗ g + f ⊗ (∇g·V)
            factored = self.factored_product(z, V)
            return factored.phi, factored.whole()
        phi, slot_d = self._slots(z)
        rows = V[:, self.factor_col, :]                            # (B, N, a, k): V at each slot's coordinate
        return phi, (slot_d.unsqueeze(-1) * rows).sum(-2)


def monomials(dim: int, degrees: Sequence[int], coords: Sequence[int] | None = None, coefficient: float = 1.0) -> PolynomialBasis:
    """All monomials of the given total degrees over chosen coordinates.

    Terms come degree by degree, each in ``itertools.combinations_with_replacement``
    order (x1², x1x2, x1x3, x2², … for degree 2), the order of Vamvoudakis & Lewis (2010).

    Args:
        dim: n_z, the length of z.
        degrees: total degrees to include, e.g. ``[2]`` or ``[2, 4]``.
        coords: coordinates (0-based) the monomials run over; all by default.
        coefficient: coefficient of every term.
    """
    coords = list(range(dim)) if coords is None else list(coords)
    rows = []
    for d in degrees:
        for combo in itertools.combinations_with_replacement(coords, d):
            row = [0] * dim
            for j in combo:
                row[j] += 1
            rows.append(row)
    return PolynomialBasis(torch.tensor(rows, dtype=torch.long).reshape(-1, dim), coefficient)


def paper51_exponents() -> torch.Tensor:
    """The 51 exponent rows of Section IV in the paper's order (docs/REPRODUCTION.md, "The
    paper's text, corrected"), ``(51, 12)``."""
    def term(*pairs):
        row = [0] * 12
        for j, k in pairs:
            row[j - 1] += k
        return row

    rows = [term((i, 2)) for i in (1, 2, 3)]
    rows += [term((i, 1), (j, 1)) for i in (1, 2, 3) for j in (4, 5, 6)]
    rows += [term((1, 2), (2, 2)), term((1, 2), (3, 2)), term((2, 2), (3, 2))]
    rows += [term((i, 2), (j, 2)) for i in range(1, 7) for j in range(7, 13)]
    return torch.tensor(rows, dtype=torch.long)


def paper51() -> PolynomialBasis:
    """The paper's basis φ(z) = ½[z1², …, z6²z12²] over z = (e, x_r) ∈ R¹² (no arguments)."""
    return PolynomialBasis(paper51_exponents(), 0.5)


def quadratic_form_weights(basis, P: torch.Tensor) -> torch.Tensor:
    """The weights W with Wᵀφ(z) = eᵀPe, e the first ``len(P)`` coordinates of z: the term
    c·e_i² gets P_ii/c, the term c·e_i e_j gets 2P_ij/c, every other term 0. Used to start a
    learner from a known quadratic value (an LQR's, a PD law's).

    Args:
        basis: a :class:`PolynomialBasis`, or any basis with ``quadratic_index(i, j)`` giving
            the index and coefficient of its term e_i e_j (None if it has none); it must have
            that term for every P_ij ≠ 0.
        P: symmetric ``(n_e, n_e)``.

    Raises:
        ValueError: a nonzero P_ij has no term of its own in the basis.
    """
    n = P.shape[0]
    index = getattr(basis, "quadratic_index", None) or (lambda i, j: _monomial_index(basis, i, j))
    W = torch.zeros(basis.size, dtype=P.dtype)
    tiny = 1e-12 * float(P.abs().max())  # a Riccati solver's round-off is not a term
    for i in range(n):  # once, at build time
        for j in range(i, n):
            if abs(float(P[i, j])) <= tiny:
                continue
            hit = index(i, j)
            if hit is None:
                raise ValueError(f"P[{i}, {j}] ≠ 0 but the basis has no term e{i + 1}·e{j + 1} alone")
            k, c = hit
            W[k] = (P[i, i] if i == j else 2 * P[i, j]) / c
    return W


def _monomial_index(basis: PolynomialBasis, i: int, j: int) -> tuple[int, float] | None:
    row = torch.zeros(basis.exponents.shape[1], dtype=basis.exponents.dtype)
    row[i] += 1
    row[j] += 1
    hits = torch.nonzero((basis.exponents == row).all(1)).flatten()
    return (int(hits[0]), float(basis.coefficients[hits[0]])) if len(hits) else None


# ---- registered for configs (the same way a plugin is used) ----

@BASES.register("paper51")
def paper51_of(z_dim) -> PolynomialBasis:
    """The paper's 51-term basis over z ∈ R¹² (docs/REPRODUCTION.md gives its order).

    Args:
        z_dim: n_z (must be 12).
    """
    if z_dim != 12:
        raise ConfigError("basis.kind", f"paper51 is a basis over z ∈ R¹² (the Mecanum tracking task); here z ∈ R^{z_dim}")
    return paper51()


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
    if not isinstance(times, dict) or set(times) - {"degrees", "coords"}:
        raise ConfigError("basis.times", f"must be a mapping {{degrees, coords}}, got {times!r}")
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
    degrees = integers(degrees, 1, 8, "basis.degrees", f"must be integers in [1, 8], got {shown}")
    if coords is not None:
        coords = integers(coords, 0, z_dim - 1, "basis.coords", f"must be integers in [0, {z_dim})")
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
    return PolynomialBasis(E, coefficient, split=(factors, base.exponents))


def _factors(z_dim: int, times: dict) -> torch.Tensor:
    """The exponent rows of ``basis.times`` (one zero row when there is none), ``(F, n_z)``."""
    degrees, coords = times.get("degrees"), times.get("coords")
    if degrees is None:
        return torch.zeros(1, z_dim, dtype=torch.long)
    shown = degrees if isinstance(degrees, list) else [degrees]
    degrees = integers(degrees, 0, 8, "basis.times.degrees", f"must be integers in [0, 8], got {shown}")
    if coords is not None:
        coords = integers(coords, 0, z_dim - 1, "basis.times.coords", f"must be integers in [0, {z_dim})")
    n = len(coords) if coords is not None else z_dim
    if sum(math.comb(n + d - 1, d) for d in degrees) > MAX_WIDTH:
        raise ConfigError("basis.times.degrees", f"gives more than {MAX_WIDTH} factors")
    return monomials(z_dim, degrees, coords).exponents


polynomial.schema = {"coefficient": param("scalar"), "exponents": param(), "coefficients": param()}
