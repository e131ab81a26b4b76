"""Bases φ(z) for the critic and the actor."""
from .base import Basis, ModuleBasis
from .polynomial import PolynomialBasis, monomials, paper51, paper51_exponents

__all__ = ["Basis", "ModuleBasis", "PolynomialBasis", "monomials", "paper51", "paper51_exponents"]
