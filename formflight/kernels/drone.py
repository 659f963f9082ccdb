"""The per-drone law compiled (numba), one drone at a time: the mirrors of ``core``.

Each function computes what a numpy reference in :mod:`formflight.core` computes, without a
numpy call per small matrix (``tests/test_pairs.py`` holds every pair to its reference;
``docs/theory.md`` lists them): the observer and controller Riccati systems, the drone's
gains from its ``alpha_i`` (:func:`drone_gains`), its consensus terms, its exact ZOH model
and one controller period (:func:`drone_tick`).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ._args import Arr, DroneLaw, DroneState, GainArgs, Neighbours
from .care import OK, care_chord

_jit = nb.njit(cache=True, nogil=True)
_inline = nb.njit(cache=True, nogil=True, inline="always")  # helpers of one caller

#: Status of :func:`drone_gains`: which Riccati iteration failed.
OBSERVER_FAILED, CONTROLLER_FAILED = 1, 2


@_jit
def _companion_into(out: Arr, c: Arr) -> None:
    """``out[:m, :m] = companion(c)``, ``c`` (m,) (see :func:`core.leader.companion`)."""
    m = c.size
    for i in range(m - 1):
        out[i, i + 1] = 1.0
    for k in range(m):
        out[m - 1, k] = -c[m - 1 - k]


@_jit
def _observer_system(alpha: Arr, A: Arr, G: Arr, Q: Arr) -> None:
    """Observer CARE (:func:`core.observer.observer_care`): ``A = S_i^T``, ``G = e_1 e_1^T``."""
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
def _internal_model_coeffs(alpha: Arr) -> Arr:
    """``(alpha, 0)``, whose companion is ``g_i1``
    (:func:`core.internal_model.internal_model_matrix`)."""
    m = alpha.size + 1
    c = np.zeros(m)
    c[: m - 1] = alpha
    return c


@_jit
def _axis_system(alpha: Arr, e: float, gamma: float, A: Arr, G: Arr, Q: Arr) -> None:
    """One axis of the controller CARE (:func:`core.controller.axis_system`), ``G = b b^T``."""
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
def _augmented_system(alpha: Arr, E: Arr, Gam: Arr, A: Arr, Bbar: Arr, G: Arr, Q: Arr) -> None:
    """Full controller CARE (:func:`core.controller.augmented_system`), ``G = Bbar Bbar^T``."""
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


@_inline
def _axis_feedback(X: Arr, scale: float, K: Arr) -> None:
    """``K`` (3, 6+3m) from one axis' ``X`` (2+m, 2+m): ``scale = -kappa g`` times its row 1,
    the same on every axis."""
    m = X.shape[0] - 2
    for a in range(3):
        K[a, a] = scale * X[1, 0]
        K[a, 3 + a] = scale * X[1, 1]
        for k in range(m):
            K[a, 6 + a * m + k] = scale * X[1, 2 + k]


@_inline
def _augmented_feedback(B: Arr, X: Arr, kappa: float, K: Arr) -> None:
    """``K = -kappa Bbar^T Lambda`` (3, n) from the full equation's ``X`` (n, n)."""
    n = X.shape[0]
    for a in range(3):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += B[k, a] * X[k, j]
            K[a, j] = -kappa * s


@_jit
def drone_gains(alpha: Arr, i: int, gains: GainArgs) -> int:
    """Gains of drone ``i`` (cache row) at ``alpha`` (phi,) into ``gains.memo.L[i]`` (phi,)
    and ``gains.memo.K[i]`` (3, 6+3m); ``memo.alpha_at[i]`` is the ``alpha`` they were last
    formed at.

    An ``alpha`` equal to ``alpha_at[i]`` reuses them: the same equations have the same
    solutions, and in the tail of a run ``alpha_i`` stops changing in floating point. With an
    isotropic nominal plant the controller equation splits into three identical axis
    equations. Returns :data:`OK`, :data:`OBSERVER_FAILED` or :data:`CONTROLLER_FAILED`.
    """
    memo = gains.memo
    phi = alpha.size
    alpha_at = memo.alpha_at
    same = True
    for k in range(phi):
        if alpha[k] != alpha_at[i, k]:  # NaN (never formed) is never equal
            same = False
    if same:
        return OK
    for k in range(phi):
        alpha_at[i, k] = np.nan  # not valid until both equations are solved
    nom, obs, ctrl = gains.nominal, gains.observer, gains.controller
    A, G, Q = np.empty((phi, phi)), np.empty((phi, phi)), np.empty((phi, phi))
    _observer_system(alpha, A, G, Q)
    X = obs.X[i]
    st = care_chord(A, G, Q, X, obs.Jinv[i], obs.fresh[i], obs.pack, gains.observer_chord)
    obs.fresh[i] = False
    if st != OK:
        return OBSERVER_FAILED
    for k in range(phi):
        memo.L[i, k] = X[k, 0]
    K = memo.K[i]
    K[:, :] = 0.0
    n = ctrl.X.shape[1]
    A, B, G, Q = np.empty((n, n)), np.empty((n, 3)), np.empty((n, n)), np.empty((n, n))
    if nom.isotropic:
        _axis_system(alpha, nom.e[i], nom.g[i], A, G, Q)
    else:
        _augmented_system(alpha, nom.E[i], nom.Gamma[i], A, B, G, Q)
    X = ctrl.X[i]
    st = care_chord(A, G, Q, X, ctrl.Jinv[i], ctrl.fresh[i], ctrl.pack, gains.controller_chord)
    ctrl.fresh[i] = False
    if st != OK:
        return CONTROLLER_FAILED
    if nom.isotropic:
        _axis_feedback(X, -nom.kappa[i] * nom.g[i], K)
    else:
        _augmented_feedback(B, X, nom.kappa[i], K)
    alpha_at[i, :] = alpha
    return OK


@_jit
def _innovations(
    i: int, alpha: Arr, zeta: Arr, alpha0: Arr, p0: Arr, graph: Neighbours, ia: Arr, ip: Arr
) -> None:
    """Drone ``i``'s ``sum_j a_ij (y_j - y_i) + a_i0 (y_0 - y_i)`` for ``alpha`` (N, phi) into
    ``ia`` (phi,) and for ``phat = zeta[:, 0]`` into ``ip`` (3,)
    (:meth:`core.graph.Graph.innovation`), as pairwise differences: the differences of
    nearly equal estimates keep their accuracy, which an adaptive integrator needs."""
    phi = ia.size
    ia[:] = 0.0
    ip[:] = 0.0
    for e in range(graph.ptr[i], graph.ptr[i + 1]):
        j, w = graph.idx[e], graph.w[e]
        for k in range(phi):
            ia[k] += w * (alpha[j, k] - alpha[i, k])
        for a in range(3):
            ip[a] += w * (zeta[j, 0, a] - zeta[i, 0, a])
    lw = graph.lead_w[i]
    if lw != 0.0:
        for k in range(phi):
            ia[k] += lw * (alpha0[k] - alpha[i, k])
        for a in range(3):
            ip[a] += lw * (p0[a] - zeta[i, 0, a])


@_jit
def _zoh_into(F: Arr, G: Arr, dt: float, Phi: Arr, Gam: Arr) -> None:
    """``Phi = expm(F dt)``, ``Gam = int_0^dt expm(F s) ds G`` (:func:`core.zoh.zoh`).

    Scaling and squaring with a Taylor series of the top block rows ``[Phi | Gam]`` of
    ``expm([[F, G], [0, 0]] dt)``; the degree is the smallest whose remainder is below
    ``2^-56`` relative for the scaled 1-norm (at most 14, as in :func:`core.zoh.expm_batched`).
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
    (:func:`core.law.controller_model`): ``Phi`` (m, m), ``Gam`` (m, 2), m = 2 phi + 1."""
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


@_inline
def _control(K: Arr, p: Arr, v: Arr, z: Arr, u: Arr) -> None:
    """``u = K1 (p, v) + K2 z`` with ``z`` (3, phi+1) axis by axis
    (:func:`core.controller.control`)."""
    m1 = z.shape[1]
    for a in range(3):
        acc = 0.0
        for k in range(3):
            acc += K[a, k] * p[k] + K[a, 3 + k] * v[k]
        for b in range(3):
            for k in range(m1):
                acc += K[a, 6 + b * m1 + k] * z[b, k]
        u[a] = acc


@_jit
def drone_tick(
    Phi: Arr,
    Gam: Arr,
    K: Arr,
    x: DroneState,
    ia: Arr,
    ip: Arr,
    law: DroneLaw,
    dt: float,
    u: Arr,
) -> None:
    """One controller period of one drone, in place: the per-drone sampled-data law.

    Applies ``u = K1 (p, v) + K2 z`` (into ``u`` (3,)), then advances ``x.alpha`` (phi,),
    ``x.zeta`` (phi, 3), ``x.z`` (3, phi+1) over ``dt`` with the innovations ``ia`` (phi,),
    ``ip`` (3,) held: ``alpha`` exactly, ``(zeta_a, z_a)`` by the drone's ZOH model
    ``Phi`` (m, m), ``Gam`` (m, 2) of :func:`drone_model` (the numpy reference is
    :func:`core.law.controller_tick`). Used by the sampled swarm engine for every drone and
    by the per-drone agent for its own.
    """
    alpha, zeta, z = x.alpha, x.zeta, x.z
    phi = alpha.size
    m1 = phi + 1
    m = 2 * phi + 1
    _control(K, x.p, x.v, z, u)
    s = np.empty((m, 3))  # s_a = (zeta[:, a], z[a, :]); inputs (c_a, w_a)
    cw = np.empty((2, 3))
    for a in range(3):
        for k in range(phi):
            s[k, a] = zeta[k, a]
        for k in range(m1):
            s[phi + k, a] = z[a, k]
        cw[0, a] = ip[a] + law.degree * zeta[0, a]  # sum_j a_ij phat_j + a_i0 p0
        cw[1, a] = x.p[a] - law.formation[a]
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
    d, mu_a = law.degree, law.mu_alpha
    step = (1.0 - np.exp(-mu_a * d * dt)) / d if d > 0.0 else mu_a * dt
    for k in range(phi):
        alpha[k] += step * ia[k]
