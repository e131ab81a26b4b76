"""The component registries, by config key: which registry resolves each component choice.

Each built-in registers itself beside its class (``bases/polynomial.py`` registers
``polynomial``, ``learning/laws.py`` its laws, …) with :meth:`~mwmr_torch.core.registry.Registry.register`,
exactly as a plugin's ``module:Name`` is used: a class or factory whose signature is its
parameters' names and defaults, whose optional ``schema`` attribute declares their checks
(:func:`mwmr_torch.core.config.param`) and whose ``per_member`` attribute lists those a batch's
members may differ in. :func:`mwmr_torch.core.registry.create` calls it with the section's keys
it names (written in the section, or in its ``params`` mapping: the same thing) plus the context
values it asks for:

==================  ======================  ==============================================
registry            config key              context a factory may ask for
==================  ======================  ==============================================
:data:`PLANTS`      ``plant.kind``          ``seed``
:data:`REFERENCES`  ``task.reference.kind`` ``dim`` (the plant's state size), ``seed``
:data:`BASES`       ``basis.kind``          ``z_dim``, ``error_dim``, ``seed``
:data:`CRITIC_LAWS` ``critic.law``          ``seed``
:data:`ACTOR_LAWS`  ``actor.law``           ``seed``
:data:`PROBING`     ``probing.kind``        ``input_dim``, ``seed``
:data:`LAMBDA_M`    ``cost.lambda_m.kind``  ``error_dim``, ``z_dim``, ``seed``
:data:`CONTROLLERS` ``compare.controllers`` ``task``, ``scale`` (``(B,)`` gain multipliers),
                                            ``Q``, ``R`` (numpy), ``seed``
==================  ======================  ==============================================

Per-member arguments (``plant.slip``, ``critic.eta_c``, …) arrive as ``(B,)`` tensors, one
entry per batch member.
"""
from __future__ import annotations

# importing the packages registers their built-ins
from .. import bases, controllers, learning, plants, tasks  # noqa: F401
from ..core.registry import ACTOR_LAWS, BASES, CONTROLLERS, CRITIC_LAWS, LAMBDA_M, PLANTS, PROBING, REFERENCES
from ..learning import laws, probing  # noqa: F401 - registers the laws and probing signals
from ..tasks import cost, reference  # noqa: F401 - registers λ_M² and the reference

__all__ = ["ACTOR_LAWS", "BASES", "CONTROLLERS", "CRITIC_LAWS", "LAMBDA_M", "PLANTS", "PROBING", "REFERENCES", "REGISTRIES"]

#: config key of each component choice → its registry
REGISTRIES = {
    ("plant", "kind"): PLANTS,
    ("task", "reference", "kind"): REFERENCES,
    ("basis", "kind"): BASES,
    ("critic", "law"): CRITIC_LAWS,
    ("actor", "law"): ACTOR_LAWS,
    ("probing", "kind"): PROBING,
    ("cost", "lambda_m", "kind"): LAMBDA_M,
}
