"""Output-based adaptive distributed observer (paper eqs. (8)-(9)).

Per drone: ``alpha_i`` (phi,) estimates the leader's minimal-polynomial coefficients,
``zeta_i`` (phi, 3) is the observer state with row ``k`` the ``k``-th coefficient block
(``kron(S_i, I3) zeta_i`` in the paper, zeta stored coefficient-major), and
``phat_i = kron(W, I3) zeta_i = zeta_i[0]`` estimates ``p0``. All functions take one drone
or a stack of drones on leading axes.
"""

from __future__ import annotations

import numpy as np

from .care import CareSolver, check_solution, solve_care_scipy
from .leader import companion


def observer_matrix(alpha: np.ndarray) -> np.ndarray:
    """``S_i = companion(alpha_i)``, (..., phi, phi)."""
    return companion(alpha)


def observer_care(alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The observer equation as a standard CARE: ``A = S_i^T, B = W^T = e_1, Q = I, R = 1``."""
    S = observer_matrix(alpha)
    phi = S.shape[-1]
    B = np.zeros((phi, 1))
    B[0, 0] = 1.0
    return np.swapaxes(S, -1, -2), B, np.eye(phi), np.eye(1)


def observer_riccati(alpha: np.ndarray, solve: CareSolver = solve_care_scipy) -> np.ndarray:
    """``Sigma_i > 0`` with ``Sigma S^T + S Sigma - Sigma W^T W Sigma + I = 0``, (..., phi, phi).

    ``solve``: a solver of :mod:`core.care` (scipy per matrix, or the batched Hamiltonian).
    """
    A, B, Q, R = observer_care(alpha)
    X = solve(A, B, Q, R)
    check_solution(A, B, Q, R, X, "observer")
    return X


def observer_gain(Sigma: np.ndarray) -> np.ndarray:
    """``L_i = Sigma_i W^T``, the first column of ``Sigma_i``; (..., phi)."""
    return Sigma[..., :, 0]


def observer_rates(
    alpha: np.ndarray,
    zeta: np.ndarray,
    L: np.ndarray,
    alpha_innovation: np.ndarray,
    phat_innovation: np.ndarray,
    mu_alpha: float | np.ndarray,
    mu_zeta: float | np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``(alpha_i', zeta_i')`` of eqs. (8)-(9).

    ``alpha_innovation = sum_j a_ij (alpha_j - alpha_i) + a_i0 (alpha_0 - alpha_i)`` (..., phi);
    ``phat_innovation`` likewise for ``phat`` (..., 3); ``zeta`` (..., phi, 3).
    """
    mu_a = np.asarray(mu_alpha, dtype=float)[..., None]
    mu_z = np.asarray(mu_zeta, dtype=float)[..., None, None]
    alpha_dot = mu_a * alpha_innovation
    S = observer_matrix(alpha)
    zeta_dot = S @ zeta + mu_z * (L[..., :, None] * phat_innovation[..., None, :])
    return alpha_dot, zeta_dot


def estimate(zeta: np.ndarray) -> np.ndarray:
    """``phat_i = kron(W, I3) zeta_i``, (..., 3)."""
    return zeta[..., 0, :]
