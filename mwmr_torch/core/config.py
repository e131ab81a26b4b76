"""YAML run configurations: defaults, loading, ``--set`` overrides and validation.

A config is a nested dict. :data:`SCHEMA` declares every key once — its default, choices,
bounds and whether batch members may differ in it — and :data:`DEFAULTS` is derived from it;
a user file overrides any subset. Unknown keys, wrong types and impossible values raise
:class:`ConfigError`, whose message names the key (and suggests a close one for typos).
Checks that need the problem's sizes (Q's shape, W0's length, …) happen in
:mod:`mwmr_torch.engine.problem`, also before anything runs.
"""
from __future__ import annotations

import copy
import difflib
import functools
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError  # noqa: F401 - its home, re-exported

INF = math.inf


@dataclass(frozen=True)
class Key:
    """One config key of :data:`SCHEMA`: its default and how it is checked.

    Attributes:
        default: the value when the user gives none (None: unset, allowed).
        kind: ``numbers`` (a number or nested lists of numbers), ``scalar`` (one number),
            ``choice``, ``integer``, ``bool``, ``compile`` (true, false, auto or cached), ``name``
            (file-name-safe string), ``seed``,
            ``component`` (a built-in name or ``module:Name``), ``params`` (a component's
            keyword arguments), ``weights`` (numbers, ``lqr`` or ``{P: matrix}``), ``device``,
            ``folders``, ``controllers`` or ``scales``.
        choices: the admissible values of a ``choice``.
        bound: ``positive`` or ``non_negative`` (numbers), or None.
        range: ``(lo, hi)`` of an ``integer``.
        per_member: batch members may differ in it (the framework's own per-member keys; a
            component adds those it declares, see :func:`mwmr_torch.engine.problem.per_member_keys`).
    """

    default: Any
    kind: str = "numbers"
    choices: tuple = ()
    bound: str | None = None
    range: tuple | None = None
    per_member: bool = False


def _c(default, *choices):
    return Key(default, "choice", choices)


def _pos(default, kind="numbers"):
    return Key(default, kind, bound="positive")


def _nonneg(default, kind="numbers", per_member=False):
    return Key(default, kind, bound="non_negative", per_member=per_member)


PARAMS = Key({}, "params")

#: Every config key: defaults, choices, bounds and per-member marks in one place.
SCHEMA: dict[str, Any] = {
    "name": Key("run", "name"),
    "seed": Key(0, "seed"),
    "duration": _pos(10.0),
    # where the tensors live and in which precision (float64 is the default for simulation)
    "device": Key("cpu", "device"),
    "dtype": _c("float64", "float64", "float32"),
    # folders searched first for "module:Name" components; load() puts the config file's folder here
    "plugin_path": Key([], "folders"),
    # A component's section (plant, task.reference, cost.lambda_m, basis, critic, actor, probing)
    # holds the framework's keys below and, beside them, the chosen component's own parameters:
    # their names, defaults and checks are the component's (its signature and ``schema``), the same
    # for a built-in and a plugin, written in the section or in its ``params`` mapping.
    "plant": {"kind": Key("mecanum3", "component"), "params": PARAMS, "x0": Key(None, per_member=True)},
    "task": {
        "kind": _c("tracking", "tracking", "regulation"),
        "reference": {"kind": Key("harmonic", "component"), "params": PARAMS},
    },
    "cost": {"Q": Key(1.0), "R": Key(1.0), "discount": _nonneg(0.0, per_member=True),
             # λ_M²(z): none, quadratic (κ‖e‖²) or module:Name (an nn.Module z → (B,), ≥ 0)
             "lambda_m": {"kind": Key("none", "component"), "params": PARAMS}},
    "basis": {"kind": Key("paper51", "component"), "params": PARAMS,
              # hidden layers trained on δ² (slow time scale); lr: 0 keeps them fixed
              "train": {"lr": _nonneg(0.0), "every": _pos(1.0), "optimizer": _c("adam", "adam", "sgd"),
                        "steps": Key(1, "integer", range=(1, 1000))}},
    "critic": {"law": Key("normalized_ls", "component"), "params": PARAMS, "W0": Key(0.0, "weights", per_member=True),
               "Gamma0": Key(1.0, per_member=True),
               # Bellman-error extrapolation [24]; points: 0 is off
               "extrapolation": {"points": Key(0, "integer", range=(0, 100_000)),
                                 "sampler": _c("box", "box", "grid", "reference", "orbit", "state"), "box": Key(1.0),
                                 # state: half-widths box·(‖e‖² + dbar)/(1 + v2‖e‖²) (the StaF
                                 # code's rule) when dbar is set, else box
                                 "spread": {"dbar": _pos(None), "v2": _nonneg(1.0)}, "eta_c2": _nonneg(1.0, per_member=True),
                                 "resample": Key(False, "bool"),
                                 # β₂: the points' own forgetting of Γ ((29)'s βΓ is scaled by ηc:
                                 # with ηc = 0 nothing else forgets)
                                 "forgetting": _nonneg(0.0)}},
    "actor": {"law": Key("modified", "component"), "params": PARAMS, "W0": Key(0.0, "weights", per_member=True)},
    "probing": {"kind": Key("paper", "component"), "params": PARAMS},
    "solver": {"method": _c("dopri5", "euler", "rk4", "dopri5"), "dt": _pos(None), "rtol": _pos(1e-6),
               "atol": _pos(1e-8), "max_step": _pos(INF), "min_step": _pos(1e-10), "blowup": _pos(1e6),
               "compile": Key("auto", "compile"), "loop": _c("auto", "auto", "stage", "step"),
               "compile_budget": _pos(240.0), "dense_output": Key(False, "bool"),
               "step_size": _c("per_member", "per_member", "shared")},
    # the controllers compare runs beside the learner (built-in names, module:Name, or
    # {kind, params, label}) and the gain multipliers each is tuned over
    "compare": {"controllers": Key(["robust_nn_pd", "backstepping", "pd", "lqr"], "controllers"),
                "scales": Key([0.25, 0.5, 1.0, 2.0, 4.0, 8.0], "scales")},
    "logging": {"every": _pos(0.1), "histograms": Key(20, "integer", range=(0, 100_000))},
    "checkpoint": {"every": _pos(10.0), "seconds": _nonneg(5.0)},
}


def _leaves(schema: dict, path: tuple = ()):
    for key, value in schema.items():
        if isinstance(value, Key):
            yield path + (key,), value
        else:
            yield from _leaves(value, path + (key,))


def _defaults(schema: dict) -> dict:
    return {k: (copy.deepcopy(v.default) if isinstance(v, Key) else _defaults(v)) for k, v in schema.items()}


#: the defaults of every key, as a nested config (derived from :data:`SCHEMA`)
DEFAULTS: dict[str, Any] = _defaults(SCHEMA)
KEYS: dict[tuple, Key] = dict(_leaves(SCHEMA))
#: component choices: a built-in name or "module:Name" (resolved by mwmr_torch.core.registry at build)
COMPONENTS = {p for p, k in KEYS.items() if k.kind == "component"}
#: keys whose value is a free mapping: a component's keyword arguments, checked by the component
FREE_MAPS = {p for p, k in KEYS.items() if k.kind == "params"}
#: the framework's per-member keys (the learner's initial state and weights, the discount)
PER_MEMBER = [p for p, k in KEYS.items() if k.per_member]
#: the components' sections: besides the framework's keys, any key (the component's parameters,
#: checked against the component when the problem is built)
OPEN = {p[:-1] for p in COMPONENTS}


def param(kind: str = "numbers", *choices, bound: str | None = None, range: tuple | None = None) -> Key:
    """One entry of a component's ``schema``: how a parameter's value is checked (its default is
    the component's own, from its signature).

    Args:
        kind: as :attr:`Key.kind` (``numbers``, ``scalar``, ``choice``, ``integer``, ``bool``, …).
        *choices: the admissible values of a ``choice``.
        bound: ``positive``, ``non_negative`` or ``fraction`` (in [0, 1)).
        range: ``(lo, hi)`` of an ``integer``.

    Example:
        ``schema = {"eta_c": param(bound="non_negative"), "mode": param("choice", "a", "b")}``
    """
    return Key(None, kind, choices, bound, range)


def parameter(cfg: dict, section: str, name: str, default=None):
    """A component parameter as the config sets it (in the section or its ``params``), else
    ``default`` (e.g. ``parameter(cfg, "probing", "until", math.inf)``).

    Args:
        cfg: a resolved config.
        section: the component's section, dotted (``probing``, ``task.reference``).
        name: the parameter.
        default: the value when the config sets none.
    """
    node = cfg
    for part in section.split("."):
        node = node[part]
    value = node.get(name, node.get("params", {}).get(name))
    return default if value is None else value


def check_param(value, key: Key, name: str) -> None:
    """A component parameter's value against its ``schema`` entry.

    Args:
        value: the config's value (None passes: the component's default).
        key: the entry (:func:`param`).
        name: the config key, for the message.

    Raises:
        ConfigError: the value does not pass.
    """
    _check(value, key, tuple(name.split(".")))


def dotted(path) -> str:
    """``("a", "b") -> "a.b"``.

    Args:
        path: tuple of keys.
    """
    return ".".join(path)


def _merge(defaults: dict, user: dict, path: tuple) -> dict:
    if not isinstance(user, dict):
        raise ConfigError(dotted(path), f"must be a mapping, got {type(user).__name__}")
    out = copy.deepcopy(defaults)
    for key, value in user.items():
        if key not in defaults and path in OPEN:
            out[key] = copy.deepcopy(value)  # a component parameter: the component checks it
            continue
        if key not in defaults:
            close = difflib.get_close_matches(str(key), list(defaults), n=1)
            hint = f" (did you mean '{dotted(path + (close[0],))}'?)" if close else ""
            raise ConfigError(dotted(path + (str(key),)), f"unknown key{hint}")
        if isinstance(defaults[key], dict) and path + (key,) not in FREE_MAPS:
            out[key] = _merge(defaults[key], value if value is not None else {}, path + (key,))
        elif path + (key,) in FREE_MAPS:
            if value is not None and not isinstance(value, dict):
                raise ConfigError(dotted(path + (key,)), "must be a mapping")
            out[key] = dict(value or {})
        else:
            out[key] = value
    return out


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_numbers(value, path) -> None:
    """Scalars, lists and nested lists of numbers are accepted; nothing else."""
    if value is None:
        return
    if isinstance(value, (list, tuple)):
        for v in value:
            _check_numbers(v, path)
        return
    if not _is_number(value):
        raise ConfigError(dotted(path), f"expected a number or a list of numbers, got {value!r}")


def _validate(cfg: dict) -> None:
    for p, key in KEYS.items():
        node = cfg
        for part in p:
            node = node[part]
        _check(node, key, p)


def _check(value, key: Key, p: tuple) -> None:
    """One value against its :class:`Key`."""
    name, kind = dotted(p), key.kind
    if value is None:
        if key.default is not None:
            raise ConfigError(name, "must be set (null is not allowed here)")
        return
    if kind == "device":
        check_device(value)
    elif kind == "component":
        if not isinstance(value, str) or not value:
            raise ConfigError(name, f"must be a built-in name or 'module:Name', got {value!r}")
    elif kind == "folders":
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            raise ConfigError(name, f"must be a list of folders, got {value!r}")
    elif kind == "controllers":
        _check_controllers(value)
    elif kind == "scales":
        if not isinstance(value, list) or not value or not all(_is_number(v) and v > 0 for v in value):
            raise ConfigError(name, f"must be a non-empty list of positive numbers, got {value!r}")
    elif kind == "choice":
        if value not in key.choices:
            raise ConfigError(name, f"must be one of {', '.join(key.choices)}; got {value!r}")
    elif kind == "name":
        if not isinstance(value, str) or not value or any(c in value for c in "/\\\0") or value.startswith("."):
            raise ConfigError(name, f"must be a non-empty file-name-safe string, got {value!r}")
    elif kind == "seed":
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(name, f"must be an integer, got {value!r}")
    elif kind == "integer":
        lo, hi = key.range
        if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
            raise ConfigError(name, f"must be an integer from {lo} to {hi}, got {value!r}")
    elif kind == "compile":
        if not (isinstance(value, bool) or value in ("auto", "cached")):
            raise ConfigError(name, f"must be true, false, auto or cached, got {value!r}")
    elif kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(name, f"must be true or false, got {value!r}")
    elif kind == "weights":
        if isinstance(value, dict):
            if set(value) == {"fit"}:
                if not isinstance(value["fit"], str):
                    raise ConfigError(name + ".fit", f"must be lqr or 'module:Name', got {value['fit']!r}")
            elif set(value) != {"P"}:
                raise ConfigError(name, f"a mapping must be {{P: matrix}} (V₀ = eᵀPe) or {{fit: lqr | module:Name}}, "
                                        f"got keys {sorted(value)}")
            else:
                _check_numbers(value["P"], p + ("P",))
        elif value != "lqr":
            _check_numbers(value, p)
    elif kind == "numbers_or_mapping":  # a mapping is checked by the component that takes it
        if not isinstance(value, dict):
            _check_numbers(value, p)
    elif kind == "params":
        for k in value:
            if not isinstance(k, str) or not k.isidentifier():
                raise ConfigError(dotted(p + (str(k),)), "must be a keyword-argument name")
    else:
        _check_numbers(value, p)
    if kind == "scalar" and not _is_number(value):
        raise ConfigError(name, f"must be a single number, got {value!r}")
    if key.bound is not None:
        if not _is_number(value):
            raise ConfigError(name, f"must be a single number, got {value!r}")
        if math.isnan(value):
            raise ConfigError(name, "must not be NaN")
        if key.bound == "positive" and not value > 0:
            raise ConfigError(name, f"must be positive, got {value}")
        if key.bound == "non_negative" and not value >= 0:
            raise ConfigError(name, f"must be non-negative, got {value}")
        if key.bound == "fraction" and not 0 <= value < 1:
            raise ConfigError(name, f"must be in [0, 1), got {value}")


def _check_controllers(value) -> None:
    if not isinstance(value, list):
        raise ConfigError("compare.controllers", f"must be a list of controllers, got {value!r}")
    for i, entry in enumerate(value):
        key = f"compare.controllers[{i}]"
        if isinstance(entry, dict):
            unknown = set(entry) - {"kind", "params", "label"}
            if unknown or not isinstance(entry.get("kind"), str) or not isinstance(entry.get("params", {}), dict):
                raise ConfigError(key, "must be a name, 'module:Name' or {kind, params, label}")
        elif not isinstance(entry, str) or not entry:
            raise ConfigError(key, f"must be a name, 'module:Name' or {{kind, params, label}}, got {entry!r}")


def check_device(value) -> None:
    """A device torch has here: ``cpu``, ``cuda``, ``cuda:N``, ``mps``.

    Args:
        value: the config's ``device``.

    Raises:
        ConfigError: not a device name, or one this torch build or machine lacks.
    """
    import torch

    if not isinstance(value, str):
        raise ConfigError("device", f"must be a device name such as cpu, cuda or cuda:0; got {value!r}")
    try:
        dev = torch.device(value)
    except (RuntimeError, ValueError):
        raise ConfigError("device", f"{value!r} is not a device name (cpu, cuda, cuda:N, mps)") from None
    if dev.type == "cpu":
        return
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError("device", f"{value!r}: this torch has no CUDA device here (torch {torch.__version__})")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ConfigError("device", f"{value!r}: only {torch.cuda.device_count()} CUDA device(s) here")
        return
    if dev.type == "mps" and getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
        return
    raise ConfigError("device", f"{value!r}: torch has no such device here")


def _check_whole(cfg: dict) -> None:
    if not math.isfinite(cfg["duration"]):
        raise ConfigError("duration", "must be finite")


def resolve(user: dict | None) -> dict:
    """Merge a user config onto :data:`DEFAULTS` and validate it.

    Args:
        user: the user's nested dict (may be partial).

    Returns:
        The full, validated config.
    """
    cfg = _merge(DEFAULTS, user or {}, ())
    _validate(cfg)
    _check_whole(cfg)
    return cfg


def apply_overrides(user: dict, overrides: list[str]) -> dict:
    """Apply ``key.path=value`` overrides (values parsed as YAML) to a user config.

    Args:
        user: nested dict, not modified.
        overrides: strings such as ``plant.slip=-0.1``.
    """
    out = copy.deepcopy(user)
    for item in overrides:
        if "=" not in item:
            raise ConfigError("", f"--set expects key.path=value, got {item!r}")
        key, raw = item.split("=", 1)
        try:
            value = parse_yaml(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(key, f"cannot parse value {raw!r}: {exc}") from None
        parts = key.strip().split(".")
        node, defaults = out, DEFAULTS
        for i, part in enumerate(parts[:-1]):
            if defaults is not None and (tuple(parts[:i]) in FREE_MAPS or (tuple(parts[:i]) in OPEN and part not in defaults)):
                defaults = None  # inside a component's own parameter: the component checks it
            elif defaults is not None:
                if not isinstance(defaults, dict) or part not in defaults or not isinstance(defaults[part], dict):
                    close = difflib.get_close_matches(part, list(defaults) if isinstance(defaults, dict) else [], n=1)
                    hint = f" (did you mean '{close[0]}'?)" if close else ""
                    raise ConfigError(".".join(parts[: i + 1]), f"unknown key{hint}")
                defaults = defaults[part]
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        node[parts[-1]] = value
    return out


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-6`` (no dot) as a float, as users expect."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def override_text(value) -> str:
    """``value`` as the right-hand side of a ``--set key=value`` override (JSON, which YAML
    reads back as the same value: lists, numbers, strings, null).

    Args:
        value: a plain config value.
    """
    return json.dumps(value)


def parse_yaml(text: str):
    """Parse YAML text with :class:`_Loader`.

    Args:
        text: YAML source.
    """
    return yaml.load(text, Loader=_Loader)


@functools.lru_cache(maxsize=16)
def _parsed(text: str):
    """:func:`parse_yaml` of a file's text, once per text (a sweep loads its base once per member)."""
    return parse_yaml(text)


def load(path: str | Path, overrides: list[str] | None = None) -> dict:
    """Read a YAML config file, apply overrides and validate.

    Args:
        path: the YAML file.
        overrides: ``key.path=value`` strings.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError("", f"config file not found: {path}")
    try:
        user = copy.deepcopy(_parsed(path.read_text())) or {}
    except yaml.YAMLError as exc:
        raise ConfigError("", f"{path} is not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(user, dict):
        raise ConfigError("", f"{path} must hold a mapping of config keys")
    cfg = resolve(apply_overrides(user, overrides or []))
    # plugins beside the config file import with nothing installed; absolute, so a run folder's
    # config.yaml finds them again from any working directory
    folder = path.resolve().parent
    cfg["plugin_path"] = [str((folder / p).resolve()) for p in cfg["plugin_path"]] + [str(folder)]
    cfg["plugin_path"] = list(dict.fromkeys(cfg["plugin_path"]))
    return cfg


#: libyaml's emitter where PyYAML has it: the same text as the pure-Python one (every shipped
#: config dumps byte for byte alike), ~5× faster — a sweep writes each member's config twice
_Dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def dump(cfg: dict) -> str:
    """The config as YAML text (infinite values written as .inf).

    Args:
        cfg: a config dict.
    """
    return yaml.dump(cfg, Dumper=_Dumper, sort_keys=False, default_flow_style=None)
