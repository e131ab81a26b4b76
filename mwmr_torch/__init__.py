"""mwmr_torch: continuous-time online actor–critic learning control in PyTorch.

The flagship problem is robust optimal tracking of a three-wheel Mecanum robot with slip
(Zhang, Wang & Wu, IEEE TNNLS 2022). Equation numbers in comments refer to that paper.
"""
from .actor import Actor
from .bases import Basis, MLPBasis, ModuleBasis, PolynomialBasis, monomials, paper51
from .bases.training import BellmanTrainer
from .cost import Cost
from .critic import Critic
from .extrapolation import Extrapolation
from .laws import ActorLaw, CriticLaw, GradientCritic, ModifiedActor, NormalizedLeastSquares, VL2010Actor
from .learner import Evaluation, OnlineActorCritic
from .plants import ControlAffinePlant, LinearPlant, Mecanum3, VL2010Plant
from .probing import NoProbing, PaperProbing, ProbingNoise, SinesProbing
from .reference import HarmonicReference
from .engine import Outcome, simulate
from .registry import Registry
from .solvers import RK4, Dopri5, Euler, Solver, SolverState, SolverStats, Status, StepSizeUnderflow, make_solver
from .tasks import RegulationTask, TrackingTask

from ._version import __version__

__all__ = [
    "Actor", "ActorLaw", "Basis", "BellmanTrainer", "ControlAffinePlant", "Cost", "Critic", "CriticLaw", "Dopri5", "Euler",
    "Evaluation", "Extrapolation", "GradientCritic", "MLPBasis", "HarmonicReference", "LinearPlant", "Mecanum3", "ModifiedActor",
    "ModuleBasis", "NoProbing", "NormalizedLeastSquares", "OnlineActorCritic", "Outcome", "PaperProbing",
    "PolynomialBasis", "ProbingNoise", "RK4", "Registry", "RegulationTask", "SinesProbing", "Solver", "SolverState",
    "SolverStats", "Status", "StepSizeUnderflow", "TrackingTask", "VL2010Actor", "VL2010Plant", "make_solver",
    "monomials", "paper51", "simulate",
]
