"""Whole-swarm loops (numba): the continuous right-hand side and one sampled-data tick.

Mirrors of the engines' numpy reference paths: :func:`swarm_rhs` of the continuous closed
loop (``core.law.drone_rates`` + ``core.plant.plant_rates`` for every drone),
:func:`swarm_refresh` and :func:`swarm_advance` of one controller period of the sampled
swarm (``engines.sampled.SampledSwarm`` with the reference backend). The ODE state ``y``
is laid out as ``engines.continuous.StateLayout``: ``(r0, p, v, alpha, zeta, z)``.
"""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np

from ._args import Arr, ContinuousLoop, DroneLaw, DroneState, GainArgs, SampledLoop, SwarmArrays
from .care import OK, RICCATI_FAILED
from .drone import _control, _innovations, drone_gains, drone_model, drone_tick

_jit = nb.njit(cache=True, nogil=True)
#: helpers that take a whole argument record: inlined, so that the record is not passed
#: (its arrays reference-counted) on every call
_inline = nb.njit(cache=True, nogil=True, inline="always")

#: :func:`swarm_rhs` status: the state blew up.
BLEW_UP = 2
#: Positions beyond this many metres count as a blown-up simulation.
BLOWUP_M = 1e9


@_jit
def gains_batch(alpha: Arr, index: Arr, gains: GainArgs, L: Arr, K: Arr, status: Arr) -> None:
    """:func:`drone_gains` for ``alpha`` (M, phi) at cache rows ``index`` (M,), copied out
    to ``L`` (M, phi), ``K`` (M, 3, 6+3m); ``status`` (M,) as :func:`drone_gains`."""
    memo = gains.memo
    for s in range(alpha.shape[0]):
        c = index[s]
        status[s] = drone_gains(alpha[s], c, gains)
        L[s] = memo.L[c]
        K[s] = memo.K[c]


@_inline
def _offsets(sw: ContinuousLoop) -> tuple[int, int, int, int, int]:
    """Start of ``p, v, alpha, zeta, z`` in ``y``."""
    N, q, phi = sw.n_drones, sw.q, sw.phi
    o_v = q + 3 * N
    o_a = o_v + 3 * N
    o_zeta = o_a + N * phi
    return q, o_v, o_a, o_zeta, o_zeta + N * phi * 3


@_inline
def _finite(y: Arr, start: int, stop: int) -> bool:
    for k in range(start, stop):
        if not np.isfinite(y[k]):
            return False
    return True


@_inline
def _blown_up(y: Arr, sw: ContinuousLoop, status: Arr) -> bool:
    """Marks ``status[i] = 1`` for the drones whose state is non-finite or beyond
    :data:`BLOWUP_M`; true if any did or the leader's state is non-finite."""
    N, phi, m = sw.n_drones, sw.phi, sw.phi + 1
    o_p, o_v, o_a, o_zeta, o_z = _offsets(sw)
    status[:] = 0
    bad = not _finite(y, 0, sw.q)
    for i in range(N):
        blown = False
        for k in range(3):
            if not abs(y[o_p + 3 * i + k]) < BLOWUP_M:
                blown = True
        blown |= not _finite(y, o_v + 3 * i, o_v + 3 * i + 3)
        blown |= not _finite(y, o_a + i * phi, o_a + (i + 1) * phi)
        blown |= not _finite(y, o_zeta + i * phi * 3, o_zeta + (i + 1) * phi * 3)
        blown |= not _finite(y, o_z + i * 3 * m, o_z + (i + 1) * 3 * m)
        if blown:
            status[i] = 1
            bad = True
    return bad


@_inline
def _leader(y: Arr, dy: Arr, sw: ContinuousLoop) -> Arr:
    """``r0' = S0 r0`` into ``dy``; returns ``p0 = W0 r0`` (3,)."""
    q = sw.q
    p0 = np.zeros(3)
    for a in range(3):
        s = 0.0
        for k in range(q):
            s += sw.W0[a, k] * y[k]
        p0[a] = s
    for k in range(q):
        s = 0.0
        for c in range(q):
            s += sw.S0[k, c] * y[c]
        dy[k] = s
    return p0


@_inline
def _observer_rates(
    i: int, alpha: Arr, zeta: Arr, L: Arr, ia: Arr, ip: Arr, sw: ContinuousLoop, dy: Arr
) -> None:
    """``alpha' = mu_a innovation``, ``zeta' = S_i zeta + mu_z L innovation^T`` of drone ``i``."""
    phi = sw.phi
    o_a, o_zeta = _offsets(sw)[2:4]
    for k in range(phi):
        dy[o_a + i * phi + k] = sw.mu_alpha[i] * ia[k]
    zo = o_zeta + i * phi * 3
    for a in range(3):
        for k in range(phi - 1):
            dy[zo + 3 * k + a] = zeta[i, k + 1, a]
        s = 0.0
        for k in range(phi):
            s -= alpha[i, phi - 1 - k] * zeta[i, k, a]
        dy[zo + 3 * (phi - 1) + a] = s
        for k in range(phi):
            dy[zo + 3 * k + a] += sw.mu_zeta[i] * L[k] * ip[a]


@_inline
def _internal_model_rates(
    i: int, alpha: Arr, zeta: Arr, pi: Arr, zi: Arr, sw: ContinuousLoop, dy: Arr
) -> None:
    """``z_a' = g_i1 z_a + e_m ehat_a`` of drone ``i``, ``g_i1 = companion((alpha_i, 0))``."""
    phi, m = sw.phi, sw.phi + 1
    zo = _offsets(sw)[4] + i * 3 * m
    for a in range(3):
        if sw.freeze_z:
            for k in range(m):
                dy[zo + a * m + k] = 0.0
            continue
        for k in range(m - 1):
            dy[zo + a * m + k] = zi[a, k + 1]
        s = 0.0
        for k in range(1, m):  # companion((alpha, 0)): last row (0, -a_phi, ..., -a_1)
            s -= alpha[i, phi - k] * zi[a, k]
        dy[zo + a * m + m - 1] = s + pi[a] - zeta[i, 0, a] - sw.formation[i, a]


@_jit
def swarm_rhs(y: Arr, dy: Arr, sw: ContinuousLoop, gains: GainArgs, status: Arr) -> int:
    """Right-hand side of the whole swarm (``engines.continuous.closed_loop_rhs``) into ``dy``.

    Returns :data:`OK`, :data:`RICCATI_FAILED` (``status[i]`` says which equation of drone
    ``i`` failed, as :func:`drone_gains`) or :data:`BLEW_UP` (``status[i] = 1`` for the drones
    concerned, or all zero for the leader).
    """
    if _blown_up(y, sw, status):
        return BLEW_UP
    N, phi, m = sw.n_drones, sw.phi, sw.phi + 1
    o_p, o_v, o_a, o_zeta, o_z = _offsets(sw)
    p0 = _leader(y, dy, sw)
    alpha = y[o_a : o_a + N * phi].reshape((N, phi))
    zeta = y[o_zeta : o_zeta + N * phi * 3].reshape((N, phi, 3))
    failed = False
    ia = np.empty(phi)
    ip = np.empty(3)
    u = np.empty(3)
    for i in range(N):
        st = drone_gains(alpha[i], i, gains)
        if st != OK:
            status[i] = st
            failed = True
            continue
        _innovations(i, alpha, zeta, sw.alpha0, p0, sw.graph, ia, ip)
        pi = y[o_p + 3 * i : o_p + 3 * i + 3]
        vi = y[o_v + 3 * i : o_v + 3 * i + 3]
        zi = y[o_z + i * 3 * m : o_z + (i + 1) * 3 * m].reshape((3, m))
        _control(gains.memo.K[i], pi, vi, zi, u)
        for a in range(3):  # plant: p' = v, v' = E v + Gamma u (true matrices)
            dy[o_p + 3 * i + a] = vi[a]
            s = 0.0
            for k in range(3):
                s += sw.E[i, a, k] * vi[k] + sw.Gamma[i, a, k] * u[k]
            dy[o_v + 3 * i + a] = s
        _observer_rates(i, alpha, zeta, gains.memo.L[i], ia, ip, sw, dy)
        _internal_model_rates(i, alpha, zeta, pi, zi, sw, dy)
    return RICCATI_FAILED if failed else OK


@_inline
def _moved(alpha: Arr, ref: Arr, tol: float) -> bool:
    """``alpha`` moved from ``ref`` by more than ``tol`` relative (0: any change)."""
    big, diff = 1.0, 0.0
    for k in range(alpha.size):
        big = max(big, abs(ref[k]))
        diff = max(diff, abs(alpha[k] - ref[k]))
    return diff > tol * big if tol > 0.0 else diff > 0.0


@_jit
def swarm_refresh(
    alpha: Arr, tol: float, models: Any, sw: SampledLoop, gains: GainArgs, status: Arr
) -> int:
    """Re-form gains and ZOH models of the drones whose ``alpha`` (N, phi) moved more than
    ``tol`` (relative, against ``models.alpha``; 0: any change; negative: all drones) since
    they were formed (``engines.sampled.SampledSwarm``).

    ``models`` is a ``core.law.ControllerModel`` of stacked arrays ``alpha`` (N, phi),
    ``L`` (N, phi), ``K`` (N, 3, 6+3(phi+1)), ``Phi`` (N, m, m), ``Gam`` (N, m, 2), updated in
    place. Returns how many drones were refreshed, or ``-1`` when a Riccati iteration failed
    (``status[i]`` as :func:`drone_gains`).
    """
    memo = gains.memo
    count = 0
    failed = False
    for i in range(alpha.shape[0]):
        if tol >= 0.0 and not _moved(alpha[i], models.alpha[i], tol):
            continue
        st = drone_gains(alpha[i], i, gains)
        status[i] = st
        if st != OK:
            failed = True
            continue
        drone_model(
            alpha[i], memo.L[i], sw.degree[i], sw.mu_zeta[i], sw.dt, models.Phi[i], models.Gam[i]
        )
        models.L[i] = memo.L[i]
        models.K[i] = memo.K[i]
        models.alpha[i] = alpha[i]
        count += 1
    return -1 if failed else count


@_jit
def swarm_advance(x: SwarmArrays, models: Any, sw: SampledLoop, u: Arr) -> None:
    """One controller period of every drone, in place (``engines.sampled.SampledSwarm.step``).

    Innovations are formed from this tick's values before anyone moves; each drone then
    runs :func:`drone_tick` with its ``models`` row (``u`` (N, 3) receives the applied
    controls) and its true plant moves by the exact ZOH transition; the leader too.
    """
    N, phi = x.alpha.shape
    r0 = x.r0
    p0 = np.zeros(3)
    for a in range(3):
        for k in range(r0.size):
            p0[a] += sw.W0[a, k] * r0[k]
    ia = np.empty((N, phi))
    ip = np.empty((N, 3))
    for i in range(N):
        _innovations(i, x.alpha, x.zeta, sw.alpha0, p0, sw.graph, ia[i], ip[i])
    s = np.empty(6)
    for i in range(N):
        for a in range(3):
            s[a] = x.p[i, a]
            s[3 + a] = x.v[i, a]
        drone = DroneState(x.p[i], x.v[i], x.alpha[i], x.zeta[i], x.z[i])
        law = DroneLaw(sw.degree[i], sw.mu_alpha[i], sw.formation[i])
        drone_tick(models.Phi[i], models.Gam[i], models.K[i], drone, ia[i], ip[i], law, sw.dt, u[i])
        for r in range(6):
            acc = 0.0
            for c in range(6):
                acc += sw.plant_Phi[i, r, c] * s[c]
            for c in range(3):
                acc += sw.plant_Gam[i, r, c] * u[i, c]
            if r < 3:
                x.p[i, r] = acc
            else:
                x.v[i, r - 3] = acc
    r_next = np.zeros(r0.size)
    for k in range(r0.size):
        for c in range(r0.size):
            r_next[k] += sw.leader_Phi[k, c] * r0[c]
    r0[:] = r_next
