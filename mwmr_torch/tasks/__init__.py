"""What the controller is asked to do: the reference generator, the tracking or regulation task
(the error system (12)–(13)) and the cost (14) with its λ_M²."""
from .cost import Cost, NoStateCost, QuadraticStateCost
from .reference import HarmonicReference
from .task import RegulationTask, TrackingTask

__all__ = ["Cost", "HarmonicReference", "NoStateCost", "QuadraticStateCost", "RegulationTask", "TrackingTask"]
