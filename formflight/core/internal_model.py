"""Asymptotic internal model (paper Section 4.2).

``g_i1 = companion((alpha_i, 0))`` ((phi+1) x (phi+1), characteristic polynomial
``s * minpoly_i(s)``), ``g_02 = e_{phi+1}``; ``z_i`` is stored axis by axis as (3, phi+1)
(``G_i1 = kron(I3, g_i1)``). ``z_i' = G_i1 z_i + G_02 ehat_i``.
"""

from __future__ import annotations

import numpy as np

from .leader import companion


def internal_model_matrix(alpha: np.ndarray) -> np.ndarray:
    """``g_i1(t) = companion((alpha_i, 0))``, (..., phi+1, phi+1)."""
    a = np.asarray(alpha, dtype=float)
    return companion(np.concatenate([a, np.zeros((*a.shape[:-1], 1))], axis=-1))


def internal_model_rate(alpha: np.ndarray, z: np.ndarray, e_hat: np.ndarray) -> np.ndarray:
    """``z_i' = kron(I3, g_i1) z_i + kron(I3, e_{phi+1}) ehat_i``; ``z`` (..., 3, phi+1)."""
    g = internal_model_matrix(alpha)
    z_dot = np.einsum("...kl,...al->...ak", g, z)
    z_dot[..., :, -1] += e_hat
    return z_dot


def slot_start(K: np.ndarray, p_formation: np.ndarray) -> np.ndarray:
    """(..., 3, phi+1): the internal model's initial state that makes the law's first
    command ``K_1 (x - (p_f, 0))``, a pull toward the drone's own slot ``p_f`` (..., 3) m
    (relative to the leader estimate ``phat(0) = 0``) instead of the origin; ``K`` (..., 3,
    6 + 3(phi+1)) the drone's first gains. It lives on the first entry of each axis's
    internal model, ``e_1``, the constant mode that ``g_i1(alpha) e_1 = 0`` keeps for
    every ``alpha`` (:func:`internal_model_matrix`): ``K_2`` on those entries ``M`` (3, 3)
    solves ``M c = -K_1 (p_f, 0)``. Raises ``np.linalg.LinAlgError`` where ``M`` is
    singular."""
    m = (K.shape[-1] - 6) // 3
    M = K[..., 6::m][..., :3]  # the columns of z_a's first entries, axes a = 0, 1, 2
    b = -np.einsum("...ij,...j->...i", K[..., :3], p_formation)
    c = np.linalg.solve(M, b[..., None])[..., 0]
    z = np.zeros((*c.shape, m))
    z[..., 0] = c
    return z
