import pytest
import torch
from torch import nn

from mwmr_torch import ModuleBasis, PolynomialBasis, monomials, paper51
from mwmr_torch.bases import FactoredJacobianProduct, paper51_exponents


def finite_difference_jacobian(basis, z, h=1e-6):
    cols = []
    for k in range(z.shape[1]):
        dz = torch.zeros_like(z)
        dz[:, k] = h
        cols.append((basis(z + dz) - basis(z - dz)) / (2 * h))
    return torch.stack(cols, -1)


def test_paper51_terms_follow_errata_order():
    E = paper51_exponents()
    assert E.shape == (51, 12)
    def row(**pairs):
        r = torch.zeros(12, dtype=torch.long)
        for k, v in pairs.items():
            r[int(k[1:]) - 1] = v
        return r
    assert torch.equal(E[0], row(z1=2)) and torch.equal(E[2], row(z3=2))
    assert torch.equal(E[3], row(z1=1, z4=1)) and torch.equal(E[11], row(z3=1, z6=1))
    assert torch.equal(E[12], row(z1=2, z2=2)) and torch.equal(E[14], row(z2=2, z3=2))
    assert torch.equal(E[15], row(z1=2, z7=2)) and torch.equal(E[20], row(z1=2, z12=2))
    assert torch.equal(E[21], row(z2=2, z7=2)) and torch.equal(E[50], row(z6=2, z12=2))
    assert len({tuple(r.tolist()) for r in E}) == 51


def test_paper51_values_and_coefficient():
    z = torch.arange(1.0, 13.0).unsqueeze(0) / 10
    phi = paper51()(z)[0]
    assert phi[0] == pytest.approx(0.5 * 0.1**2)
    assert phi[4] == pytest.approx(0.5 * 0.1 * 0.5)          # z1 z5
    assert phi[13] == pytest.approx(0.5 * 0.1**2 * 0.3**2)   # z1² z3²
    assert phi[50] == pytest.approx(0.5 * 0.6**2 * 1.2**2)   # z6² z12²
    # every term vanishes at e = 0 (z1..z6 = 0)
    z0 = torch.cat((torch.zeros(1, 6), torch.randn(1, 6)), -1)
    assert paper51()(z0).abs().max() == 0


def test_monomial_order_matches_vl2010():
    b = monomials(3, [2])
    assert b.exponents.tolist() == [[2, 0, 0], [1, 1, 0], [1, 0, 1], [0, 2, 0], [0, 1, 1], [0, 0, 2]]
    b = monomials(4, [1, 2], coords=[1, 3], coefficient=0.5)
    assert b.exponents.tolist() == [[0, 1, 0, 0], [0, 0, 0, 1], [0, 2, 0, 0], [0, 1, 0, 1], [0, 0, 0, 2]]
    assert b.coefficients.tolist() == [0.5] * 5


class Tanh2(nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(3, 5)

    def forward(self, z):
        return torch.tanh(self.lin(z)) ** 2


@pytest.mark.parametrize("mode", ["forward", "reverse", "auto"])
@pytest.mark.parametrize("make", [paper51, lambda: monomials(12, [2, 4], coords=[0, 1, 6, 11]),
                                  lambda: PolynomialBasis([[3, 0, 1], [0, 0, 0], [1, 2, 2]], [1.0, 2.0, -0.5]),
                                  lambda: ModuleBasis(Tanh2().double(), 3, 5)])
def test_jacobian_matches_finite_differences(make, mode):
    torch.manual_seed(0)
    basis = make()
    basis.jacobian_mode = mode
    z = torch.randn(4, basis.in_dim)
    phi, dphi = basis.value_and_jacobian(z)
    assert phi.shape == (4, basis.size) and dphi.shape == (4, basis.size, basis.in_dim)
    torch.testing.assert_close(phi, basis(z))
    torch.testing.assert_close(dphi, finite_difference_jacobian(basis, z), rtol=1e-7, atol=1e-8)


def _times_basis():
    """The monomials of degrees 2 and 3 in 3 error coordinates (16) times those of degrees 0–2 in
    3 reference coordinates (10): the product form ``basis.times`` builds (optimal_q1's kind)."""
    from mwmr_torch.bases.polynomial import polynomial

    return polynomial(6, degrees=[2, 3], coords=[0, 1, 2], coefficient=0.5, times={"degrees": [0, 1, 2], "coords": [3, 4, 5]})


def test_a_product_basis_equals_its_monomials_written_out():
    """basis.times's product form (φ = f ⊗ g, ∇φ·V = (∇f·V) ⊗ g + f ⊗ (∇g·V)) against the same
    exponents and coefficient as one flat list of monomials, and its checks."""
    torch.manual_seed(1)
    b = _times_basis()
    assert b.factors is not None and (b.n_outer, b.factors.size, b.size) == (10, 26, 160)
    assert not hasattr(b, "factor_index")  # its terms own no slots: the factors hold them
    flat = PolynomialBasis(b.exponents, b.coefficients)
    z, V = torch.randn(7, 6), torch.randn(7, 6, 4)
    torch.testing.assert_close(b(z), flat(z), rtol=1e-14, atol=0)
    for (p, d), (q, e) in [(b.closed_form_product(z, V), flat.closed_form_product(z, V)),
                           (b.value_and_jacobian(z), flat.value_and_jacobian(z))]:
        torch.testing.assert_close(p, q, rtol=1e-14, atol=0)
        torch.testing.assert_close(d, e, rtol=1e-13, atol=1e-14)
    F, G = b.factors.exponents[:10], b.factors.exponents[10:]
    with pytest.raises(ValueError, match="every row of F plus every row of G"):
        PolynomialBasis(b.exponents, 0.5, split=(G, F))  # G outer: another order of the terms
    with pytest.raises(ValueError, match="one coefficient for every term"):
        PolynomialBasis(b.exponents, torch.arange(b.size, dtype=torch.float64), split=(F, G))


def _closed_form_bases():
    from mwmr_torch.bases import MLPBasis, QuadraticMLPBasis, RBFBasis, StaFBasis, grid_centres

    return {
        "paper51": paper51(),
        "poly_pad": PolynomialBasis([[3, 0, 1], [0, 0, 0], [1, 2, 2]], [1.0, 2.0, -0.5]),
        "poly_times": _times_basis(),
        "mlp_tanh": MLPBasis(4, 6, [8, 5], "tanh", vanish_dims=2, seed=1),
        "mlp_softplus": MLPBasis(3, 5, [7], "softplus", seed=2),
        "mlp_silu": MLPBasis(3, 5, [7], "silu", seed=3),
        "mlp_sigmoid": MLPBasis(3, 5, [7], "sigmoid", seed=4),
        "quadratic_mlp": QuadraticMLPBasis(6, 3, size=4, widths=[6], seed=5),
        "quadratic_mlp_linear": QuadraticMLPBasis(6, 3, size=2, widths=[5], seed=6, linear=True),
        "rbf": RBFBasis(grid_centres(3, 2, 1.0), 0.8),
        "rbf_normalized_subtract": RBFBasis(grid_centres(3, 2, 1.0), 0.8, normalized=True, vanish="subtract"),
        "staf": StaFBasis([[0.0, 1.0, 0.5], [-1.0, 0.0, 0.2], [0.3, -0.7, 0.0]], 0.1, 0.5),
    }


@pytest.mark.parametrize("name", list(_closed_form_bases()))
def test_every_built_in_basis_has_a_closed_form_jacobian_and_product(name):
    """Mode auto is each basis' own ∇φ (no autograd: the compiled loop exports it): equal to
    finite differences and to autograd, and ∇φ·V to the product of the two."""
    torch.manual_seed(0)
    b = _closed_form_bases()[name]
    z = torch.randn(5, b.in_dim, dtype=torch.float64) * 0.7
    V = torch.randn(5, b.in_dim, 4, dtype=torch.float64)
    phi, dphi = b.value_and_jacobian(z)
    phi_v, dphi_v = b.value_and_jacobian_product(z, V)
    torch.testing.assert_close(phi, b(z), rtol=1e-13, atol=1e-15)
    torch.testing.assert_close(phi_v, phi, rtol=1e-13, atol=1e-15)
    torch.testing.assert_close(dphi, finite_difference_jacobian(b, z), rtol=1e-6, atol=1e-8)
    torch.testing.assert_close(dphi_v, dphi @ V, rtol=1e-12, atol=1e-13)
    _, shared = b.value_and_jacobian_product(z, V[0])  # one V for every row
    torch.testing.assert_close(shared, dphi @ V[0], rtol=1e-12, atol=1e-13)
    # the learner's contractions of ∇φ·V: a product basis keeps its factors, the others it whole
    jp = b.jacobian_product(z, V)
    assert isinstance(jp, FactoredJacobianProduct) == (name in ("poly_times", "quadratic_mlp", "quadratic_mlp_linear"))
    W, c = torch.randn(5, b.size, dtype=torch.float64), torch.randn(5, 3, dtype=torch.float64)
    whole = dphi @ V
    torch.testing.assert_close(jp.phi, phi, rtol=1e-13, atol=1e-15)
    torch.testing.assert_close(jp.whole(), whole, rtol=1e-12, atol=1e-13)
    torch.testing.assert_close(jp.column(0), whole[..., 0], rtol=1e-12, atol=1e-13)
    torch.testing.assert_close(jp.weigh(W), torch.einsum("bnk,bn->bk", whole, W), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(jp.weigh(W[:1], 1), torch.einsum("bnk,n->bk", whole[..., 1:], W[0]), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(jp.apply(c, 1), torch.einsum("bnk,bk->bn", whole[..., 1:], c), rtol=1e-12, atol=1e-12)
    b.jacobian_mode = "reverse"
    _, auto = b.value_and_jacobian(z)
    torch.testing.assert_close(auto, dphi, rtol=1e-11, atol=1e-13)
    assert not isinstance(b.jacobian_product(z, V), FactoredJacobianProduct)  # autograd's, whole
    b.jacobian_mode = "auto"  # the closed form keeps a graph where asked (hidden-layer training)
    _, d = b.value_and_jacobian_product(z.clone().requires_grad_(True), V, create_graph=True)
    assert d.requires_grad


def test_jacobian_at_zero_is_finite():
    # z⁰ factors must not produce 0·∞ in autograd
    b = paper51()
    for mode in ("forward", "reverse"):
        b.jacobian_mode = mode
        _, d = b.value_and_jacobian(torch.zeros(2, 12))
        assert torch.isfinite(d).all() and d.abs().max() == 0


def test_float32_basis_keeps_dtype():
    b = paper51()
    z = torch.randn(3, 12, dtype=torch.float32)
    phi, dphi = b.value_and_jacobian(z)
    assert phi.dtype == dphi.dtype == torch.float32


def test_paper51_has_rank_36_on_the_reference_orbit():
    """On the harmonic reference ω_k² q_r,k² + v_r,k² = a_k²ω_k² is constant, which makes 15
    combinations of the 51 terms vanish identically (9 for the position errors, 6 for the
    velocity errors): no probing can identify those 15 weight directions."""
    from mwmr_torch import HarmonicReference

    torch.manual_seed(0)
    ref = HarmonicReference([0.5, 1.0, 1.0], [2.0, 1.0, 0.5], [0.0, 0.0, 0.0])
    z = torch.cat((torch.randn(2000, 6), ref.at(torch.rand(2000) * 100)), -1)
    s = torch.linalg.svdvals(paper51()(z))
    assert int((s > 1e-10 * s[0]).sum()) == 36
    # off the orbit all 51 are independent
    z_free = torch.randn(2000, 12)
    s = torch.linalg.svdvals(paper51()(z_free))
    assert int((s > 1e-10 * s[0]).sum()) == 51


@pytest.mark.parametrize("activation", ["tanh", "softplus", "silu"])
def test_mlp_basis_vanishes_at_zero_error_and_has_autograd_jacobian(activation):
    from mwmr_torch import MLPBasis

    torch.manual_seed(0)
    b = MLPBasis(12, size=8, widths=[16, 16], activation=activation, vanish_dims=6, seed=3)
    z = torch.randn(5, 12)
    z0 = z.clone()
    z0[:, :6] = 0
    assert b(z0).abs().max() == 0 and (b(z) >= 0).all() and b(z).abs().max() > 0
    for mode in ("forward", "reverse"):
        b.jacobian_mode = mode
        _, d0 = b.value_and_jacobian(z0)
        assert d0.abs().max() < 1e-12          # zero gradient at e = 0: no control at zero error
        _, d = b.value_and_jacobian(z)
        torch.testing.assert_close(d, finite_difference_jacobian(b, z), rtol=1e-6, atol=1e-8)
    # same seed, same features
    torch.testing.assert_close(MLPBasis(12, 8, [16, 16], activation, 6, seed=3)(z), b(z))
