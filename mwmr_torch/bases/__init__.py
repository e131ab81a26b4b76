"""Bases φ(z): polynomial (incl. the paper's 51 terms), MLP, StaF kernels, Gaussian RBFs."""
from .base import Basis, ModuleBasis, ProductBasis
from .mlp import MLPBasis, QuadraticMLPBasis, forward_tangents
from .polynomial import PolynomialBasis, monomials, paper51, paper51_exponents
from .products import FactoredJacobianProduct, JacobianProduct
from .rbf import RBFBasis, grid_centres, random_centres
from .staf import StaFBasis

__all__ = ["Basis", "FactoredJacobianProduct", "JacobianProduct", "MLPBasis", "ModuleBasis", "PolynomialBasis",
           "ProductBasis", "QuadraticMLPBasis", "RBFBasis", "StaFBasis", "forward_tangents", "grid_centres", "monomials",
           "paper51", "paper51_exponents", "random_centres"]
