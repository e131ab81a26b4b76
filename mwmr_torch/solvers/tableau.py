"""Butcher tableaux of the explicit Runge–Kutta methods, as tensors for the compiled loop
(:mod:`~mwmr_torch.solvers.compiled`), which evaluates one stage per iteration."""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Tableau:
    """An explicit Runge–Kutta method: stage i evaluates f(t + c_i h, y + h Σ_j a_ij k_j).

    Attributes:
        name: the method's name (part of the compiled loop's cache key).
        a: the stage coefficients, one tuple per stage (``a[0] == ()``).
        b: the solution weights.
        c: the stage times.
        e: the error weights (b − b̂ of the embedded pair), or None for a fixed-step method.
        fsal: whether the last stage is f at the step's end (first same as last), so that
            it becomes the next step's first stage when the step is accepted.
        dense: the dense-output matrix (one row of interpolant coefficients per stage,
            :mod:`~mwmr_torch.solvers.dense`), or None where the method has none.
    """

    name: str
    a: tuple
    b: tuple
    c: tuple
    e: tuple | None = None
    fsal: bool = False
    dense: tuple | None = None

    @property
    def stages(self) -> int:
        """The number of stages (no arguments)."""
        return len(self.c)

    def tensors(self, dtype: torch.dtype, device=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(A (S, S), b (S,), c (S,), e (S,))``, zeros where the tableau has none.

        Args:
            dtype: floating dtype.
            device: device.
        """
        S = self.stages
        A = torch.zeros(S, S, dtype=torch.float64)
        for i, row in enumerate(self.a):
            A[i, :len(row)] = torch.tensor(row, dtype=torch.float64) if row else 0
        e = self.e if self.e is not None else (0.0,) * S
        return tuple(x.to(dtype=dtype, device=device) for x in
                     (A, torch.tensor(self.b, dtype=torch.float64), torch.tensor(self.c, dtype=torch.float64),
                      torch.tensor(e, dtype=torch.float64)))


EULER = Tableau("euler", a=((),), b=(1.0,), c=(0.0,))
RK4_TABLEAU = Tableau("rk4", a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)), b=(1 / 6, 1 / 3, 1 / 3, 1 / 6), c=(0.0, 0.5, 0.5, 1.0))
