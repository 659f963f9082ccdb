"""One drone's exact zero-order-hold model, compiled (numba): ``Phi = expm(F dt)`` and
``Gam`` of its observer and internal model per axis (:func:`drone_model`, the mirror of
``core.law.controller_model``; ``tests/test_pairs.py`` holds it to the reference)."""

from __future__ import annotations

import numba as nb
import numpy as np

from ._args import Arr, GainWork
from .drone import _companion_at, gain_work

_jit = nb.njit(cache=True, nogil=True)


@_jit
def _zoh_into(F: Arr, G: Arr, dt: float, Phi: Arr, Gam: Arr) -> None:
    """``Phi = expm(F dt)``, ``Gam = int_0^dt expm(F s) ds G`` (:func:`core.zoh.zoh`).

    Scaling and squaring with a Taylor series of the top block rows ``[Phi | Gam]`` of
    ``expm([[F, G], [0, 0]] dt)``; the degree is the smallest whose remainder is below
    ``2^-56`` relative for the scaled 1-norm (at most 14, as in :func:`core.zoh.expm_batched`).
    """
    n, m = G.shape
    T, U = np.empty((n, n + m)), np.empty((n, n + m))
    nz, ptr = np.empty(n * n, dtype=np.int64), np.empty(n + 1, dtype=np.int64)
    _zoh_in(F, G, dt, Phi, Gam, T, U, nz, ptr, n)


@_jit
def _zoh_in(
    F: Arr, G: Arr, dt: float, Phi: Arr, Gam: Arr, T: Arr, U: Arr, nz: Arr, ptr: Arr, top: int
) -> None:
    """:func:`_zoh_into` in working space: ``T``, ``U`` (n, m+n), ``nz`` (n n,) and ``ptr``
    (n+1,) int64. ``top``: the first ``top`` rows of ``F`` and ``G[:, 1:]`` are zero beyond
    column ``top`` (the first ``top`` states do not hear the others; ``n``: no such block),
    so the first ``top`` rows of ``Phi`` are too, and their products are left out."""
    n, m = G.shape
    w = n + m
    norm = 0.0
    for j in range(w):  # 1-norm of the augmented matrix times dt
        s = 0.0
        for i in range(n):
            s += abs(F[i, j]) if j < n else abs(G[i, j - n])
        norm = max(norm, s * dt)
    sq = 0
    while norm > 0.5:
        norm *= 0.5
        sq += 1
    h = dt / 2.0**sq
    degree, term = 1, norm
    while degree < 14 and term / (degree + 1) > 1.4e-17:
        degree += 1
        term *= norm / degree
    # F is sparse (companion blocks and one column): its nonzeros row by row, in order, so
    # that the products below add the same terms in the same order as dense ones would
    ptr[0] = 0
    for i in range(n):
        c0 = ptr[i]
        for c in range(n):
            if F[i, c] != 0.0:
                nz[c0] = c
                c0 += 1
        ptr[i + 1] = c0
    # T = [Gam | Phi], the input columns first: row i's possibly nonzero columns are then
    # its first ``m + top`` (an observer row) or all of them, one contiguous loop each
    T[:, :] = 0.0  # Horner: T = [0 | I] + (A T_ext) / k, T_ext = [[0, I], [T]]
    for i in range(n):
        T[i, m + i] = 1.0
    for k in range(degree, 0, -1):
        for i in range(n):  # U = F T_ext, row i as the sum over F's nonzeros of that row
            cols = m + (top if i < top else n)
            for j in range(cols):
                U[i, j] = 0.0
            for e in range(ptr[i], ptr[i + 1]):
                c = nz[e]
                f = F[i, c]
                for j in range(cols):
                    U[i, j] += f * T[c, j]
            for j in range(m):
                U[i, j] += G[i, j]
        for i in range(n):
            cols = m + (top if i < top else n)
            for j in range(cols):
                T[i, j] = U[i, j] * h / k + (1.0 if j == m + i else 0.0)
    for _ in range(sq):  # [[R, P], [I, 0]]^2 = [[P R + R, P P], [I, 0]], with T = [R | P]
        for i in range(n):
            cols = m + (top if i < top else n)
            for j in range(cols):
                s = T[i, j] if j < m else 0.0
                for c in range(cols - m):
                    s += T[i, m + c] * T[c, j]
                U[i, j] = s
        for i in range(n):
            cols = m + (top if i < top else n)
            for j in range(cols):
                T[i, j] = U[i, j]
    Phi[:, :] = T[:, m:]
    Gam[:, :] = T[:, :m]


@_jit
def drone_model(
    alpha: Arr, L: Arr, degree: float, mu_z: float, dt: float, Phi: Arr, Gam: Arr
) -> None:
    """Exact ZOH model of one drone's observer and internal model per axis
    (:func:`core.law.controller_model`): ``Phi`` (m, m), ``Gam`` (m, 2), m = 2 phi + 1."""
    work = gain_work(alpha.size, 1)
    drone_model_in(alpha, L, degree, mu_z, dt, Phi, Gam, work)


@_jit
def drone_model_in(
    alpha: Arr, L: Arr, degree: float, mu_z: float, dt: float, Phi: Arr, Gam: Arr, work: GainWork
) -> None:
    """:func:`drone_model` in the working space ``work`` (:func:`gain_work`)."""
    phi = alpha.size
    m = 2 * phi + 1
    F = work.F
    F[:, :] = 0.0
    _companion_at(F, 0, alpha, phi)
    for k in range(phi):
        F[k, 0] -= mu_z * degree * L[k]
    _companion_at(F, phi, alpha, phi + 1)
    F[m - 1, 0] -= 1.0
    G = work.Gz
    G[:, :] = 0.0
    for k in range(phi):
        G[k, 0] = mu_z * L[k]
    G[m - 1, 1] = 1.0
    _zoh_in(F, G, dt, Phi, Gam, work.T, work.U, work.nz, work.ptr, phi)
