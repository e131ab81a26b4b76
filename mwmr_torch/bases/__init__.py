"""Bases φ(z) for the critic and the actor."""
from .base import Basis, ModuleBasis
from .mlp import MLPBasis, QuadraticMLPBasis
from .polynomial import PolynomialBasis, monomials, paper51, paper51_exponents

__all__ = ["Basis", "MLPBasis", "ModuleBasis", "PolynomialBasis", "QuadraticMLPBasis", "monomials", "paper51",
           "paper51_exponents"]
