"""The Jacobian of the continuous closed loop with the gains frozen (numba), for implicit
integrators.

:func:`swarm_jacobian` writes ``d f / d y`` of :func:`kernels.swarm_rhs` as a list of
``(row, column, value)`` entries, drone by drone, in an order that depends only on the
scenario's structure (graph, leader weights, sizes), never on the state: the pattern is
fixed, and the engine builds the sparse matrix's index arrays once
(``engines.continuous.closed_loop_jacobian``). An entry may repeat a ``(row, column)``;
repeats add.

What is frozen and what is differentiated: each drone's gains ``L_i, K_i`` are those of
its current ``alpha_i`` (the Riccati solutions at the point, as :func:`swarm_rhs` uses them)
but held constant: ``dL_i/dalpha_i`` and ``dK_i/dalpha_i`` are dropped, because the
Riccati solutions' derivatives would cost far more than they help Newton's iteration
(``alpha_i`` moves slowly and only through the consensus). Everything else is exact: the
plant ``(E_i, Gamma_i)``, the control ``K_i (p_i, v_i, z_i)``, the consensus terms, the
leader ``S0`` and ``W0``, and the bilinear terms of the companion matrices, ``d/dalpha_i``
of ``S_i(alpha_i) zeta_i`` and of ``g_i1(alpha_i) z_i``. With an actuator limit the
saturation is differentiated on its current piece (clipped axes have zero derivative; a
norm limit ``limit u/|u|`` has ``limit/|u| (I - u u^T/|u|^2)``), and a drone whose
internal model is held (``freeze_z``, or conditional integration while clipped) has
zero ``z'`` rows.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ._args import Arr, ContinuousLoop, GainArgs
from .care import OK, RICCATI_FAILED
from .drone import control_row, drone_gains_in, gain_work
from .swarm import _offsets

_jit = nb.njit(cache=True, nogil=True)
_inline = nb.njit(cache=True, nogil=True, inline="always")


@_inline
def _drone_entries(i: int, sw: ContinuousLoop) -> int:
    """How many entries :func:`swarm_jacobian` writes for drone ``i``."""
    phi, m, q = sw.phi, sw.phi + 1, sw.q
    edges = sw.graph.ptr[i + 1] - sw.graph.ptr[i]
    lead = sw.graph.lead_w[i] != 0.0
    plant = 3 + 3 * (6 + 3 * m)
    alpha = phi + edges * phi
    zeta = 3 * ((phi - 1) + 3 * phi + edges * phi + (phi * q if lead else 0))
    z = 3 * (2 * (m - 1) + phi + 2)
    return plant + alpha + zeta + z


@_jit
def jacobian_starts(sw: ContinuousLoop) -> Arr:
    """``start`` (N+1,): drone ``i``'s entries of :func:`swarm_jacobian` are
    ``start[i]:start[i+1]``; the leader's ``q^2`` come first."""
    N = sw.n_drones
    start = np.empty(N + 1, dtype=np.int64)
    start[0] = sw.q * sw.q
    for i in range(N):
        start[i + 1] = start[i] + _drone_entries(i, sw)
    return start


@_inline
def _put(rows: Arr, cols: Arr, vals: Arr, k: int, r: int, c: int, v: float) -> int:
    rows[k] = r
    cols[k] = c
    vals[k] = v
    return k + 1


@_inline
def _input_derivative(u: Arr, limit: float, axis: bool, D: Arr) -> bool:
    """``D = d sat(u) / du`` (3, 3) of ``kernels.swarm._saturate`` at ``u`` (before it is
    saturated); true if ``u`` is beyond the limit (what ``_saturate`` returns)."""
    D[:, :] = 0.0
    for a in range(3):
        D[a, a] = 1.0
    if not limit < np.inf:
        return False
    if axis:
        clipped = False
        for a in range(3):
            if abs(u[a]) > limit:
                clipped = True
                D[a, a] = 0.0
        return clipped
    norm = np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    if not norm > limit:
        return False
    s = limit / norm
    for a in range(3):
        for b in range(3):
            D[a, b] = s * ((1.0 if a == b else 0.0) - u[a] * u[b] / (norm * norm))
    return True


@_jit
def swarm_jacobian(
    y: Arr,
    sw: ContinuousLoop,
    gains: GainArgs,
    status: Arr,
    start: Arr,
    rows: Arr,
    cols: Arr,
    vals: Arr,
    lo: int,
    hi: int,
) -> int:
    """The frozen-gain Jacobian of :func:`kernels.swarm_rhs` at ``y`` as entries
    ``(rows[k], cols[k], vals[k])`` (the module's docstring says what is frozen): drone
    ``i``'s at ``start[i]:start[i+1]`` (:func:`jacobian_starts`) for ``lo <= i < hi``, and the
    leader's ``d r0'/d r0 = S0`` at ``0:q^2`` when ``lo == 0``.

    Each drone writes only its own entries, gain cache rows and ``status[i]``: disjoint
    ranges may run in parallel threads. Returns :data:`OK` or :data:`RICCATI_FAILED`
    (``status[i]`` as :func:`drone_gains`).
    """
    N, q, phi, m = sw.n_drones, sw.q, sw.phi, sw.phi + 1
    o_p, o_v, o_a, o_zeta, o_z = _offsets(N, q, phi)
    if lo == 0:
        k = 0
        for r in range(q):
            for c in range(q):
                k = _put(rows, cols, vals, k, r, c, sw.S0[r, c])
    alpha = y[o_a : o_a + N * phi].reshape((N, phi))
    zeta = y[o_zeta : o_zeta + N * phi * 3].reshape((N, phi, 3))
    P, V = y[o_p : o_p + 3 * N].reshape((N, 3)), y[o_v : o_v + 3 * N].reshape((N, 3))
    Z = y[o_z : o_z + N * 3 * m].reshape((N, 3, m))
    L, K = gains.memo.L, gains.memo.K
    graph = sw.graph
    failed = False
    ub = np.empty((1, 3))
    u = ub[0]
    D = np.empty((3, 3))
    M = np.empty((3, 3))
    work = gain_work(phi, gains.controller.X.shape[1])
    for i in range(lo, hi):
        st = drone_gains_in(alpha[i], i, gains, work, False)
        status[i] = st
        if st != OK:
            failed = True
            continue
        ip, iv, ia = o_p + 3 * i, o_v + 3 * i, o_a + i * phi
        iz, izz = o_zeta + i * phi * 3, o_z + i * 3 * m
        zi = y[izz : izz + 3 * m].reshape((3, m))
        Ki = K[i]
        control_row(i, K, P, V, Z, ub, 0)
        clipped = _input_derivative(u, sw.u_max[i], sw.limit_axis, D)
        held = sw.freeze_z or (sw.conditional and clipped)
        for a in range(3):  # M = Gamma_i D: v' = E v + M (K1 (p, v) + K2 z) locally
            for b in range(3):
                s = 0.0
                for c in range(3):
                    s += sw.Gamma[i, a, c] * D[c, b]
                M[a, b] = s
        k = start[i]
        for a in range(3):  # p' = v
            k = _put(rows, cols, vals, k, ip + a, iv + a, 1.0)
        n_x = 6 + 3 * m
        for a in range(3):  # v' rows: columns (p, v, z) of the drone
            for c in range(n_x):
                s = 0.0
                for b in range(3):
                    s += M[a, b] * Ki[b, c]
                if c < 3:
                    col = ip + c
                elif c < 6:
                    col = iv + c - 3
                    s += sw.E[i, a, c - 3]
                else:
                    col = izz + c - 6
                k = _put(rows, cols, vals, k, iv + a, col, s)
        lw = graph.lead_w[i]
        degree = lw
        for e in range(graph.ptr[i], graph.ptr[i + 1]):
            degree += graph.w[e]
        mu_a, mu_z = sw.mu_alpha[i], sw.mu_zeta[i]
        for c in range(phi):  # alpha' = mu_a (sum_j a_ij (alpha_j - alpha_i) + ...)
            k = _put(rows, cols, vals, k, ia + c, ia + c, -mu_a * degree)
        for e in range(graph.ptr[i], graph.ptr[i + 1]):
            ja = o_a + graph.idx[e] * phi
            for c in range(phi):
                k = _put(rows, cols, vals, k, ia + c, ja + c, mu_a * graph.w[e])
        for a in range(3):  # zeta_a' = S_i(alpha_i) zeta_a + mu_z L_i ip_a
            for c in range(phi - 1):
                k = _put(rows, cols, vals, k, iz + 3 * c + a, iz + 3 * (c + 1) + a, 1.0)
            last = iz + 3 * (phi - 1) + a
            for c in range(phi):
                k = _put(rows, cols, vals, k, last, iz + 3 * c + a, -alpha[i, phi - 1 - c])
            for c in range(phi):  # the bilinear term: d/dalpha_i[c]
                k = _put(rows, cols, vals, k, last, ia + c, -zeta[i, phi - 1 - c, a])
            for c in range(phi):  # the innovation of phat: own estimate
                k = _put(rows, cols, vals, k, iz + 3 * c + a, iz + a, -mu_z * L[i, c] * degree)
            for e in range(graph.ptr[i], graph.ptr[i + 1]):
                jz = o_zeta + graph.idx[e] * phi * 3 + a
                for c in range(phi):
                    g = mu_z * L[i, c] * graph.w[e]
                    k = _put(rows, cols, vals, k, iz + 3 * c + a, jz, g)
            if lw != 0.0:  # the leader's p0 = W0 r0
                for c in range(phi):
                    for r in range(q):
                        g = mu_z * L[i, c] * lw * sw.W0[a, r]
                        k = _put(rows, cols, vals, k, iz + 3 * c + a, r, g)
        on = 0.0 if held else 1.0
        for a in range(3):  # z_a' = g_i1(alpha_i) z_a + e_m (p_a - zeta_0a - pf_a)
            za = izz + a * m
            for c in range(m - 1):
                k = _put(rows, cols, vals, k, za + c, za + c + 1, on)
            last = za + m - 1
            for c in range(1, m):
                k = _put(rows, cols, vals, k, last, za + c, -on * alpha[i, phi - c])
            for c in range(phi):  # the bilinear term: d/dalpha_i[c]
                k = _put(rows, cols, vals, k, last, ia + c, -on * zi[a, phi - c])
            k = _put(rows, cols, vals, k, last, ip + a, on)
            k = _put(rows, cols, vals, k, last, iz + a, -on)
    return RICCATI_FAILED if failed else OK
