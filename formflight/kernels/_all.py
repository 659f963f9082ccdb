"""Compiled inner loops of the fast paths (numba, ``nopython``), one drone at a time.

The plain numpy functions of :mod:`observer`, :mod:`internal_model`, :mod:`controller` and
:mod:`riccati` are the reference; the kernels here compute the same quantities without a
numpy call per small matrix, which is what limits the batched numpy code on swarms of a
few drones (about 1.5 ms of call overhead per evaluation for the paper's five). The tests
compare every kernel with its reference on random inputs.

Symmetric ``n x n`` unknowns are packed as their upper triangle, in the order of
``numpy.triu_indices(n)`` (``pos[i, j] = pos[j, i]`` is the packed index).

Shapes: ``S0 (q, q)``, ``W0 (3, q)``; ``nbr_ptr (N+1,)``, ``nbr_idx, nbr_w (E,)`` are the
in-neighbours of each drone in CSR form (0-based drones), ``lead_w (N,)`` the ``a_i0``.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numba as nb
import numpy as np

Arr = np.ndarray  # float64 arrays (int64 for indices, bool for flags), C-contiguous

_jit = nb.njit(cache=True, nogil=True)

#: Kernel status codes.
OK, RICCATI_FAILED, BLEW_UP = 0, 1, 2
#: Positions beyond this many metres count as a blown-up simulation.
BLOWUP_M = 1e9
#: A chord step that gains less than 1/SLOW re-forms J (a Newton step), for small n.
SLOW = 0.1


@lru_cache(maxsize=16)
def packing(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(iu, ju, pos)`` of the packed upper triangle of a symmetric ``n x n`` matrix."""
    iu, ju = np.triu_indices(n)
    pos = np.zeros((n, n), dtype=np.int64)
    pos[iu, ju] = np.arange(iu.size)
    pos[ju, iu] = np.arange(iu.size)
    for a in (iu, ju, pos):
        a.setflags(write=False)
    return iu.astype(np.int64), ju.astype(np.int64), pos


# --------------------------------------------------------------------------------------
# Riccati: chord iterations  X <- X - J^-1 F(X)  (see riccati.ChordCare)


@_jit
def _lyapunov_inverse(Ac: np.ndarray, pos: np.ndarray, iu: np.ndarray, ju: np.ndarray):
    """Inverse of ``X -> Ac^T X + X Ac`` on packed symmetric ``X`` (ns x ns)."""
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
def _refresh(A, G, X, Jinv, pos, iu, ju) -> None:
    """Re-form ``J^-1`` at ``X``: the Lyapunov operator of ``A - G X`` (a Newton step)."""
    n = A.shape[0]
    Ac = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += G[i, k] * X[k, j]
            Ac[i, j] = A[i, j] - s
    Jinv[:, :] = _lyapunov_inverse(Ac, pos, iu, ju)


@_jit
def _nonzeros(M):
    """Rows of ``M`` holding a nonzero, per column: CSR-like ``(ptr (n+1,), idx)``."""
    n, w = M.shape
    ptr = np.zeros(w + 1, dtype=np.int64)
    idx = np.empty(n * w, dtype=np.int64)
    c = 0
    for j in range(w):
        for k in range(n):
            if M[k, j] != 0.0:
                idx[c] = k
                c += 1
        ptr[j + 1] = c
    return ptr, idx


@_jit
def _packed_residual(A, G, Q, X, f, P, XG, a_ptr, a_idx, g_ptr, g_idx, g_cols) -> float:
    """``f`` = packed ``A^T X + X A - X G X + Q``; returns ``max |f|``.

    ``A`` and ``G`` are sparse here (companion blocks, ``G = B B^T`` of few inputs): the
    products run over their nonzeros (``_nonzeros``); ``g_cols`` lists G's nonzero columns.
    """
    n = A.shape[0]
    for i in range(n):  # P = A^T X
        for j in range(n):
            s = 0.0
            for e in range(a_ptr[i], a_ptr[i + 1]):
                k = a_idx[e]
                s += A[k, i] * X[k, j]
            P[i, j] = s
    for i in range(n):  # XG, only its nonzero columns
        for j in g_cols:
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
            for k in g_cols:
                s -= XG[i, k] * X[k, j]
            f[e] = s
            a = abs(s)
            if not a <= big:  # also catches NaN
                big = a
            e += 1
    return big


@_jit
def _chord_step(X, Jinv, f, iu, ju) -> None:
    """``X -= J^-1 f`` on the packed unknowns (four partial sums keep the pipeline busy)."""
    ns = iu.size
    for e in range(ns):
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
        i, j = iu[e], ju[e]
        X[i, j] -= (s0 + s1) + (s2 + s3)
        if i != j:
            X[j, i] = X[i, j]


@_jit
def _max_abs(M) -> float:
    big = 0.0
    for v in M.ravel():
        big = max(big, abs(v))
    return big


@_jit
def _positive_semidefinite(X) -> bool:
    """Cholesky-like test ``X >= 0`` (pivots may dip to ``-1e-12 max|X|`` by rounding).

    A (near) zero pivot passes only if the rest of its column is (near) zero too: for
    ``X >= 0``, ``|X_ik|^2 <= X_ii X_kk``.
    """
    n = X.shape[0]
    C = X.copy()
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


@_jit
def care_chord(
    A: Arr,
    G: Arr,
    Q: Arr,
    X: Arr,
    Jinv: Arr,
    fresh: bool,
    pos: Arr,
    iu: Arr,
    ju: Arr,
    tol: float,
    max_iter: int,
    slow_ratio: float,
) -> int:
    """Iterate ``X`` (n, n, in place) to the stabilising solution of
    ``A^T X + X A - X G X + Q = 0``; ``Jinv`` (ns, ns) is the kept chord operator, re-formed
    first if ``fresh`` and whenever a step gains less than ``1/slow_ratio`` (then the
    step is a Newton step).

    Stops when ``max|F| <= tol (max|Q| + 2 max|A| max|X| + max|G| max|X|^2)`` and then takes
    one more chord step with the residual just computed. Returns :data:`OK` or
    :data:`RICCATI_FAILED` (non-finite residual, no convergence in ``max_iter``, or
    convergence to a solution that is not positive semidefinite, hence not stabilising).
    """
    n = A.shape[0]
    f = np.empty(iu.size)
    P = np.empty((n, n))
    XG = np.zeros((n, n))
    a_ptr, a_idx = _nonzeros(A)
    g_ptr, g_idx = _nonzeros(G)
    nc = 0
    for j in range(n):
        nc += g_ptr[j + 1] > g_ptr[j]
    g_cols = np.empty(nc, dtype=np.int64)
    nc = 0
    for j in range(n):
        if g_ptr[j + 1] > g_ptr[j]:
            g_cols[nc] = j
            nc += 1
    a_max, g_max, q_max = _max_abs(A), _max_abs(G), _max_abs(Q)
    if fresh:
        _refresh(A, G, X, Jinv, pos, iu, ju)
    last = np.inf
    for _ in range(max_iter):
        size = _packed_residual(A, G, Q, X, f, P, XG, a_ptr, a_idx, g_ptr, g_idx, g_cols)
        if not np.isfinite(size):
            return RICCATI_FAILED
        xm = _max_abs(X)
        if size <= tol * (q_max + 2.0 * a_max * xm + g_max * xm * xm):
            X0 = X.copy()
            _chord_step(X, Jinv, f, iu, ju)
            # with Q >= 0 (and detectability) the stabilising solution is the only X >= 0;
            # a far warm start can converge to another one
            if _positive_semidefinite(X):
                return OK
            X[:, :] = X0  # an ill-conditioned J can spoil the polish step: keep X0 then
            return OK if _positive_semidefinite(X) else RICCATI_FAILED
        if size > slow_ratio * last:  # the kept J is too far off: take a Newton step
            _refresh(A, G, X, Jinv, pos, iu, ju)
        last = size
        _chord_step(X, Jinv, f, iu, ju)
    return RICCATI_FAILED


@_jit
def care_chord_batch(
    A: Arr,
    G: Arr,
    Q: Arr,
    X: Arr,
    Jinv: Arr,
    fresh: Arr,
    index: Arr,
    pos: Arr,
    iu: Arr,
    ju: Arr,
    tol: float,
    max_iter: int,
    slow_ratio: float,
) -> tuple[Arr, Arr]:
    """:func:`care_chord` for the stack ``A, G, Q`` (M, n, n) against the cache entries
    ``index`` (M,) of ``X`` (total, n, n), ``Jinv`` (total, ns, ns), ``fresh`` (total,).
    Returns the status of each system (M,) and the solutions (M, n, n)."""
    M = A.shape[0]
    status = np.zeros(M, dtype=np.int64)
    out = np.empty(A.shape)
    for s in range(M):
        c = index[s]
        status[s] = care_chord(
            A[s], G[s], Q[s], X[c], Jinv[c], fresh[c], pos, iu, ju, tol, max_iter, slow_ratio
        )
        fresh[c] = False
        out[s] = X[c]
    return status, out


# --------------------------------------------------------------------------------------
# The per-drone gains  (L_i, K_i)  from  alpha_i


@_jit
def _companion_into(out, c) -> None:
    """``out[:m, :m] = companion(c)``, ``c`` (m,) (see :func:`leader.companion`)."""
    m = c.size
    for i in range(m - 1):
        out[i, i + 1] = 1.0
    for k in range(m):
        out[m - 1, k] = -c[m - 1 - k]


@_jit
def _observer_system(alpha, A, G, Q) -> None:
    """Observer CARE (:func:`observer.observer_care`): ``A = S_i^T``, ``G = e_1 e_1^T``."""
    phi = alpha.size
    A[:, :] = 0.0
    S = np.zeros((phi, phi))
    _companion_into(S, alpha)
    A[:, :] = S.T
    G[:, :] = 0.0
    G[0, 0] = 1.0
    Q[:, :] = 0.0
    for i in range(phi):
        Q[i, i] = 1.0


@_jit
def _internal_model_coeffs(alpha):
    m = alpha.size + 1
    c = np.zeros(m)
    c[: m - 1] = alpha
    return c


@_jit
def _axis_system(alpha, e, gamma, A, G, Q) -> None:
    """One axis of the controller CARE (:func:`controller.axis_system`), ``G = b b^T``."""
    m = alpha.size + 1
    n = 2 + m
    A[:, :] = 0.0
    A[0, 1] = 1.0
    A[1, 1] = e
    g = np.zeros((m, m))
    _companion_into(g, _internal_model_coeffs(alpha))
    A[2:, 2:] = g
    A[1 + m, 0] = 1.0
    G[:, :] = 0.0
    G[1, 1] = gamma * gamma
    Q[:, :] = 0.0
    for i in range(n):
        Q[i, i] = 1.0


@_jit
def _augmented_system(alpha, E, Gam, A, Bbar, G, Q) -> None:
    """Full controller CARE (:func:`controller.augmented_system`), ``G = Bbar Bbar^T``."""
    m = alpha.size + 1
    n = 6 + 3 * m
    A[:, :] = 0.0
    for a in range(3):
        A[a, 3 + a] = 1.0
    A[3:6, 3:6] = E
    g = np.zeros((m, m))
    _companion_into(g, _internal_model_coeffs(alpha))
    for a in range(3):
        r = 6 + a * m
        A[r : r + m, r : r + m] = g
        A[r + m - 1, a] = 1.0
    Bbar[:, :] = 0.0
    Bbar[3:6, :] = Gam
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(3):
                s += Bbar[i, k] * Bbar[j, k]
            G[i, j] = s
    Q[:, :] = 0.0
    for i in range(n):
        Q[i, i] = 1.0


@_jit
def drone_gains(alpha: Arr, i: int, gains: tuple[Any, ...]) -> int:
    """Gains of drone ``i`` (cache row) at ``alpha`` (phi,) into ``Ls[i]`` (phi,) and
    ``Ks[i]`` (3, 6+3m); ``alpha_at[i]`` is the ``alpha`` they were last formed at.
    ``gains`` is :meth:`law.GainSolver.kernel_args`: ``(iso, e_nom, g_nom, E_nom, G_nom,
    kappa, oX, oJ, ofresh, cX, cJ, cfresh, opack, cpack, tol, max_iter, alpha_at, Ls, Ks)``.

    An ``alpha`` equal to ``alpha_at[i]`` reuses them: the same equations have the same
    solutions, and in the tail of a run ``alpha_i`` stops changing in floating point.
    ``iso``: the controller equation splits into three identical axis equations
    (``E_i^o = e_i I3``, ``Gamma_i^o = g_i I3``). Returns 0, or 1 (observer) / 2
    (controller) when that Riccati iteration failed.
    """
    (iso, e_nom, g_nom, E_nom, G_nom, kappa, oX, oJ, ofresh, cX, cJ, cfresh, opack, cpack,
     tol, max_iter, alpha_at, Ls, Ks) = gains  # fmt: skip
    phi = alpha.size
    m = phi + 1
    same = True
    for k in range(phi):
        if alpha[k] != alpha_at[i, k]:  # NaN (never formed) is never equal
            same = False
    if same:
        return 0
    L, K = Ls[i], Ks[i]
    for k in range(phi):
        alpha_at[i, k] = np.nan  # not valid until both equations are solved
    A = np.empty((phi, phi))
    G = np.empty((phi, phi))
    Q = np.empty((phi, phi))
    _observer_system(alpha, A, G, Q)
    opos, oiu, oju = opack
    st = care_chord(A, G, Q, oX[i], oJ[i], ofresh[i], opos, oiu, oju, tol, max_iter, SLOW)
    ofresh[i] = False
    if st != OK:
        return 1
    for k in range(phi):
        L[k] = oX[i, k, 0]
    cpos, ciu, cju = cpack
    K[:, :] = 0.0
    if iso:
        n = 2 + m
        A = np.empty((n, n))
        G = np.empty((n, n))
        Q = np.empty((n, n))
        _axis_system(alpha, e_nom[i], g_nom[i], A, G, Q)
        st = care_chord(A, G, Q, cX[i], cJ[i], cfresh[i], cpos, ciu, cju, tol, max_iter, SLOW)
        cfresh[i] = False
        if st != OK:
            return 2
        scale = -kappa[i] * g_nom[i]
        for a in range(3):
            K[a, a] = scale * cX[i, 1, 0]
            K[a, 3 + a] = scale * cX[i, 1, 1]
            for k in range(m):
                K[a, 6 + a * m + k] = scale * cX[i, 1, 2 + k]
    else:
        n = 6 + 3 * m
        A = np.empty((n, n))
        B = np.empty((n, 3))
        G = np.empty((n, n))
        Q = np.empty((n, n))
        _augmented_system(alpha, E_nom[i], G_nom[i], A, B, G, Q)
        ratio = SLOW if n <= 10 else 0.2  # a fresh J costs O(n^6) for the large equation
        st = care_chord(A, G, Q, cX[i], cJ[i], cfresh[i], cpos, ciu, cju, tol, max_iter, ratio)
        cfresh[i] = False
        if st != OK:
            return 2
        for a in range(3):
            for j in range(n):
                s = 0.0
                for k in range(n):
                    s += B[k, a] * cX[i, k, j]
                K[a, j] = -kappa[i] * s
    alpha_at[i, :] = alpha
    return 0


@_jit
def gains_batch(
    alpha: Arr, index: Arr, gains: tuple[Any, ...], L: Arr, K: Arr, status: Arr
) -> None:
    """:func:`drone_gains` for ``alpha`` (M, phi) at cache rows ``index`` (M,), copied out
    to ``L`` (M, phi), ``K`` (M, 3, 6+3m); ``gains`` as in :func:`drone_gains`."""
    Ls, Ks = gains[-2], gains[-1]  # the drones' last gains (drone_gains writes them)
    for s in range(alpha.shape[0]):
        c = index[s]
        status[s] = drone_gains(alpha[s], c, gains)
        L[s] = Ls[c]
        K[s] = Ks[c]


# --------------------------------------------------------------------------------------
# The continuous closed loop  y' = f(y)


@_jit
def _innovations(
    i: int,
    alpha: Arr,
    zeta: Arr,
    alpha0: Arr,
    p0: Arr,
    nbr_ptr: Arr,
    nbr_idx: Arr,
    nbr_w: Arr,
    lead_w: Arr,
    ia: Arr,
    ip: Arr,
) -> None:
    """Drone ``i``'s ``sum_j a_ij (y_j - y_i) + a_i0 (y_0 - y_i)`` for ``alpha`` into ``ia``
    (phi,) and for ``phat = zeta[:, 0]`` into ``ip`` (3,) (:meth:`graph.Graph.innovation`),
    as pairwise differences (cheaper for an adaptive integrator: platform notes)."""
    phi = ia.size
    ia[:] = 0.0
    ip[:] = 0.0
    for e in range(nbr_ptr[i], nbr_ptr[i + 1]):
        j, w = nbr_idx[e], nbr_w[e]
        for k in range(phi):
            ia[k] += w * (alpha[j, k] - alpha[i, k])
        for a in range(3):
            ip[a] += w * (zeta[j, 0, a] - zeta[i, 0, a])
    if lead_w[i] != 0.0:
        for k in range(phi):
            ia[k] += lead_w[i] * (alpha0[k] - alpha[i, k])
        for a in range(3):
            ip[a] += lead_w[i] * (p0[a] - zeta[i, 0, a])


@_jit
def swarm_rhs(
    y: Arr,
    dy: Arr,
    n_drones: int,
    q: int,
    phi: int,
    S0: Arr,
    W0: Arr,
    alpha0: Arr,
    nbr_ptr: Arr,
    nbr_idx: Arr,
    nbr_w: Arr,
    lead_w: Arr,
    E: Arr,
    Gam: Arr,
    pf: Arr,
    mu_a: Arr,
    mu_z: Arr,
    freeze_z: bool,
    gains: tuple[Any, ...],
    status: Arr,
) -> int:
    """Right-hand side of the whole swarm (:func:`simulation.closed_loop_rhs`) into ``dy``.

    ``y`` is laid out as ``simulation.StateLayout``; ``gains`` as in :func:`drone_gains`.
    Returns :data:`OK`, :data:`RICCATI_FAILED` (``status[i]`` says which equation of drone ``i``) or
    :data:`BLEW_UP` (``status[i] = 1`` for the drones concerned, or all zero for the leader).
    """
    N, m = n_drones, phi + 1
    o_p, o_v = q, q + 3 * N
    o_a = o_v + 3 * N
    o_zeta = o_a + N * phi
    o_z = o_zeta + N * phi * 3
    status[:] = 0
    bad = False
    for idx in range(q):
        if not np.isfinite(y[idx]):
            bad = True
    for i in range(N):
        blown = False
        for k in range(3):
            v = y[o_p + 3 * i + k]
            if not abs(v) < BLOWUP_M:
                blown = True
        for k in range(o_v + 3 * i, o_v + 3 * i + 3):
            if not np.isfinite(y[k]):
                blown = True
        for k in range(o_a + i * phi, o_a + (i + 1) * phi):
            if not np.isfinite(y[k]):
                blown = True
        for k in range(o_zeta + i * phi * 3, o_zeta + (i + 1) * phi * 3):
            if not np.isfinite(y[k]):
                blown = True
        for k in range(o_z + i * 3 * m, o_z + (i + 1) * 3 * m):
            if not np.isfinite(y[k]):
                blown = True
        if blown:
            status[i] = 1
            bad = True
    if bad:
        return BLEW_UP

    r0 = y[:q]
    p0 = np.zeros(3)
    for a in range(3):
        s = 0.0
        for k in range(q):
            s += W0[a, k] * r0[k]
        p0[a] = s
    for k in range(q):
        s = 0.0
        for c in range(q):
            s += S0[k, c] * r0[c]
        dy[k] = s

    alpha = y[o_a : o_a + N * phi].reshape((N, phi))
    zeta = y[o_zeta : o_zeta + N * phi * 3].reshape((N, phi, 3))
    Ls, Ks = gains[-2], gains[-1]  # the drones' last gains (drone_gains writes them)
    failed = False
    ia = np.empty(phi)
    ip = np.empty(3)
    u = np.empty(3)
    for i in range(N):
        st = drone_gains(alpha[i], i, gains)
        if st != 0:
            status[i] = st
            failed = True
            continue
        L, K = Ls[i], Ks[i]
        _innovations(i, alpha, zeta, alpha0, p0, nbr_ptr, nbr_idx, nbr_w, lead_w, ia, ip)
        # control u = K1 x + K2 z
        pi = y[o_p + 3 * i : o_p + 3 * i + 3]
        vi = y[o_v + 3 * i : o_v + 3 * i + 3]
        zi = y[o_z + i * 3 * m : o_z + (i + 1) * 3 * m]
        for a in range(3):
            s = 0.0
            for k in range(3):
                s += K[a, k] * pi[k] + K[a, 3 + k] * vi[k]
            for k in range(3 * m):
                s += K[a, 6 + k] * zi[k]
            u[a] = s
        # plant: p' = v, v' = E v + Gamma u (true matrices)
        for a in range(3):
            dy[o_p + 3 * i + a] = vi[a]
            s = 0.0
            for k in range(3):
                s += E[i, a, k] * vi[k] + Gam[i, a, k] * u[k]
            dy[o_v + 3 * i + a] = s
        # observer: alpha' = mu_a innovation, zeta' = S_i zeta + mu_z L innovation^T
        for k in range(phi):
            dy[o_a + i * phi + k] = mu_a[i] * ia[k]
        zo = o_zeta + i * phi * 3
        for a in range(3):
            for k in range(phi - 1):
                dy[zo + 3 * k + a] = zeta[i, k + 1, a]
            s = 0.0
            for k in range(phi):
                s -= alpha[i, phi - 1 - k] * zeta[i, k, a]
            dy[zo + 3 * (phi - 1) + a] = s
            for k in range(phi):
                dy[zo + 3 * k + a] += mu_z[i] * L[k] * ip[a]
        # internal model: z_a' = g_i1 z_a + e_m ehat_a, g_i1 = companion((alpha_i, 0))
        zo = o_z + i * 3 * m
        for a in range(3):
            if freeze_z:
                for k in range(m):
                    dy[zo + a * m + k] = 0.0
                continue
            for k in range(m - 1):
                dy[zo + a * m + k] = zi[a * m + k + 1]
            s = 0.0
            for k in range(1, m):  # companion((alpha, 0)): last row (0, -a_phi, ..., -a_1)
                s -= alpha[i, phi - k] * zi[a * m + k]
            dy[zo + a * m + m - 1] = s + pi[a] - zeta[i, 0, a] - pf[i, a]
    return RICCATI_FAILED if failed else OK


# --------------------------------------------------------------------------------------
# Sampled-data (digital) swarm: one controller period for every drone


@_jit
def _zoh_into(F, G, dt, Phi, Gam) -> None:
    """``Phi = expm(F dt)``, ``Gam = int_0^dt expm(F s) ds G`` (:func:`discrete.zoh`).

    Scaling and squaring with a Taylor series of the top block rows ``[Phi | Gam]`` of
    ``expm([[F, G], [0, 0]] dt)``; the degree is the smallest whose remainder is below
    ``2^-56`` relative for the scaled 1-norm (at most 14, as in :func:`discrete.expm_batched`).
    """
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
    T = np.zeros((n, w))  # Horner: T = [I | 0] + (A T_ext) / k, T_ext = [[T], [0, I]]
    for i in range(n):
        T[i, i] = 1.0
    U = np.empty((n, w))
    for k in range(degree, 0, -1):
        for i in range(n):
            for j in range(w):
                s = 0.0
                for c in range(n):
                    s += F[i, c] * T[c, j]
                if j >= n:
                    s += G[i, j - n]
                U[i, j] = s * h / k
        for i in range(n):
            for j in range(w):
                T[i, j] = U[i, j] + (1.0 if i == j else 0.0)
    for _ in range(sq):  # [[P, R], [0, I]]^2 = [[P P, P R + R], [0, I]]
        for i in range(n):
            for j in range(w):
                s = T[i, j] if j >= n else 0.0
                for c in range(n):
                    s += T[i, c] * T[c, j]
                U[i, j] = s
        T[:, :] = U
    Phi[:, :] = T[:, :n]
    Gam[:, :] = T[:, n:]


@_jit
def drone_model(
    alpha: Arr, L: Arr, degree: float, mu_z: float, dt: float, Phi: Arr, Gam: Arr
) -> None:
    """Exact ZOH model of one drone's observer and internal model per axis
    (:func:`law.controller_model`): ``Phi`` (m, m), ``Gam`` (m, 2), m = 2 phi + 1."""
    phi = alpha.size
    m = 2 * phi + 1
    F = np.zeros((m, m))
    S = np.zeros((phi, phi))
    _companion_into(S, alpha)
    F[:phi, :phi] = S
    for k in range(phi):
        F[k, 0] -= mu_z * degree * L[k]
    g = np.zeros((phi + 1, phi + 1))
    _companion_into(g, _internal_model_coeffs(alpha))
    F[phi:, phi:] = g
    F[m - 1, 0] -= 1.0
    G = np.zeros((m, 2))
    for k in range(phi):
        G[k, 0] = mu_z * L[k]
    G[m - 1, 1] = 1.0
    _zoh_into(F, G, dt, Phi, Gam)


@_jit
def swarm_refresh(
    alpha: Arr,
    tol: float,
    model_alpha: Arr,
    L: Arr,
    K: Arr,
    Phi: Arr,
    Gam: Arr,
    degree: Arr,
    mu_z: Arr,
    dt: float,
    gains: tuple[Any, ...],
    status: Arr,
) -> int:
    """Re-form gains and ZOH models of the drones whose ``alpha`` (N, phi) moved more than
    ``tol`` (relative, against ``model_alpha``; 0: any change; negative: all drones)
    since they were formed (:meth:`sampled.SampledSwarm._refresh`).

    ``L`` (N, phi), ``K`` (N, 3, 6+3(phi+1)), ``Phi`` (N, m, m), ``Gam`` (N, m, 2) are
    updated in place. Returns how many drones were refreshed, or ``-1`` when a Riccati
    iteration failed (``status[i]`` as :func:`drone_gains`).
    """
    N, phi = alpha.shape
    Ls, Ks = gains[-2], gains[-1]  # the drones' last gains (drone_gains writes them)
    count = 0
    failed = False
    for i in range(N):
        if tol >= 0.0:
            big, diff = 1.0, 0.0
            for k in range(phi):
                big = max(big, abs(model_alpha[i, k]))
                diff = max(diff, abs(alpha[i, k] - model_alpha[i, k]))
            if not (diff > tol * big if tol > 0.0 else diff > 0.0):
                continue
        st = drone_gains(alpha[i], i, gains)
        status[i] = st
        if st != 0:
            failed = True
            continue
        drone_model(alpha[i], Ls[i], degree[i], mu_z[i], dt, Phi[i], Gam[i])
        L[i] = Ls[i]
        K[i] = Ks[i]
        model_alpha[i] = alpha[i]
        count += 1
    return -1 if failed else count


@_jit
def drone_tick(
    Phi: Arr,
    Gam: Arr,
    K: Arr,
    p: Arr,
    v: Arr,
    alpha: Arr,
    zeta: Arr,
    z: Arr,
    ia: Arr,
    ip: Arr,
    degree: float,
    mu_a: float,
    pf: Arr,
    dt: float,
    u: Arr,
) -> None:
    """One controller period of one drone, in place: the per-drone sampled-data law.

    Applies ``u = K1 (p, v) + K2 z`` (into ``u`` (3,)), then advances ``alpha`` (phi,),
    ``zeta`` (phi, 3), ``z`` (3, phi+1) over ``dt`` with the innovations ``ia`` (phi,),
    ``ip`` (3,) held: ``alpha`` exactly, ``(zeta_a, z_a)`` by the drone's ZOH model
    ``Phi`` (m, m), ``Gam`` (m, 2) of :func:`drone_model` (:func:`law.controller_tick`
    is the numpy reference). Used by the sampled swarm engine for every drone and by
    the per-drone agent for its own.
    """
    phi = alpha.size
    m1 = phi + 1
    m = 2 * phi + 1
    for a in range(3):
        acc = 0.0
        for k in range(3):
            acc += K[a, k] * p[k] + K[a, 3 + k] * v[k]
        for b in range(3):
            for k in range(m1):
                acc += K[a, 6 + b * m1 + k] * z[b, k]
        u[a] = acc
    s = np.empty((m, 3))  # s_a = (zeta[:, a], z[a, :]); inputs (c_a, w_a)
    cw = np.empty((2, 3))
    for a in range(3):
        for k in range(phi):
            s[k, a] = zeta[k, a]
        for k in range(m1):
            s[phi + k, a] = z[a, k]
        cw[0, a] = ip[a] + degree * zeta[0, a]  # sum_j a_ij phat_j + a_i0 p0
        cw[1, a] = p[a] - pf[a]
    for r in range(m):
        for a in range(3):
            acc = Gam[r, 0] * cw[0, a] + Gam[r, 1] * cw[1, a]
            for c in range(m):
                acc += Phi[r, c] * s[c, a]
            if r < phi:
                zeta[r, a] = acc
            else:
                z[a, r - phi] = acc
    # alpha' = mu_a (b - d alpha) with b = ia + d alpha held: exact solution
    step = (1.0 - np.exp(-mu_a * degree * dt)) / degree if degree > 0.0 else mu_a * dt
    for k in range(phi):
        alpha[k] += step * ia[k]


@_jit
def swarm_advance(
    p: Arr,
    v: Arr,
    alpha: Arr,
    zeta: Arr,
    z: Arr,
    r0: Arr,
    Phi: Arr,
    Gam: Arr,
    K: Arr,
    plant_Phi: Arr,
    plant_Gam: Arr,
    leader_Phi: Arr,
    W0: Arr,
    alpha0: Arr,
    nbr_ptr: Arr,
    nbr_idx: Arr,
    nbr_w: Arr,
    lead_w: Arr,
    degree: Arr,
    mu_a: Arr,
    pf: Arr,
    dt: float,
    u: Arr,
) -> None:
    """One controller period of every drone, in place (:meth:`sampled.SampledSwarm.step`).

    Innovations are formed from this tick's values before anyone moves; each drone then
    runs :func:`drone_tick` (``u`` (N, 3) receives the applied controls) and its true
    plant moves by the exact ZOH transition ``plant_Phi`` (N, 6, 6), ``plant_Gam``
    (N, 6, 3); the leader by ``leader_Phi``.
    """
    N, phi = alpha.shape
    p0 = np.zeros(3)
    for a in range(3):
        for k in range(r0.size):
            p0[a] += W0[a, k] * r0[k]
    ia = np.empty((N, phi))
    ip = np.empty((N, 3))
    for i in range(N):
        _innovations(i, alpha, zeta, alpha0, p0, nbr_ptr, nbr_idx, nbr_w, lead_w, ia[i], ip[i])
    x = np.empty(6)
    for i in range(N):
        for a in range(3):
            x[a] = p[i, a]
            x[3 + a] = v[i, a]
        drone_tick(
            Phi[i],
            Gam[i],
            K[i],
            p[i],
            v[i],
            alpha[i],
            zeta[i],
            z[i],
            ia[i],
            ip[i],
            degree[i],
            mu_a[i],
            pf[i],
            dt,
            u[i],
        )
        for r in range(6):
            acc = 0.0
            for c in range(6):
                acc += plant_Phi[i, r, c] * x[c]
            for c in range(3):
                acc += plant_Gam[i, r, c] * u[i, c]
            if r < 3:
                p[i, r] = acc
            else:
                v[i, r - 3] = acc
    r_next = np.zeros(r0.size)
    for k in range(r0.size):
        for c in range(r0.size):
            r_next[k] += leader_Phi[k, c] * r0[c]
    r0[:] = r_next
