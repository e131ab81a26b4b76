"""From a config to a simulated run: the component registries (:mod:`.components`), the problem
they build (:mod:`.problem`) and the one integration loop every command uses (:mod:`.simulation`)."""
from .problem import Problem, build
from .simulation import Outcome, landing_times, log_times, simulate

__all__ = ["Outcome", "Problem", "build", "landing_times", "log_times", "simulate"]
