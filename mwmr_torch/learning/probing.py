"""Probing noise added to the learner's input u while it learns (persistence of excitation).

Every signal has a ``scale`` (a float or one value per batch member) and a switch-off time
``until``; ``channels`` says how one scalar signal n(t) enters the m inputs:

* ``"same"``: every input gets n(t). On the Mecanum robot equal torques on the three wheels
  at 120° give a pure rotation, so only θ is excited (one reading of the paper).
* ``"shifted"``: input j gets n(t + j·shift), which excites every direction.
"""
from __future__ import annotations

import abc
import math

import torch
from torch import nn

from ..core.config import param
from ..core.errors import ConfigError
from ..core.registry import PROBING


class ProbingNoise(nn.Module, abc.ABC):
    """Base of probing signals: ``forward(t)`` returns the ``(B or 1, m)`` noise at time t.

    Args:
        input_dim: m, the number of inputs.
        scale: amplitude factor, a float or ``(B,)`` tensor.
        until: switch-off time (s); the noise is zero for t ≥ until.
        channels: ``"same"`` or ``"shifted"``.
        shift: time shift (s) between inputs for ``channels="shifted"``.
    """

    per_member = ("scale",)

    def __init__(self, input_dim: int, scale=1.0, until: float = float("inf"), channels: str = "same", shift: float = 5.0):
        super().__init__()
        if channels not in ("same", "shifted"):
            raise ValueError(f"unknown probing channels {channels!r}")
        self.input_dim = input_dim
        self.until = float(until)
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float64))
        offsets = torch.arange(input_dim, dtype=torch.float64) * (shift if channels == "shifted" else 0.0)
        self.register_buffer("offsets", offsets)

    @abc.abstractmethod
    def signal(self, t: torch.Tensor) -> torch.Tensor:
        """The scalar signal n(t), elementwise.

        Args:
            t: times, ``(m,)``.
        """

    def forward(self, t) -> torch.Tensor:
        """Noise on every input at time t, ``(B or 1, m)``.

        Branch-free in t (a float or a 0-d tensor), so a compiled step traces one graph.

        Args:
            t: time (s).
        """
        t = torch.as_tensor(t, dtype=self.offsets.dtype, device=self.offsets.device)
        n = self.signal(self.offsets + t) * self.envelope(t)
        return self.scale.reshape(-1, 1) * torch.where(t < self.until, n, torch.zeros_like(n))

    def envelope(self, t: torch.Tensor):
        """Amplitude envelope at time t (1 unless a subclass decays).

        Args:
            t: time (s), a 0-d tensor.
        """
        return 1.0


class NoProbing(ProbingNoise):
    """No probing noise.

    Args:
        input_dim: m, the number of inputs.
    """

    def __init__(self, input_dim: int):
        super().__init__(input_dim, scale=0.0, until=0.0)

    def signal(self, t: torch.Tensor) -> torch.Tensor:
        """Zero.

        Args:
            t: times, ``(m,)``.
        """
        return torch.zeros_like(t)


class PaperProbing(ProbingNoise):
    """N(t) of Section IV:

        sin²(t)cos(t) + sin²(2t)cos(0.1t) + sin²(−1.2t)cos(0.5t) + sin⁵(t)
        + sin²(1.2t) + cos(2.4t)sin³(2.4t).

    Args: as :class:`ProbingNoise`.
    """

    def signal(self, t: torch.Tensor) -> torch.Tensor:
        """N(t).

        Args:
            t: times, ``(m,)``.
        """
        s = torch.sin
        return (s(t) ** 2 * torch.cos(t) + s(2 * t) ** 2 * torch.cos(0.1 * t)
                + s(-1.2 * t) ** 2 * torch.cos(0.5 * t) + s(t) ** 5 + s(1.2 * t) ** 2
                + torch.cos(2.4 * t) * s(2.4 * t) ** 3)


class SinesProbing(ProbingNoise):
    """n(t) = e^{−decay·t} Σ_k a_k sin(ω_k t + φ_k).

    Args:
        input_dim: m, the number of inputs.
        amplitudes: ``(K,)`` a_k.
        frequencies: ``(K,)`` ω_k (rad/s).
        phases: ``(K,)`` φ_k (rad), zero by default.
        decay: exponential decay rate (1/s), zero by default.
        **kw: ``scale``, ``until``, ``channels``, ``shift`` as :class:`ProbingNoise`.
    """

    def __init__(self, input_dim: int, amplitudes, frequencies, phases=None, decay: float = 0.0, **kw):
        super().__init__(input_dim, **kw)
        a = torch.as_tensor(amplitudes, dtype=torch.float64)
        w = torch.as_tensor(frequencies, dtype=torch.float64)
        p = torch.zeros_like(w) if phases is None else torch.as_tensor(phases, dtype=torch.float64)
        if not (a.shape == w.shape == p.shape) or a.ndim != 1:
            raise ValueError("amplitudes, frequencies and phases need the same length")
        self.register_buffer("amplitudes", a)
        self.register_buffer("frequencies", w)
        self.register_buffer("phases", p)
        self.decay = float(decay)

    def signal(self, t: torch.Tensor) -> torch.Tensor:
        """n(t).

        Args:
            t: times, ``(m,)``.
        """
        arg = t.unsqueeze(-1) * self.frequencies + self.phases
        return (self.amplitudes * torch.sin(arg)).sum(-1)

    def envelope(self, t: torch.Tensor) -> torch.Tensor:
        """e^{−decay·t}, on the unshifted time.

        Args:
            t: time (s), a 0-d tensor.
        """
        return torch.exp(-self.decay * t)


# ---- registered for configs (the same way a plugin is used) ----

@PROBING.register("none")
def none(input_dim, **ignored) -> NoProbing:
    """No probing noise; the other probing keys are ignored, so that
    ``--set probing.kind=none`` switches any config's probing off.

    Args:
        input_dim: m.
        **ignored: the probing section's other keys.
    """
    return NoProbing(input_dim)


@PROBING.register("paper")
def paper(input_dim, scale=1.0, until=math.inf, channels="same", shift=5.0) -> PaperProbing:
    """The paper's probing signal (Section IV).

    Args:
        input_dim: m.
        scale: amplitude factor ``(B,)``.
        until: switch-off time (s).
        channels: ``same`` or ``shifted``.
        shift: time shift between inputs (s).
    """
    return PaperProbing(input_dim, scale=scale, until=until, channels=channels, shift=shift)


paper.per_member = ("scale",)


@PROBING.register("sines")
def sines(input_dim, amplitudes=None, frequencies=None, phases=None, decay=0.0, scale=1.0, until=math.inf,
          channels="same", shift=5.0) -> SinesProbing:
    """A sum of sines with an exponential envelope.

    Args:
        input_dim: m.
        amplitudes: a_k.
        frequencies: ω_k (rad/s).
        phases: φ_k (rad).
        decay: decay rate (1/s).
        scale: amplitude factor ``(B,)``.
        until: switch-off time (s).
        channels: ``same`` or ``shifted``.
        shift: time shift between inputs (s).
    """
    if amplitudes is None or frequencies is None:
        raise ConfigError("probing.amplitudes" if amplitudes is None else "probing.frequencies",
                          "sines probing needs amplitudes and frequencies")
    try:
        return SinesProbing(input_dim, amplitudes, frequencies, phases, decay, scale=scale, until=until,
                            channels=channels, shift=shift)
    except (ValueError, TypeError, RuntimeError) as exc:
        raise ConfigError("probing.frequencies", str(exc)) from None


sines.per_member = ("scale",)


_COMMON = {"scale": param(bound="non_negative"), "until": param(bound="non_negative"),
           "channels": param("choice", "same", "shifted"), "shift": param(bound="non_negative")}
paper.schema = dict(_COMMON)
sines.schema = {**_COMMON, "amplitudes": param(), "frequencies": param(), "phases": param(),
                "decay": param(bound="non_negative")}
