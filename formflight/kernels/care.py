"""Riccati equations by chord/Newton iterations on packed symmetric unknowns (numba).

Mirrors :mod:`formflight.core.care`: :func:`care_chord` iterates
``X <- X - J^-1 F(X)`` with ``F`` the residual of ``A^T X + X A - X G X + Q = 0`` and
``J^-1`` the inverse of the Lyapunov operator of ``A - G X`` (``core.care.lyapunov_operator``)
kept from an earlier ``X``. Symmetric ``n x n`` unknowns are packed as their upper triangle,
in the order of ``numpy.triu_indices(n)`` (:func:`packing`).
"""

from __future__ import annotations

from functools import lru_cache

import numba as nb
import numpy as np

from ._args import Arr, CareCache, CareWork, Chord, Packing

_jit = nb.njit(cache=True, nogil=True)
#: the iteration's steps, inlined into it: a call would reference-count its arrays
_inline = nb.njit(cache=True, nogil=True, inline="always")

#: Kernel status codes.
OK, RICCATI_FAILED = 0, 1
#: Largest order whose chord operator is re-formed when a step gains less than 10x; larger
#: equations re-form it below 5x (a fresh ``J^-1`` costs O(n^6)).
SMALL_N = 10


def slow_ratio(n: int) -> float:
    """The ``Chord.slow_ratio`` for an equation of order ``n`` (see :data:`SMALL_N`)."""
    return 0.1 if n <= SMALL_N else 0.2


@lru_cache(maxsize=16)
def packing(n: int) -> Packing:
    """The packed upper triangle of a symmetric ``n x n`` matrix (cached; do not modify)."""
    iu, ju = np.triu_indices(n)
    pos = np.zeros((n, n), dtype=np.int64)
    pos[iu, ju] = np.arange(iu.size)
    pos[ju, iu] = np.arange(iu.size)
    return Packing(pos, iu.astype(np.int64), ju.astype(np.int64))


@_jit
def _lyapunov_inverse(Ac: Arr, pack: Packing) -> Arr:
    """Inverse of ``X -> Ac^T X + X Ac`` on packed symmetric ``X`` (ns x ns)."""
    pos, iu, ju = pack
    n = Ac.shape[0]
    ns = iu.size
    M = np.zeros((ns, ns))
    for e in range(ns):
        i, j = iu[e], ju[e]
        for k in range(n):
            M[e, pos[k, j]] += Ac[k, i]
            M[e, pos[i, k]] += Ac[k, j]
    return np.linalg.inv(M)


@_jit
def _reform(A: Arr, G: Arr, X: Arr, Jinv: Arr, pack: Packing) -> None:
    """Re-form ``J^-1`` at ``X``: the Lyapunov operator of ``A - G X`` (a Newton step)."""
    n = A.shape[0]
    Ac = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += G[i, k] * X[k, j]
            Ac[i, j] = A[i, j] - s
    Jinv[:, :] = _lyapunov_inverse(Ac, pack)


@_inline
def _nonzeros(M: Arr, ptr: Arr, idx: Arr) -> None:
    """Rows of ``M`` holding a nonzero, per column, CSR-like into ``ptr`` (w+1,) and ``idx``
    (n w,)."""
    n, w = M.shape
    ptr[0] = 0
    c = 0
    for j in range(w):
        for k in range(n):
            if M[k, j] != 0.0:
                idx[c] = k
                c += 1
        ptr[j + 1] = c


@_inline
def _nonzero_columns(ptr: Arr, cols: Arr) -> int:
    """Columns with at least one nonzero, from :func:`_nonzeros`' ``ptr``, into ``cols``;
    returns how many."""
    nc = 0
    for j in range(ptr.size - 1):
        if ptr[j + 1] > ptr[j]:
            cols[nc] = j
            nc += 1
    return nc


@_jit
def care_work(n: int) -> CareWork:
    """Working space of :func:`care_chord` for equations of order ``n``."""
    ns = n * (n + 1) // 2
    i64 = np.int64
    return CareWork(
        np.empty(ns), np.empty((n, n)), np.zeros((n, n)), np.empty((n, n)), np.empty((n, n)),
        np.zeros(n + 1, dtype=i64), np.zeros(n * n, dtype=i64),
        np.zeros(n + 1, dtype=i64), np.zeros(n * n, dtype=i64), np.zeros(n, dtype=i64),
    )  # fmt: skip


@_inline
def _packed_residual(A, G, Q, X, w: CareWork, nc: int) -> float:
    """``w.f`` = packed ``A^T X + X A - X G X + Q``; returns ``max |f|``.

    ``A`` and ``G`` are sparse here (companion blocks, ``G = B B^T`` of few inputs): the
    products run over their nonzeros (``_nonzeros`` in ``w``); ``w.g_cols[:nc]`` lists G's
    nonzero columns.
    """
    f, P, XG = w.f, w.P, w.XG
    a_ptr, a_idx, g_ptr, g_idx, g_cols = w.a_ptr, w.a_idx, w.g_ptr, w.g_idx, w.g_cols
    n = A.shape[0]
    for i in range(n):  # P = A^T X, row i as the sum over column i of A's nonzeros
        for j in range(n):
            P[i, j] = 0.0
        for e in range(a_ptr[i], a_ptr[i + 1]):
            k = a_idx[e]
            a = A[k, i]
            for j in range(n):
                P[i, j] += a * X[k, j]
    for i in range(n):  # XG, only its nonzero columns
        for t in range(nc):
            j = g_cols[t]
            s = 0.0
            for e in range(g_ptr[j], g_ptr[j + 1]):
                k = g_idx[e]
                s += X[i, k] * G[k, j]
            XG[i, j] = s
    big = 0.0
    e = 0
    for i in range(n):
        for j in range(i, n):
            s = Q[i, j] + P[i, j] + P[j, i]
            for t in range(nc):
                k = g_cols[t]
                s -= XG[i, k] * X[k, j]
            f[e] = s
            a = abs(s)
            if not a <= big:  # also catches NaN
                big = a
            e += 1
    return big


@_inline
def _row_dot(Jinv: Arr, e: int, f: Arr) -> float:
    """Row ``e`` of ``Jinv`` times ``f``, in four partial sums (the order every step uses)."""
    ns = f.size
    s0 = s1 = s2 = s3 = 0.0
    c = 0
    while c + 3 < ns:
        s0 += Jinv[e, c] * f[c]
        s1 += Jinv[e, c + 1] * f[c + 1]
        s2 += Jinv[e, c + 2] * f[c + 2]
        s3 += Jinv[e, c + 3] * f[c + 3]
        c += 4
    while c < ns:
        s0 += Jinv[e, c] * f[c]
        c += 1
    return (s0 + s1) + (s2 + s3)


@_inline
def _chord_step(X: Arr, Jinv: Arr, f: Arr, pack: Packing) -> None:
    """``X -= J^-1 f`` on the packed unknowns. Two rows at a time: eight independent partial
    sums keep the pipeline busy, each row summed in the order of :func:`_row_dot`."""
    iu, ju = pack.iu, pack.ju
    ns = iu.size
    e = 0
    while e + 1 < ns:
        s0 = s1 = s2 = s3 = 0.0
        t0 = t1 = t2 = t3 = 0.0
        c = 0
        while c + 3 < ns:
            s0 += Jinv[e, c] * f[c]
            t0 += Jinv[e + 1, c] * f[c]
            s1 += Jinv[e, c + 1] * f[c + 1]
            t1 += Jinv[e + 1, c + 1] * f[c + 1]
            s2 += Jinv[e, c + 2] * f[c + 2]
            t2 += Jinv[e + 1, c + 2] * f[c + 2]
            s3 += Jinv[e, c + 3] * f[c + 3]
            t3 += Jinv[e + 1, c + 3] * f[c + 3]
            c += 4
        while c < ns:
            s0 += Jinv[e, c] * f[c]
            t0 += Jinv[e + 1, c] * f[c]
            c += 1
        _subtract(X, iu[e], ju[e], (s0 + s1) + (s2 + s3))
        _subtract(X, iu[e + 1], ju[e + 1], (t0 + t1) + (t2 + t3))
        e += 2
    if e < ns:
        _subtract(X, iu[e], ju[e], _row_dot(Jinv, e, f))


@_inline
def _subtract(X: Arr, i: int, j: int, d: float) -> None:
    """``X[i, j] -= d`` and its mirror ``X[j, i]``."""
    X[i, j] -= d
    if i != j:
        X[j, i] = X[i, j]


@_inline
def _max_abs(M: Arr) -> float:
    big = 0.0
    for v in M.ravel():
        big = max(big, abs(v))
    return big


@_inline
def _positive_semidefinite(X: Arr, C: Arr) -> bool:
    """Cholesky-like test ``X >= 0`` (pivots may dip to ``-1e-12 max|X|`` by rounding).

    A (near) zero pivot passes only if the rest of its column is (near) zero too: for
    ``X >= 0``, ``|X_ik|^2 <= X_ii X_kk``.
    """
    n = X.shape[0]
    C[:, :] = X  # ``C`` (n, n): working space
    big = _max_abs(X)
    eps = 1e-12 * big
    off = np.sqrt(eps * big)
    for k in range(n):
        d = C[k, k]
        if d < -eps:
            return False
        if d <= eps:
            for i in range(k + 1, n):
                if abs(C[i, k]) > off:
                    return False
            continue
        r = np.sqrt(d)
        for i in range(k + 1, n):
            C[i, k] /= r
        for j in range(k + 1, n):
            for i in range(j, n):
                C[i, j] -= C[i, k] * C[j, k]
    return True


@_inline
def _polished(X: Arr, Jinv: Arr, pack: Packing, w: CareWork) -> int:
    """The last chord step from a converged ``X``, kept only if it stays semidefinite.

    With ``Q >= 0`` (and detectability) the stabilising solution is the only ``X >= 0``; a
    far warm start can converge to another one. An ill-conditioned ``J`` can spoil the
    polish step: the converged ``X`` is kept then.
    """
    X0 = w.X0
    X0[:, :] = X
    _chord_step(X, Jinv, w.f, pack)
    if _positive_semidefinite(X, w.C):
        return OK
    X[:, :] = X0
    return OK if _positive_semidefinite(X, w.C) else RICCATI_FAILED


@_jit
def care_chord(
    A: Arr, G: Arr, Q: Arr, X: Arr, Jinv: Arr, fresh: bool, pack: Packing, chord: Chord
) -> int:
    """Iterate ``X`` (n, n, in place) to the stabilising solution of
    ``A^T X + X A - X G X + Q = 0``; ``Jinv`` (ns, ns) is the kept chord operator, re-formed
    first if ``fresh`` and whenever a step gains less than ``1/chord.slow_ratio`` (then the
    step is a Newton step).

    Stops when ``max|F| <= tol (max|Q| + 2 max|A| max|X| + max|G| max|X|^2)`` and then takes
    one more chord step with the residual just computed. Returns :data:`OK` or
    :data:`RICCATI_FAILED` (non-finite residual, no convergence in ``max_iter``, or
    convergence to a solution that is not positive semidefinite, hence not stabilising).
    """
    return care_chord_in(A, G, Q, X, Jinv, fresh, pack, chord, care_work(A.shape[0]))


@_jit
def care_chord_in(
    A: Arr,
    G: Arr,
    Q: Arr,
    X: Arr,
    Jinv: Arr,
    fresh: bool,
    pack: Packing,
    chord: Chord,
    w: CareWork,
) -> int:
    """:func:`care_chord` in the working space ``w`` (:func:`care_work` of order n), which
    a caller solving many equations allocates once."""
    _nonzeros(A, w.a_ptr, w.a_idx)
    _nonzeros(G, w.g_ptr, w.g_idx)
    nc = _nonzero_columns(w.g_ptr, w.g_cols)
    a_max, g_max, q_max = _max_abs(A), _max_abs(G), _max_abs(Q)
    if fresh:
        _reform(A, G, X, Jinv, pack)
    last = np.inf
    for _ in range(chord.max_iter):
        size = _packed_residual(A, G, Q, X, w, nc)
        if not np.isfinite(size):
            return RICCATI_FAILED
        xm = _max_abs(X)
        if size <= chord.tol * (q_max + 2.0 * a_max * xm + g_max * xm * xm):
            return _polished(X, Jinv, pack, w)
        if size > chord.slow_ratio * last:  # the kept J is too far off: take a Newton step
            _reform(A, G, X, Jinv, pack)
        last = size
        _chord_step(X, Jinv, w.f, pack)
    return RICCATI_FAILED


@_jit
def care_chord_batch(
    A: Arr, G: Arr, Q: Arr, cache: CareCache, index: Arr, chord: Chord
) -> tuple[Arr, Arr]:
    """:func:`care_chord` for the stack ``A, G, Q`` (M, n, n) against the cache rows
    ``index`` (M,). Returns the status of each system (M,) and the solutions (M, n, n)."""
    M = A.shape[0]
    status = np.zeros(M, dtype=np.int64)
    out = np.empty(A.shape)
    w = care_work(A.shape[1])
    for s in range(M):
        c = index[s]
        status[s] = care_chord_in(
            A[s], G[s], Q[s], cache.X[c], cache.Jinv[c], cache.fresh[c], cache.pack, chord, w
        )
        cache.fresh[c] = False
        out[s] = cache.X[c]
    return status, out
