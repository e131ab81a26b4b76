"""What the controller is asked to do: the reference generator, the tracking or regulation task
(the error system (12)–(13)) and the cost (14)."""
from .cost import Cost
from .reference import HarmonicReference
from .task import RegulationTask, TrackingTask

__all__ = ["Cost", "HarmonicReference", "RegulationTask", "TrackingTask"]
