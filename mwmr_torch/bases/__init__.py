"""Bases φ(z): polynomial (incl. the paper's 51 terms), MLP, StaF kernels, Gaussian RBFs."""
from .base import Basis, ModuleBasis
from .mlp import MLPBasis, QuadraticMLPBasis
from .polynomial import PolynomialBasis, monomials, paper51, paper51_exponents
from .rbf import RBFBasis, grid_centres, random_centres
from .staf import StaFBasis

__all__ = ["Basis", "MLPBasis", "ModuleBasis", "PolynomialBasis", "QuadraticMLPBasis", "RBFBasis", "StaFBasis",
           "grid_centres", "monomials", "paper51", "paper51_exponents", "random_centres"]
