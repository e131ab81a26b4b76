"""From a config to a simulated run: the component registries (:mod:`.components`), the problem
they build (:mod:`.problem`, with each component's contract checked in :mod:`.contracts`, the
initial weights of :mod:`.starts` and the extrapolation points of :mod:`.points`), the one
integration loop every command uses (:mod:`.simulation`) and frozen-controller rollouts
(:mod:`.rollout`)."""
from .problem import Problem, build
from .simulation import Outcome, landing_times, log_times, simulate

__all__ = ["Outcome", "Problem", "build", "landing_times", "log_times", "simulate"]
