"""The online actor–critic: critic and actor weights over a basis, their update laws, probing
noise, Bellman-error extrapolation, and the joint right-hand side that integrates them with the plant."""
from .actor import Actor
from .critic import Critic
from .extrapolation import Extrapolation
from .laws import ActorLaw, CriticLaw, GradientCritic, ModifiedActor, NormalizedLeastSquares, StaFActor, StaFCritic, VL2010Actor
from .learner import Evaluation, OnlineActorCritic
from .probing import NoProbing, PaperProbing, ProbingNoise, SinesProbing

__all__ = ["Actor", "ActorLaw", "Critic", "CriticLaw", "Evaluation", "Extrapolation", "GradientCritic",
           "ModifiedActor", "NoProbing", "NormalizedLeastSquares", "OnlineActorCritic", "PaperProbing",
           "ProbingNoise", "SinesProbing", "StaFActor", "StaFCritic", "VL2010Actor"]
