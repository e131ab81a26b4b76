"""From a config to a simulated run: the component registries (:mod:`.components`), the problem
they build (:mod:`.build`) and the one integration loop every command uses (:mod:`.simulation`)."""
from .problem import Problem, build
from .simulation import Outcome, log_times, simulate

__all__ = ["Outcome", "Problem", "build", "log_times", "simulate"]
