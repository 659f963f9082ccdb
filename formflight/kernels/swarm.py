"""Whole-swarm loops (numba): the continuous right-hand side and one sampled-data tick.

Mirrors of the engines' numpy reference paths: :func:`swarm_rhs` of the continuous closed
loop (``core.law.drone_rates`` + ``core.plant.plant_rates`` for every drone),
:func:`swarm_refresh`, :func:`swarm_innovations` / :func:`swarm_held_innovations`,
:func:`swarm_drones` and :func:`swarm_leader` of one controller period of the sampled
swarm (``engines.sampled.SampledSwarm`` with the reference backend). The ODE state ``y``
is laid out as ``engines.continuous.StateLayout``: ``(r0, p, v, alpha, zeta, z)``.
"""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np

from ._args import (
    Arr,
    ContinuousLoop,
    DroneRows,
    GainArgs,
    HeldInputs,
    LawRows,
    Neighbours,
    SampledLoop,
    SwarmArrays,
)
from .care import OK, RICCATI_FAILED
from .drone import (
    _innovations,
    control_row,
    drone_gains_in,
    gain_work,
    tick_row,
)
from .drone_zoh import drone_model_in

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
    to ``L`` (M, phi), ``K`` (M, 3, 6+3m); ``status`` (M,) as :func:`drone_gains`. Each
    drone's iterations start from its solutions predicted along its ``alpha``'s path, as
    :func:`swarm_refresh`'s do: a drone process forming its gains (``CompiledGains``) gets
    the sampled engine's numbers bit for bit."""
    memo = gains.memo
    work = gain_work(alpha.shape[1], gains.controller.X.shape[1])
    for s in range(alpha.shape[0]):
        c = index[s]
        status[s] = drone_gains_in(alpha[s], c, gains, work, True)
        L[s] = memo.L[c]
        K[s] = memo.K[c]


@_inline
def _offsets(N: int, q: int, phi: int) -> tuple[int, int, int, int, int]:
    """Start of ``p, v, alpha, zeta, z`` in ``y``."""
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
def _blown_up(y: Arr, N: int, q: int, phi: int, status: Arr, lo: int, hi: int) -> bool:
    """Marks ``status[i] = 1`` for the drones ``lo <= i < hi`` whose state is non-finite or
    beyond :data:`BLOWUP_M` (``status[i] = 0`` for the others of the range); true if any
    did or the leader's state is non-finite."""
    m = phi + 1
    o_p, o_v, o_a, o_zeta, o_z = _offsets(N, q, phi)
    bad = not _finite(y, 0, q)
    for i in range(lo, hi):
        status[i] = 0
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
def _leader(y: Arr, dy: Arr, S0: Arr, W0: Arr, rates: bool) -> Arr:
    """``p0 = W0 r0`` (3,); with ``rates``, also ``r0' = S0 r0`` into ``dy``."""
    q = S0.shape[0]
    p0 = np.zeros(3)
    for a in range(3):
        s = 0.0
        for k in range(q):
            s += W0[a, k] * y[k]
        p0[a] = s
    if not rates:
        return p0
    for k in range(q):
        s = 0.0
        for c in range(q):
            s += S0[k, c] * y[c]
        dy[k] = s
    return p0


@_inline
def _observer_rates(alpha: Arr, zeta: Arr, L: Arr, ip: Arr, mu_z: float, out: Arr) -> None:
    """One drone's ``zeta' = S_i zeta + mu_z L innovation^T`` into ``out``, its ``zeta'``
    block of ``dy`` (3 phi,)."""
    phi = alpha.size
    for a in range(3):
        for k in range(phi - 1):
            out[3 * k + a] = zeta[k + 1, a]
        s = 0.0
        for k in range(phi):
            s -= alpha[phi - 1 - k] * zeta[k, a]
        out[3 * (phi - 1) + a] = s
        for k in range(phi):
            out[3 * k + a] += mu_z * L[k] * ip[a]


@_inline
def _internal_model_rates(
    alpha: Arr, zeta: Arr, p: Arr, z: Arr, pf: Arr, freeze: bool, out: Arr
) -> None:
    """One drone's ``z_a' = g_i1 z_a + e_m ehat_a``, ``g_i1 = companion((alpha_i, 0))``, into
    ``out`` (3, phi+1) (zero when ``freeze``)."""
    phi, m = alpha.size, alpha.size + 1
    for a in range(3):
        if freeze:
            for k in range(m):
                out[a, k] = 0.0
            continue
        for k in range(m - 1):
            out[a, k] = z[a, k + 1]
        s = 0.0
        for k in range(1, m):  # companion((alpha, 0)): last row (0, -a_phi, ..., -a_1)
            s -= alpha[phi - k] * z[a, k]
        out[a, m - 1] = s + p[a] - zeta[0, a] - pf[a]


@_inline
def _saturate(u: Arr, limit: float, axis: bool) -> bool:
    """``u`` (3,) within ``limit``, in place (``plants.Actuation.saturate`` of one drone):
    each component clipped (``axis``) or the vector scaled to norm ``limit``, its direction
    kept; true if ``u`` was beyond the limit."""
    if axis:
        clipped = False
        for a in range(3):
            if abs(u[a]) > limit:
                clipped = True
                u[a] = limit if u[a] > 0.0 else -limit
        return clipped
    norm = np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    if not norm > limit:
        return False
    scale = limit / norm
    for a in range(3):
        u[a] *= scale
    return True


@_jit
def swarm_rhs(
    y: Arr, dy: Arr, sw: ContinuousLoop, gains: GainArgs, status: Arr, lo: int, hi: int
) -> int:
    """Right-hand side of the whole swarm (``engines.continuous.closed_loop_rhs``) into ``dy``:
    the rows of drones ``lo <= i < hi``, and the leader's when ``lo == 0``.

    Each drone reads the state ``y`` and writes only its own rows of ``dy``, its gain cache
    rows and ``status[i]``: disjoint ranges may run in parallel threads, with the numbers
    of one call over ``0..N`` bit for bit.

    A drone with a finite ``sw.u_max[i]`` gets its command saturated before the plant
    (:func:`_saturate`), and with ``sw.conditional`` its ``z' = 0`` while the command is
    beyond the limit (conditional integration); an unlimited drone takes the plain path.

    Returns :data:`OK`, :data:`RICCATI_FAILED` (``status[i]`` says which equation of drone
    ``i`` failed, as :func:`drone_gains`) or :data:`BLEW_UP` (checked before any gains:
    ``status[i] = 1`` for the range's drones concerned, or all zero for the leader).
    """
    N, phi, m = sw.n_drones, sw.phi, sw.phi + 1
    if _blown_up(y, N, sw.q, phi, status, lo, hi):
        return BLEW_UP
    o_p, o_v, o_a, o_zeta, o_z = _offsets(N, sw.q, phi)
    p0 = _leader(y, dy, sw.S0, sw.W0, lo == 0)
    alpha = y[o_a : o_a + N * phi].reshape((N, phi))
    zeta = y[o_zeta : o_zeta + N * phi * 3].reshape((N, phi, 3))
    P, V = y[o_p : o_p + 3 * N].reshape((N, 3)), y[o_v : o_v + 3 * N].reshape((N, 3))
    Z = y[o_z : o_z + N * 3 * m].reshape((N, 3, m))
    E, Gam, pf, mu_a, mu_z = sw.E, sw.Gamma, sw.formation, sw.mu_alpha, sw.mu_zeta
    L, K = gains.memo.L, gains.memo.K
    graph, alpha0 = sw.graph, sw.alpha0
    u_max = sw.u_max
    failed = False
    ia = np.empty((1, phi))
    ip = np.empty((1, 3))
    ub = np.empty((1, 3))
    u = ub[0]
    work = gain_work(phi, gains.controller.X.shape[1])
    for i in range(lo, hi):
        st = drone_gains_in(alpha[i], i, gains, work, False)
        if st != OK:
            status[i] = st
            failed = True
            continue
        _innovations(i, alpha, zeta, alpha0, p0, graph, ia, ip, 0)
        pi = y[o_p + 3 * i : o_p + 3 * i + 3]
        vi = y[o_v + 3 * i : o_v + 3 * i + 3]
        zi = y[o_z + i * 3 * m : o_z + (i + 1) * 3 * m].reshape((3, m))
        control_row(i, K, P, V, Z, ub, 0)
        freeze = sw.freeze_z
        if u_max[i] < np.inf:  # actuator limit: the plant gets the saturated command
            clipped = _saturate(u, u_max[i], sw.limit_axis)
            freeze = freeze or (sw.conditional and clipped)
        for a in range(3):  # plant: p' = v, v' = E v + Gamma u (true matrices)
            dy[o_p + 3 * i + a] = vi[a]
            s = 0.0
            for k in range(3):
                s += E[i, a, k] * vi[k] + Gam[i, a, k] * u[k]
            dy[o_v + 3 * i + a] = s
        for k in range(phi):  # observer: alpha' = mu_a innovation
            dy[o_a + i * phi + k] = mu_a[i] * ia[0, k]
        _observer_rates(alpha[i], zeta[i], L[i], ip[0], mu_z[i], dy[o_zeta + i * phi * 3 :])
        dz = dy[o_z + i * 3 * m : o_z + (i + 1) * 3 * m].reshape((3, m))
        _internal_model_rates(alpha[i], zeta[i], pi, zi, pf[i], freeze, dz)
    return RICCATI_FAILED if failed else OK


@_inline
def _moved(alpha: Arr, ref: Arr, i: int, tol: float) -> bool:
    """Row ``i`` of ``alpha`` moved from that of ``ref`` by more than ``tol`` relative (0: any
    change); the mirror of :func:`core.law.gains_moved`."""
    big, diff = 1.0, 0.0
    for k in range(alpha.shape[1]):
        big = max(big, abs(ref[i, k]))
        diff = max(diff, abs(alpha[i, k] - ref[i, k]))
    return diff > tol * big if tol > 0.0 else diff > 0.0


@_jit
def swarm_moved(alpha: Arr, tol: float, ref: Arr, moved: Arr, status: Arr) -> int:
    """The drones whose ``alpha`` (N, phi) moved more than ``tol`` (relative, against ``ref``
    (N, phi), the ``alpha`` their gains were formed at; 0: any change; negative: every
    drone) into ``moved`` (N,) in increasing order; returns how many. Sets ``status`` (N,)
    to OK: :func:`swarm_refresh` then marks the failures."""
    count = 0
    for i in range(alpha.shape[0]):
        status[i] = OK
        if tol < 0.0 or _moved(alpha, ref, i, tol):
            moved[count] = i
            count += 1
    return count


@_jit
def swarm_refresh(
    alpha: Arr,
    moved: Arr,
    models: Any,
    sw: SampledLoop,
    gains: GainArgs,
    status: Arr,
    lo: int,
    hi: int,
) -> int:
    """Re-form gains and ZOH models of the drones ``moved[lo:hi]`` (:func:`swarm_moved`) at
    their ``alpha`` (N, phi) (``engines.sampled.SampledSwarm``).

    ``models`` is a ``core.law.ControllerModel`` of stacked arrays ``alpha`` (N, phi),
    ``L`` (N, phi), ``K`` (N, 3, 6+3(phi+1)), ``Phi`` (N, m, m), ``Gam`` (N, m, 2), updated in
    place. Returns how many drones were refreshed, or ``-1`` when a Riccati iteration failed
    (``status`` (N,) as :func:`drone_gains` for those drones). Each drone's work reads and
    writes its own rows only: disjoint parts of ``moved`` may run in parallel threads, and
    cutting the moved drones (not all drones) into equal parts balances the threads' work.
    """
    memo = gains.memo
    count = 0
    failed = False
    work = gain_work(alpha.shape[1], gains.controller.X.shape[1])
    for t in range(lo, hi):
        i = moved[t]
        st = drone_gains_in(alpha[i], i, gains, work, True)
        status[i] = st
        if st != OK:
            failed = True
            continue
        drone_model_in(
            alpha[i],
            memo.L[i],
            sw.degree[i],
            sw.mu_zeta[i],
            sw.dt,
            models.Phi[i],
            models.Gam[i],
            work,
        )
        models.L[i] = memo.L[i]
        models.K[i] = memo.K[i]
        models.alpha[i] = alpha[i]
        count += 1
    return -1 if failed else count


@_inline
def _leader_output(r0: Arr, W0: Arr) -> Arr:
    p0 = np.zeros(3)
    for a in range(3):
        for k in range(r0.size):
            p0[a] += W0[a, k] * r0[k]
    return p0


@_jit
def swarm_drones(
    x: SwarmArrays, models: Any, sw: SampledLoop, ia: Arr, ip: Arr, u: Arr, lo: int, hi: int
) -> None:
    """Drones ``lo <= i < hi``: :func:`tick_row` with innovations ``ia`` (N, phi), ``ip``
    (N, 3), then the true plant by the exact ZOH transition ``sw.plant_Phi``, a double
    integrator's ``[[I, P12], [0, P22]]`` (``u`` (N, 3) receives the applied controls).
    Each drone reads and writes its own rows only: disjoint ranges may run in parallel
    threads."""
    phi = x.alpha.shape[1]
    s = np.empty(6)
    acc = np.empty(6)
    scratch = np.empty((2 * phi + 3, 3))
    law = LawRows(sw.degree, sw.mu_alpha, sw.mu_zeta, sw.formation)
    rows = DroneRows(x.p, x.v, x.alpha, x.zeta, x.z)
    p, v, P, G = x.p, x.v, sw.plant_Phi, sw.plant_Gam
    Phi, Gam, K = models.Phi, models.Gam, models.K
    for i in range(lo, hi):
        for a in range(3):
            s[a] = p[i, a]
            s[3 + a] = v[i, a]
        tick_row(i, Phi, Gam, K, rows, ia, ip, law, sw.dt, u, scratch)
        # the six rows' sums side by side, each in its own order; P = [[I, P12], [0, P22]]
        # (a double integrator's transition, exactly): its first three columns add p
        for r in range(3):
            acc[r] = s[r]
            acc[3 + r] = 0.0
        for c in range(3, 6):
            for r in range(6):
                acc[r] += P[i, r, c] * s[c]
        for c in range(3):
            for r in range(6):
                acc[r] += G[i, r, c] * u[i, c]
        for r in range(3):
            p[i, r] = acc[r]
            v[i, r] = acc[3 + r]


@_jit
def swarm_control(x: SwarmArrays, models: Any, u: Arr, lo: int, hi: int) -> None:
    """The controls ``u`` (N, 3) the drones ``lo <= i < hi`` apply now (``control_row``,
    the numbers :func:`swarm_drones` applies at the next tick bit for bit): what the
    sampled engine records. Rows are independent: disjoint ranges may run in parallel."""
    for i in range(lo, hi):
        control_row(i, models.K, x.p, x.v, x.z, u, i)


@_jit
def swarm_leader(x: SwarmArrays, sw: SampledLoop) -> None:
    """The leader's exact step ``r0 <- leader_Phi r0``, in place (after the drones)."""
    r0 = x.r0
    r_next = np.zeros(r0.size)
    for k in range(r0.size):
        for c in range(r0.size):
            r_next[k] += sw.leader_Phi[k, c] * r0[c]
    r0[:] = r_next


@_jit
def swarm_innovations(x: SwarmArrays, sw: SampledLoop, ia: Arr, ip: Arr, lo: int, hi: int) -> None:
    """The consensus terms of drones ``lo <= i < hi`` into ``ia`` (N, phi), ``ip`` (N, 3),
    from this tick's values (before anyone moves)."""
    p0 = _leader_output(x.r0, sw.W0)
    alpha, zeta, graph, alpha0 = x.alpha, x.zeta, sw.graph, sw.alpha0
    for i in range(lo, hi):
        _innovations(i, alpha, zeta, alpha0, p0, graph, ia, ip, i)


@_inline
def _held_innovations(
    i: int, alpha: Arr, zeta: Arr, held: HeldInputs, graph: Neighbours, ia: Arr, ip: Arr
) -> None:
    """Drone ``i``'s consensus terms from what it received (:class:`HeldInputs`) into row
    ``i`` of ``ia`` (N, phi), ``ip`` (N, 3), in the order of :func:`_innovations` (the same
    numbers when every value is fresh)."""
    phi = alpha.shape[1]
    for k in range(phi):
        ia[i, k] = 0.0
    for a in range(3):
        ip[i, a] = 0.0
    for e in range(graph.ptr[i], graph.ptr[i + 1]):
        if not held.heard[e]:
            continue
        w = graph.w[e]
        for k in range(phi):
            ia[i, k] += w * (held.alpha[e, k] - alpha[i, k])
        for a in range(3):
            ip[i, a] += w * (held.p_hat[e, a] - zeta[i, 0, a])
    lw = graph.lead_w[i]
    if lw != 0.0 and held.lead_heard[i]:
        for k in range(phi):
            ia[i, k] += lw * (held.lead_alpha[i, k] - alpha[i, k])
        for a in range(3):
            ip[i, a] += lw * (held.lead_p[i, a] - zeta[i, 0, a])


@_jit
def swarm_held_innovations(
    x: SwarmArrays, sw: SampledLoop, held: HeldInputs, ia: Arr, ip: Arr, lo: int, hi: int
) -> None:
    """:func:`swarm_innovations` from the in-neighbours' values as received over an
    unreliable network (``engines.links.NetworkLayer``): per edge of ``sw.graph`` and per
    drone for the leader (:class:`HeldInputs`)."""
    for i in range(lo, hi):
        _held_innovations(i, x.alpha, x.zeta, held, sw.graph, ia, ip)
