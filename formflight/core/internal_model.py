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
