"""Optima to score learning against, below the engine that builds problems: the known V* and u*
of a plant or a linear-quadratic problem (:mod:`.known`) and the least cost over a horizon
computed by direct shooting where none is known (:mod:`.direct`)."""
from .direct import DirectOptimum, direct_optimum
from .known import KnownOptimum, hjb_control, hjb_residual, known_optimum, region_points, region_value_error

__all__ = ["DirectOptimum", "KnownOptimum", "direct_optimum", "hjb_control", "hjb_residual", "known_optimum",
           "region_points", "region_value_error"]
