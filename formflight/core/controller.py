"""Local trajectory-tracking controller (paper Section 4.3, eq. (18)).

``Abar_i = [[A_i^o, 0], [G_02 C_i, G_i1]]``, ``Bbar_i = [[B_i^o], [0]]`` (n = 6 + 3(phi+1)),
``Lambda_i`` solves ``Lambda Abar + Abar^T Lambda - Lambda Bbar Bbar^T Lambda + I = 0``,
``K_i = -kappa_i Bbar_i^T Lambda_i = [K_i1, K_i2]`` and ``u_i = K_i1 x_i + K_i2 z_i``.
The augmented state is ``(p, v, z)`` with ``z`` axis by axis.
"""

from __future__ import annotations

import numpy as np

from .care import CareSolver, check_solution, solve_care_hamiltonian, solve_care_scipy
from .internal_model import internal_model_matrix
from .plant import state_matrices


def augmented_system(
    alpha: np.ndarray, E_nom: np.ndarray, Gamma_nom: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(Abar_i, Bbar_i)``: shapes (..., n, n) and (..., n, 3), n = 6 + 3(phi+1)."""
    g = internal_model_matrix(alpha)
    m = g.shape[-1]
    batch = np.broadcast_shapes(alpha.shape[:-1], E_nom.shape[:-2], Gamma_nom.shape[:-2])
    n = 6 + 3 * m
    A_o, B_o = state_matrices(
        np.broadcast_to(E_nom, (*batch, 3, 3)), np.broadcast_to(Gamma_nom, (*batch, 3, 3))
    )
    Abar = np.zeros((*batch, n, n))
    Abar[..., :6, :6] = A_o
    for a in range(3):
        rows = slice(6 + a * m, 6 + (a + 1) * m)
        Abar[..., rows, rows] = g
        Abar[..., 6 + a * m + m - 1, a] = 1.0  # G_02 C_i: ehat's p_a drives z_a's last entry
    Bbar = np.zeros((*batch, n, 3))
    Bbar[..., :6, :] = B_o
    return Abar, Bbar


def controller_riccati(
    alpha: np.ndarray,
    E_nom: np.ndarray,
    Gamma_nom: np.ndarray,
    solve: CareSolver = solve_care_scipy,
) -> tuple[np.ndarray, np.ndarray]:
    """``(Lambda_i, Bbar_i)`` from the full n x n Riccati equation of eq. (18)."""
    Abar, Bbar = augmented_system(alpha, E_nom, Gamma_nom)
    n = Abar.shape[-1]
    Q, R = np.eye(n), np.eye(3)
    Lam = solve(Abar, Bbar, Q, R)
    check_solution(Abar, Bbar, Q, R, Lam, "controller")
    return Lam, Bbar


def feedback_gain(Lam: np.ndarray, Bbar: np.ndarray, kappa: np.ndarray | float) -> np.ndarray:
    """``K_i = -kappa_i Bbar_i^T Lambda_i``, (..., 3, n)."""
    k = np.asarray(kappa, dtype=float)[..., None, None]
    return -k * (np.swapaxes(Bbar, -1, -2) @ Lam)


def axis_system(
    alpha: np.ndarray, e: np.ndarray, gamma: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One axis of ``(Abar, Bbar)`` when ``E^o = e I3`` and ``Gamma^o = gamma I3``.

    In the axis-by-axis ordering ``(p_a, v_a, z_a)`` the augmented system is
    ``kron(I3, (a, b))``: shapes (..., 2+m, 2+m) and (..., 2+m, 1), m = phi + 1.
    """
    g = internal_model_matrix(alpha)
    m = g.shape[-1]
    batch = np.broadcast_shapes(alpha.shape[:-1], np.shape(e), np.shape(gamma))
    a = np.zeros((*batch, 2 + m, 2 + m))
    a[..., 0, 1] = 1.0
    a[..., 1, 1] = e
    a[..., 2:, 2:] = g
    a[..., 1 + m, 0] = 1.0
    b = np.zeros((*batch, 2 + m, 1))
    b[..., 1, 0] = gamma
    return a, b


def structured_gain(
    alpha: np.ndarray,
    e: np.ndarray,
    gamma: np.ndarray,
    kappa: np.ndarray | float,
    solve: CareSolver = solve_care_hamiltonian,
) -> np.ndarray:
    """Exact ``K_i`` (..., 3, n) from three identical (2+m) x (2+m) Riccati equations.

    Valid when ``E_i^o = e_i I3`` and ``Gamma_i^o = gamma_i I3``: the full equation is then a
    permutation of ``kron(I3, .)`` of the axis equation, and its unique stabilising solution
    inherits that structure.
    """
    a, b = axis_system(alpha, e, gamma)
    n_ax = a.shape[-1]
    Q, R = np.eye(n_ax), np.eye(1)
    lam = solve(a, b, Q, R)
    check_solution(a, b, Q, R, lam, "controller")
    return expand_axis_gain(axis_gain(lam, b, kappa))


def axis_gain(lam: np.ndarray, b: np.ndarray, kappa: np.ndarray | float) -> np.ndarray:
    """``k = -kappa b^T lam`` of one axis, (..., 2+m)."""
    return -np.asarray(kappa, dtype=float)[..., None] * (b[..., :, 0, None] * lam).sum(axis=-2)


def expand_axis_gain(k_ax: np.ndarray) -> np.ndarray:
    """Scatter a per-axis gain ``(..., 2+m)`` into the full ``K`` (..., 3, 6 + 3m)."""
    m = k_ax.shape[-1] - 2
    K = np.zeros((*k_ax.shape[:-1], 3, 6 + 3 * m))
    for a in range(3):
        K[..., a, a] = k_ax[..., 0]
        K[..., a, 3 + a] = k_ax[..., 1]
        K[..., a, 6 + a * m : 6 + (a + 1) * m] = k_ax[..., 2:]
    return K


def control(K: np.ndarray, p: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``u_i = K_i1 x_i + K_i2 z_i``; ``p, v`` (..., 3), ``z`` (..., 3, phi+1) -> (..., 3)."""
    xz = np.concatenate([p, v, z.reshape(*z.shape[:-2], -1)], axis=-1)
    return np.einsum("...ij,...j->...i", K, xz)


def closed_loop_matrix(
    K: np.ndarray, alpha: np.ndarray, E: np.ndarray, Gamma: np.ndarray
) -> np.ndarray:
    """Regulator closed loop ``[[A + B K1, B K2], [G_02 C, G_i1]]`` with the TRUE ``E, Gamma``,
    (..., n, n): ``Abar + Bbar K`` formed as ``Abar`` with ``Gamma K`` added to its velocity
    rows, the only rows ``Bbar`` reaches (a sixth of the products)."""
    Abar, _ = augmented_system(alpha, E, Gamma)
    GK = np.asarray(Gamma, dtype=float) @ K
    n = Abar.shape[-1]
    batch = np.broadcast_shapes(Abar.shape[:-2], GK.shape[:-2])
    if Abar.shape[:-2] != batch:
        Abar = np.broadcast_to(Abar, (*batch, n, n)).copy()
    Abar[..., 3:6, :] += GK
    return Abar


def internal_model_effect(K: np.ndarray, z: np.ndarray, z_before: np.ndarray) -> np.ndarray:
    """(..., 3) m/s^2: how much moving the internal model from ``z_before`` to ``z``
    (..., 3, phi+1) moves the command ``u = K_1 x + K_2 z`` (``K`` (..., 3, n)): ``K_2 (z -
    z_before)``, the law being linear in ``z``."""
    dz = (z - z_before).reshape(*z.shape[:-2], -1)  # z axis by axis, as in the state
    return np.einsum("...ij,...j->...i", K[..., 6:], dz)
