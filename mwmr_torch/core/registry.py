"""Component registries: every component choice of a config is a built-in name or
``"module:Name"``.

One :class:`Registry` per kind of component (plant, reference, basis, critic law, actor law,
probing, controller). The built-ins register themselves with :meth:`Registry.register`,
exactly as a plugin could, so they are the examples. A ``"module:Name"`` spec imports
``module`` from ``sys.path`` with the search folders first (the config file's own folder,
recorded in the config as ``plugin_path``, so that ``my_plant.py`` beside ``my.yaml`` works
with nothing installed and a resumed run finds it from any working directory).

``Name`` (a class or a factory) is called with the section's ``params`` mapping as keyword
arguments, plus whichever of the section's own keys and the problem's context values
(``state_dim``, ``input_dim``, ``z_dim``, ``seed``, …) its signature names. A section key
set away from its default that the factory does not take is an error, not silently dropped.

This module imports nothing else of the package: every layer may use it.
"""
from __future__ import annotations

import difflib
import importlib
import inspect
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from .config import ConfigError

#: the default of a parameter its component requires
REQUIRED = "<required>"


@dataclass
class Component:
    """A resolved component choice.

    Attributes:
        factory: the class or function to call.
        spec: the config's value (a built-in name or ``module:Name``).
        origin: where it came from: ``{"builtin": name}`` or ``{"module", "name", "file"}``.
    """

    factory: Callable
    spec: str
    origin: dict = field(default_factory=dict)

    @property
    def schema(self) -> dict:
        """The checks of its parameters (its ``schema`` attribute, name → :func:`~mwmr_torch.core.config.param`;
        none declared: only the signature's names are checked)."""
        return dict(getattr(self.factory, "schema", None) or {})

    def parameters(self) -> dict[str, Any]:
        """Its parameters and their defaults, from the signature (a required one maps to
        :data:`REQUIRED`); keyword arguments only, ``**kwargs`` left out."""
        names, _ = self.signature()
        try:
            sig = inspect.signature(self.factory)
        except (TypeError, ValueError):
            return {}
        return {n: (REQUIRED if p.default is p.empty else p.default) for n, p in sig.parameters.items() if n in names}

    @property
    def per_member(self) -> tuple:
        """The keyword arguments the factory takes one value per batch member for (its
        ``per_member`` declaration; none for a plain function)."""
        return tuple(getattr(self.factory, "per_member", ()))

    def signature(self) -> tuple[set[str], bool]:
        """(the keyword names the factory lists, whether it also takes any ``**kwargs``)."""
        if inspect.isclass(self.factory):
            # the class whose constructor it keeps: nn.Module's (or object's) takes no arguments. Asked
            # by owner, not by the function: torch._dynamo, once imported, wraps nn.Module.__init__ in a
            # function whose signature is (*args, **kwargs)
            owner = next((k for k in self.factory.__mro__ if "__init__" in vars(k)), object)
            if owner is object or owner.__module__.startswith("torch."):
                return set(), False
        try:
            sig = inspect.signature(self.factory)
        except (TypeError, ValueError):
            return set(), True
        names = {n for n, p in sig.parameters.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        return names, any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values())


class Registry:
    """The named built-ins of one kind of component, and the resolver of ``module:Name``.

    Args:
        kind: what it holds, for messages (``"plant"``, ``"basis"``, …).
    """

    def __init__(self, kind: str):
        self.kind = kind
        self._builtins: dict[str, Callable] = {}

    def register(self, name: str, factory: Callable | None = None):
        """Register a built-in under ``name``; usable as a decorator.

        Args:
            name: the config value that selects it.
            factory: the class or function (omit to decorate).
        """
        def add(f):
            if name in self._builtins:
                raise ValueError(f"{self.kind} {name!r} is registered twice")
            self._builtins[name] = f
            return f
        return add(factory) if factory is not None else add

    def names(self) -> tuple[str, ...]:
        """The built-in names (no arguments)."""
        return tuple(self._builtins)

    def resolve(self, spec: Any, key: str, search: list[str] | tuple = ()) -> Component:
        """The component a config value names.

        Args:
            spec: a built-in name or ``"module:Name"`` (``Name`` may be dotted).
            key: the config key, for messages.
            search: folders searched first for the module.

        Raises:
            ConfigError: not a known name nor an importable ``module:Name``.
        """
        if isinstance(spec, str) and spec in self._builtins:
            return Component(self._builtins[spec], spec, {"builtin": spec})
        if not isinstance(spec, str) or spec.count(":") != 1 or not all(spec.split(":")):
            raise ConfigError(key, f"must be one of {', '.join(self._builtins)} or 'module:Name'; got {spec!r}")
        module_name, attr = spec.split(":")
        module = import_plugin(module_name, key, search)
        obj = module
        for part in attr.split("."):
            if not hasattr(obj, part):
                raise ConfigError(key, f"module {module_name!r} ({module.__file__}) has no {attr!r}")
            obj = getattr(obj, part)
        if not callable(obj):
            raise ConfigError(key, f"{spec} is not a class or a function")
        file = getattr(module, "__file__", None)
        return Component(obj, spec, {"module": module_name, "name": attr,
                                     "file": str(Path(file).resolve()) if file else None})


def one_line(exc: BaseException) -> str:
    """A plugin's error as ``Type: first line`` (its message may span lines).

    Args:
        exc: the error.
    """
    text = str(exc).splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"


def import_plugin(module_name: str, key: str, search=()):
    """Import a plugin module, the folders in ``search`` put first on ``sys.path``.

    Args:
        module_name: dotted module name.
        key: the config key, for messages.
        search: folders searched first.

    Raises:
        ConfigError: the import fails (the message names the module and the error).
    """
    for folder in reversed([str(Path(s)) for s in search]):
        if folder in sys.path:
            sys.path.remove(folder)
        sys.path.insert(0, folder)
    importlib.invalidate_caches()
    try:
        return importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001 - whatever the plugin raises on import is the user's to see
        where = f" (searched {', '.join(map(str, search))} first)" if search else ""
        raise ConfigError(key, f"cannot import {module_name!r}{where}: {one_line(exc)}") from None


def _closest(name: str, takes: set, prefix: str, otherwise: str = "") -> str:
    """The hint of an unknown parameter: the closest name the component takes, else all of them."""
    close = difflib.get_close_matches(name, sorted(takes), n=1)
    return f" (did you mean '{prefix}.{close[0]}'?)" if close else f"; it takes {', '.join(sorted(takes)) or 'none'}{otherwise}"


def create(component: Component, key: str, params: dict, section: dict, context: dict):
    """Call a component's factory: ``params`` as keyword arguments, plus the section keys and
    context values its signature names.

    Args:
        component: the resolved component.
        key: the config key of the choice (``plant.kind``), for messages.
        params: the section's ``params`` mapping (always passed whole).
        section: the parameters set in the section itself (beside ``params``), ``{name: value}``.
        context: problem values a factory may ask for by name (``state_dim``, ``seed``, …).

    Raises:
        ConfigError: a parameter the factory does not take (with the closest name it does), one
            set twice, or the call fails.
    """
    base = key.rsplit(".", 1)[0]
    names, any_kw = component.signature()
    kwargs = {}
    for name, value in section.items():
        if name in params:
            raise ConfigError(f"{base}.params.{name}", f"is also set as {base}.{name}; set it once")
        if name in context:
            raise ConfigError(f"{base}.{name}", f"is the problem's ({name} is given to {component.spec}, not set)")
        if name in names or any_kw:
            kwargs[name] = value
        else:
            hint = _closest(name, names - set(context), base, f" (to switch components, set {base}.{name}=null or give "
                                                              "the whole section)")
            raise ConfigError(f"{base}.{name}", f"does not apply to {component.spec} (it takes no {name!r}){hint}")
    for name, value in context.items():
        if name in names and name not in kwargs and name not in params:
            kwargs[name] = value
    given = sorted(set(params) & set(context))
    if given:
        raise ConfigError(f"{base}.params.{given[0]}", f"is the problem's ({given[0]} is given to {component.spec}, not set)")
    unknown = [] if any_kw else sorted(set(params) - names)
    if unknown:
        hint = _closest(unknown[0], names - set(context), f"{base}.params")
        raise ConfigError(f"{base}.params.{unknown[0]}", f"{component.spec} takes no such argument{hint}")
    try:
        return component.factory(**params, **kwargs)
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - a plugin's own error, as one line naming the key
        raise ConfigError(f"{base}.params" if params else key, f"{component.spec} failed: {one_line(exc)}") from None



# ---- the registries -------------------------------------------------------------------------
# Here, below every layer, so that each built-in registers beside its class (bases/polynomial.py
# registers "polynomial", learning/laws.py its laws, …) exactly as a plugin module could.

PLANTS = Registry("plant")
REFERENCES = Registry("reference")
BASES = Registry("basis")
CRITIC_LAWS = Registry("critic law")
ACTOR_LAWS = Registry("actor law")
PROBING = Registry("probing")
CONTROLLERS = Registry("controller")
LAMBDA_M = Registry("λ_M² state cost")
