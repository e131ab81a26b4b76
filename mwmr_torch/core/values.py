"""Config values as tensors: vectors, matrices and definiteness checks, with messages that
name the config key."""
from __future__ import annotations

import torch

from .config import ConfigError
from .config import _is_number as is_number  # noqa: F401 - one definition, re-exported for the builders

DTYPE = torch.float64

#: the most terms (features, centres, offsets) a built-in basis may have
MAX_WIDTH = 4096


def is_count(v) -> bool:
    """A whole number in [1, :data:`MAX_WIDTH`].

    Args:
        v: a config value.
    """
    return is_number(v) and float(v).is_integer() and 1 <= v <= MAX_WIDTH


def integers(value, lo: int, hi: int, key: str, message: str) -> list[int]:
    """One integer or a non-empty list of them, each in [lo, hi], as ints.

    Args:
        value: the config value.
        lo: least allowed.
        hi: greatest allowed.
        key: the config key, for the error.
        message: the error's text.

    Raises:
        ConfigError: anything else.
    """
    values = list(value) if isinstance(value, (list, tuple)) else [value]
    if not values or not all(is_number(v) and float(v).is_integer() and lo <= v <= hi for v in values):
        raise ConfigError(key, message)
    return [int(v) for v in values]


def vector(value, n: int, key: str) -> torch.Tensor:
    """A scalar (repeated) or a list of length n as an ``(n,)`` tensor.

    Args:
        value: number or list.
        n: required length.
        key: config key for messages.
    """
    try:
        t = torch.as_tensor(value, dtype=DTYPE)
    except (ValueError, TypeError, RuntimeError):
        raise ConfigError(key, f"needs a number or a list of {n} numbers") from None
    if t.ndim == 0:
        return t.expand(n).clone()
    if t.shape != (n,):
        raise ConfigError(key, f"needs a number or a list of {n} numbers, got shape {list(t.shape)}")
    return t


def matrix(value, n: int, key: str) -> torch.Tensor:
    """A scalar (times I), a list (diagonal) or an n×n matrix as ``(n, n)``.

    Args:
        value: number, list or nested list.
        n: size.
        key: config key for messages.
    """
    try:
        t = torch.as_tensor(value, dtype=DTYPE)
    except (ValueError, TypeError, RuntimeError):
        raise ConfigError(key, "must be a number, a list or a matrix (list of equal-length rows)") from None
    if t.ndim == 0:
        return t * torch.eye(n, dtype=DTYPE)
    if t.ndim == 1 and t.shape[0] == n:
        return torch.diag(t)
    if t.shape == (n, n):
        return t
    raise ConfigError(key, f"needs a number, a list of {n} or a {n}×{n} matrix; got shape {list(t.shape)}")


def check_psd(M: torch.Tensor, key: str, strict: bool) -> None:
    """Symmetric and positive (semi-)definite, or a ConfigError naming ``key``.

    Args:
        M: ``(n, n)``.
        key: config key for messages.
        strict: positive definite (True) or semi-definite (False).
    """
    if not torch.allclose(M, M.T, rtol=1e-10, atol=1e-12):
        raise ConfigError(key, "must be symmetric")
    low = float(torch.linalg.eigvalsh(M).min())
    if strict and not low > 0:
        raise ConfigError(key, f"must be positive definite (smallest eigenvalue {low:.3g})")
    if not strict and low < -1e-12 * max(1.0, float(M.abs().max())):
        raise ConfigError(key, f"must be positive semi-definite (smallest eigenvalue {low:.3g})")
