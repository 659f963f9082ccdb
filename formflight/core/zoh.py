"""Exact discretisation of linear dynamics over one controller period (zero-order hold).

``expm_batched`` is a scaling-and-squaring Taylor matrix exponential over stacks of small
matrices (scipy's ``expm`` handles one matrix at a time and is slow on large stacks).
"""

from __future__ import annotations

import numpy as np

#: Taylor degree after scaling to 1-norm <= 1/2: remainder below 2.3e-17 relative.
_TAYLOR_DEGREE = 14


def expm_batched(M: np.ndarray) -> np.ndarray:
    """``expm(M)`` for a stack ``M`` (..., n, n), all matrices at once."""
    M = np.asarray(M, dtype=float)
    n = M.shape[-1]
    if M.size == 0:
        return np.broadcast_to(np.eye(n), M.shape).copy()
    norm = float(np.abs(M).sum(axis=-2).max())  # largest 1-norm in the stack
    s = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0.5 else 0
    A = M / 2.0**s
    eye = np.eye(n)
    E = eye + A / _TAYLOR_DEGREE
    for k in range(_TAYLOR_DEGREE - 1, 0, -1):  # Horner: I + A/1 (I + A/2 (I + ...))
        E = eye + (A @ E) / k
    for _ in range(s):
        E = E @ E
    return E


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi, Gamma)`` with ``x(t+dt) = Phi x(t) + Gamma u`` for ``x' = A x + B u``, u held.

    ``A`` (..., n, n), ``B`` (..., n, m): the exponential of ``[[A, B], [0, 0]] dt``.
    """
    n, m = A.shape[-1], B.shape[-1]
    batch = np.broadcast_shapes(A.shape[:-2], B.shape[:-2])
    aug = np.zeros((*batch, n + m, n + m))
    aug[..., :n, :n] = A * dt
    aug[..., :n, n:] = B * dt
    E = expm_batched(aug)
    return E[..., :n, :n], E[..., :n, n:]
