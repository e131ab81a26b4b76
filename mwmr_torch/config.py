"""YAML run configurations: defaults, loading, ``--set`` overrides and validation.

A config is a nested dict. :data:`DEFAULTS` lists every key with its default; a user file
overrides any subset. Unknown keys, wrong types and impossible values raise
:class:`ConfigError`, whose message names the key (and suggests a close one for typos).
Checks that need the problem's sizes (Q's shape, W0's length, …) happen in
:mod:`mwmr_torch.build`, also before anything runs.
"""
from __future__ import annotations

import copy
import difflib
import math
import re
from pathlib import Path
from typing import Any

import yaml

INF = math.inf

DEFAULTS: dict[str, Any] = {
    "name": "run",
    "seed": 0,
    "duration": 10.0,
    # where the tensors live and in which precision (float64 is the default for simulation)
    "device": "cpu",
    "dtype": "float64",
    # folders searched first for "module:Name" components; load() puts the config file's folder here
    "plugin_path": [],
    "plant": {"kind": "mecanum3", "slip": 0.0, "params": {}, "A": None, "B": None, "x0": None},
    "task": {
        "kind": "tracking",
        "reference": {"kind": "harmonic", "params": {}, "amplitude": [0.5, 1.0, 1.0], "omega": [2.0, 1.0, 0.5],
                      "phase": [0.0, 0.0, 0.0]},
    },
    "cost": {"Q": 1.0, "R": 1.0, "discount": 0.0, "lambda_m": {"kind": "none", "k": 0.0}},
    "basis": {"kind": "paper51", "params": {}, "degrees": [2], "coords": None, "coefficient": 1.0,
              "exponents": None, "coefficients": None, "widths": [32], "size": 16, "activation": "tanh",
              # hidden layers trained on δ² (slow time scale); lr: 0 keeps them fixed
              "train": {"lr": 0.0, "every": 1.0, "optimizer": "adam", "steps": 1}},
    "critic": {"law": "normalized_ls", "params": {}, "W0": 0.0, "Gamma0": 1.0, "eta_c": 1.0, "beta": 0.001, "nu": 1.0,
               # Bellman-error extrapolation [24]; points: 0 is off
               "extrapolation": {"points": 0, "sampler": "box", "box": 1.0, "eta_c2": 1.0, "resample": False}},
    "actor": {"law": "modified", "params": {}, "W0": 0.0, "eta_a1": 1.0, "eta_a2": 0.0, "eta_a": 0.0},
    "probing": {"kind": "paper", "params": {}, "scale": 1.0, "until": INF, "channels": "same", "shift": 5.0,
                "amplitudes": None, "frequencies": None, "phases": None, "decay": 0.0},
    "solver": {"method": "dopri5", "dt": None, "rtol": 1e-6, "atol": 1e-8, "max_step": INF,
               "min_step": 1e-10, "blowup": 1e6, "compile": False,
               "step_size": "per_member"},
    # the controllers compare runs beside the learner (built-in names, module:Name, or
    # {kind, params, label}) and the gain multipliers each is tuned over
    "compare": {"controllers": ["robust_nn_pd", "backstepping", "pd", "lqr"],
                "scales": [0.25, 0.5, 1.0, 2.0, 4.0, 8.0]},
    "logging": {"every": 0.1},
    "checkpoint": {"every": 10.0},
}

# component choices: a built-in name or "module:Name" (resolved by mwmr_torch.registry at build)
COMPONENTS = {("plant", "kind"), ("task", "reference", "kind"), ("basis", "kind"), ("critic", "law"),
              ("actor", "law"), ("probing", "kind")}

# keys whose value is a free mapping: a component's keyword arguments, checked by the component
FREE_MAPS = {path[:-1] + ("params",) for path in COMPONENTS}

CHOICES = {
    ("dtype",): ("float64", "float32"),
    ("task", "kind"): ("tracking", "regulation"),
    ("cost", "lambda_m", "kind"): ("none", "quadratic"),
    ("basis", "activation"): ("tanh", "softplus", "silu", "sigmoid"),
    ("basis", "train", "optimizer"): ("adam", "sgd"),
    ("critic", "extrapolation", "sampler"): ("box", "reference"),
    ("probing", "channels"): ("same", "shifted"),
    ("solver", "method"): ("euler", "rk4", "dopri5"),
    ("solver", "step_size"): ("per_member", "shared"),
}

NON_NEGATIVE = {
    ("cost", "discount"), ("cost", "lambda_m", "k"), ("critic", "eta_c"), ("critic", "beta"), ("critic", "nu"),
    ("critic", "extrapolation", "eta_c2"), ("basis", "train", "lr"),
    ("actor", "eta_a1"), ("actor", "eta_a2"), ("actor", "eta_a"), ("probing", "scale"), ("probing", "until"),
    ("probing", "decay"), ("probing", "shift"),
}
POSITIVE = {
    ("duration",), ("solver", "dt"), ("solver", "rtol"), ("solver", "atol"), ("solver", "max_step"),
    ("solver", "min_step"), ("solver", "blowup"), ("logging", "every"), ("checkpoint", "every"),
    ("basis", "train", "every"),
}


# integer keys and their admissible ranges (points: 0 is off)
INTEGERS = {("basis", "train", "steps"): (1, 1000), ("critic", "extrapolation", "points"): (0, 100_000)}

SCALARS = {("plant", "slip"), ("basis", "coefficient"), ("cost", "lambda_m", "k")}


class ConfigError(ValueError):
    """An invalid configuration; the message names the offending key.

    Args:
        key: dotted key path, e.g. ``critic.eta_c`` (empty for the whole file).
        message: what is wrong.
    """

    def __init__(self, key: str, message: str):
        self.key = key
        super().__init__(f"config key '{key}': {message}" if key else message)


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


def _validate(cfg: dict, defaults: dict, path: tuple = ()) -> None:
    for key, default in defaults.items():
        p = path + (key,)
        value = cfg[key]
        if value is None and default is not None:
            raise ConfigError(dotted(p), "must be set (null is not allowed here)")
        if isinstance(default, dict) and p not in FREE_MAPS:
            _validate(value, default, p)
            continue
        if p == ("device",):
            check_device(value)
        elif p in COMPONENTS:
            if not isinstance(value, str) or not value:
                raise ConfigError(dotted(p), f"must be a built-in name or 'module:Name', got {value!r}")
        elif p == ("compare", "controllers"):
            _check_controllers(value)
        elif p == ("compare", "scales"):
            if not isinstance(value, list) or not value or not all(_is_number(v) and v > 0 for v in value):
                raise ConfigError("compare.scales", f"must be a non-empty list of positive numbers, got {value!r}")
        elif p == ("plugin_path",):
            if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
                raise ConfigError("plugin_path", f"must be a list of folders, got {value!r}")
        elif p in CHOICES:
            if value not in CHOICES[p]:
                raise ConfigError(dotted(p), f"must be one of {', '.join(CHOICES[p])}; got {value!r}")
        elif p == ("name",):
            if not isinstance(value, str) or not value or any(c in value for c in "/\\\0") or value.startswith("."):
                raise ConfigError("name", f"must be a non-empty file-name-safe string, got {value!r}")
        elif p == ("seed",):
            if not isinstance(value, int) or isinstance(value, bool):
                raise ConfigError("seed", f"must be an integer, got {value!r}")
        elif p in INTEGERS:
            lo, hi = INTEGERS[p]
            if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
                raise ConfigError(dotted(p), f"must be an integer from {lo} to {hi}, got {value!r}")
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise ConfigError(dotted(p), f"must be true or false, got {value!r}")
        elif p in FREE_MAPS:
            for k in value:
                if not isinstance(k, str) or not k.isidentifier():
                    raise ConfigError(dotted(p + (str(k),)), "must be a keyword-argument name")
        else:
            _check_numbers(value, p)
        if p in SCALARS and not _is_number(value):
            raise ConfigError(dotted(p), f"must be a single number, got {value!r}")
        if p in NON_NEGATIVE | POSITIVE and value is not None:
            if not _is_number(value):
                raise ConfigError(dotted(p), f"must be a single number, got {value!r}")
            if p in POSITIVE and not value > 0:
                raise ConfigError(dotted(p), f"must be positive, got {value}")
            if p in NON_NEGATIVE and not value >= 0:
                raise ConfigError(dotted(p), f"must be non-negative, got {value}")
            if math.isnan(value):
                raise ConfigError(dotted(p), "must not be NaN")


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
    if not cfg["critic"]["beta"] < 1:
        raise ConfigError("critic.beta", f"the forgetting factor must be in [0, 1), got {cfg['critic']['beta']}")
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
    _validate(cfg, DEFAULTS)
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


def parse_yaml(text: str):
    """Parse YAML text with :class:`_Loader`.

    Args:
        text: YAML source.
    """
    return yaml.load(text, Loader=_Loader)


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
        user = parse_yaml(path.read_text()) or {}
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


def dump(cfg: dict) -> str:
    """The config as YAML text (infinite values written as .inf).

    Args:
        cfg: a config dict.
    """
    return yaml.safe_dump(cfg, sort_keys=False, default_flow_style=None)
