"""Plants: the Mecanum robot (1)–(8), linear plants, and problems with known optima."""
from .base import ControlAffinePlant
from .linear import LinearPlant
from .mecanum import TABLE_I, Mecanum3, rotation
from .oscillator import OscillatorPlant
from .vl2010 import VL2010Plant
from .vrabie2009 import Vrabie2009Plant

__all__ = ["ControlAffinePlant", "LinearPlant", "Mecanum3", "OscillatorPlant", "TABLE_I", "VL2010Plant",
           "Vrabie2009Plant", "rotation"]
