"""What the controller is asked to do: the reference generator, the tracking or regulation task
(the error system (12)–(13)), the cost (14) with its λ_M², and known optima."""
from .cost import Cost, NoStateCost, QuadraticStateCost
from .optimum import KnownOptimum, hjb_residual, known_optimum
from .reference import HarmonicReference
from .task import RegulationTask, TrackingTask

__all__ = ["Cost", "HarmonicReference", "KnownOptimum", "NoStateCost", "QuadraticStateCost", "RegulationTask",
           "TrackingTask", "hjb_residual", "known_optimum"]
