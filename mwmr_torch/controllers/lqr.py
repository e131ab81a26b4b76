"""The linear-quadratic pieces below the controllers: the continuous algebraic Riccati
equation, any task's error system linearized about e = 0 (autograd), and the Mecanum error
system linearized about e = 0 in closed form."""
from __future__ import annotations

import numpy as np


def care(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, discount: float = 0.0) -> np.ndarray:
    """Stabilizing solution P of AᵀP + PA − PBR⁻¹BᵀP + Q = 0 (Hamiltonian eigenvectors); with a
    discount γ, of the discounted problem ∫e^{−γt}(xᵀQx + uᵀRu)dt: the CARE of (A − γI/2, B).

    Args:
        A: ``(n, n)``.
        B: ``(n, m)``.
        Q: ``(n, n)`` symmetric positive semi-definite.
        R: ``(m, m)`` symmetric positive definite.
        discount: γ ≥ 0.
    """
    n = A.shape[0]
    A = A - discount / 2 * np.eye(n) if discount else A
    H = np.block([[A, -B @ np.linalg.solve(R, B.T)], [-Q, -A.T]])
    w, V = np.linalg.eig(H)
    stable = V[:, w.real < 0]
    if stable.shape[1] != n:
        raise ValueError("the Hamiltonian has eigenvalues on the imaginary axis: no stabilizing solution")
    P = np.real(stable[n:] @ np.linalg.inv(stable[:n]))
    return (P + P.T) / 2


def linearization(task):
    """(A, B) of a task's error dynamics linearized at e = 0, u = 0 (and x_r = x_r(0)) by
    autograd: A = ∂F_e/∂e, B = G_e, from the task's nominal model (any plant, built-in or plugin).

    Args:
        task: a built :class:`~mwmr_torch.tasks.RegulationTask` or ``TrackingTask``.

    Returns:
        ``(A (n_e, n_e), B (n_e, m))`` float64 tensors.
    """
    import torch

    ne = task.error_dim
    xr = (task.reference.initial_state().to(torch.float64).reshape(1, -1) if task.reference_dim
          else torch.zeros(1, 0, dtype=torch.float64))

    def drift(e):
        return task.model(torch.cat((e.reshape(1, -1), xr), -1))[0][0, :ne]

    e0 = torch.zeros(ne, dtype=torch.float64)
    with torch.enable_grad():
        A = torch.autograd.functional.jacobian(drift, e0)
    with torch.no_grad():
        B = task.model(torch.cat((e0.reshape(1, -1), xr), -1))[1][0, :ne]
    return A.detach(), B.detach()


def linearized_error_system(plant) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the Mecanum tracking error dynamics about e = 0
    (:meth:`~mwmr_torch.plants.Mecanum3.error_linearization`).

    Args:
        plant: a :class:`~mwmr_torch.plants.Mecanum3`.
    """
    return plant.error_linearization(True)
