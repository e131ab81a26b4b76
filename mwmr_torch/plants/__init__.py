"""Plants: the Mecanum robot of the paper and two generic plants for checking the laws."""
from .base import ControlAffinePlant
from .linear import LinearPlant
from .mecanum import TABLE_I, Mecanum3, rotation
from .vl2010 import VL2010Plant

__all__ = ["ControlAffinePlant", "LinearPlant", "Mecanum3", "VL2010Plant", "TABLE_I", "rotation"]
