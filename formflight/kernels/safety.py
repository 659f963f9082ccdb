"""The barrier safety filter, compiled (numba): the mirror of
:mod:`formflight.safety.barrier`, one drone at a time.

:func:`sensed_neighbours` finds, for every drone, the drones within the sensing radius
through a hashed uniform grid of cells as wide as the radius (a counting sort into
``2 N`` buckets; each drone looks in its own and the 26 adjacent cells): ``O(N)`` a tick,
never all pairs. :func:`filter_range` forms each drone's half-spaces (:func:`pair_row`, the
numbers of ``safety.barrier.pair_rows``), keeps the law's command where it keeps them, and
otherwise solves the least-distance problem by Lawson and Hanson's NNLS (:func:`nnls`, the
active-set algorithm scipy's ``nnls`` implements) with the same tangent cuts of a norm
limit and the same relaxed fallback (:func:`relaxed`). Rows are independent: disjoint
ranges of drones may run in parallel.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ._args import Arr

_jit = nb.njit(cache=True, nogil=True)
_inline = nb.njit(cache=True, nogil=True, inline="always")

# the numbers of safety.barrier (tests/test_safety.py ties them)
NORM_CUTS = 16
LIMIT_RTOL = 1e-9
FEASIBLE_TOL = 1e-9
INFEASIBLE_TOL = 1e-12
RELAX_STEPS = 30
KEPT, CHANGED, FALLBACK = 0, 1, 2
_EPS = 2.220446049250313e-16


@_inline
def _cell(x: float, side: float) -> np.int64:
    return np.int64(np.floor(x / side))


@_inline
def _bucket(cx: np.int64, cy: np.int64, cz: np.int64, size: int) -> np.int64:
    h = (cx * np.int64(73856093)) ^ (cy * np.int64(19349663)) ^ (cz * np.int64(83492791))
    return h % size


@_jit
def sensed_neighbours(p: Arr, sensing: float) -> tuple[Arr, Arr]:
    """``(start (N+1,), nbr (start[N],))``: drone ``i`` senses ``nbr[start[i]:start[i+1]]``
    (0-based, ascending), every other drone within ``sensing`` m of it. ``p`` (N, 3)."""
    n = p.shape[0]
    size = max(2 * n, 1)
    cells = np.empty((n, 3), dtype=np.int64)
    head = np.zeros(size + 1, dtype=np.int64)
    for i in range(n):
        for a in range(3):
            cells[i, a] = _cell(p[i, a], sensing)
        head[_bucket(cells[i, 0], cells[i, 1], cells[i, 2], size) + 1] += 1
    for c in range(size):
        head[c + 1] += head[c]
    fill = head[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        bk = _bucket(cells[i, 0], cells[i, 1], cells[i, 2], size)
        order[fill[bk]] = i
        fill[bk] += 1
    r2 = sensing * sensing
    count = np.zeros(n + 1, dtype=np.int64)
    for sweep in range(2):  # count, then fill
        if sweep == 1:
            for i in range(n):
                count[i + 1] += count[i]
            nbr = np.empty(count[n], dtype=np.int64)
            at = count[:-1].copy()
        for i in range(n):
            for ox in range(-1, 2):
                for oy in range(-1, 2):
                    for oz in range(-1, 2):
                        cx, cy, cz = cells[i, 0] + ox, cells[i, 1] + oy, cells[i, 2] + oz
                        bk = _bucket(cx, cy, cz, size)
                        for k in range(head[bk], head[bk + 1]):
                            j = order[k]
                            if j == i or cells[j, 0] != cx or cells[j, 1] != cy:
                                continue
                            if cells[j, 2] != cz:
                                continue
                            dx, dy, dz = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1], p[i, 2] - p[j, 2]
                            if dx * dx + dy * dy + dz * dz > r2:
                                continue
                            if sweep == 0:
                                count[i + 1] += 1
                            else:
                                nbr[at[i]] = j
                                at[i] += 1
    for i in range(n):  # ascending, as the reference's pairs are ordered
        nbr[count[i] : count[i + 1]].sort()
    return count, nbr


@_jit
def pair_row(
    pi: Arr, vi: Arr, pj: Arr, vj: Arr, E: Arr, G: Arr, di: Arr, prm: Arr, row: Arr
) -> float:
    """Drone ``i``'s half-space ``row . u <= r`` against drone ``j`` (``row`` (3,) filled with a
    unit vector; returns ``r``); ``di`` (3,) drone ``i``'s measured model error. ``prm``:
    radius, gain, braking, stretch, margin."""
    radius, gain, braking, stretch, margin = prm[0], prm[1], prm[2], prm[3], prm[4]
    s0, s1, s2 = 1.0, 1.0, 1.0 / stretch
    d0, d1, d2 = (pi[0] - pj[0]) * s0, (pi[1] - pj[1]) * s1, (pi[2] - pj[2]) * s2
    w0, w1, w2 = (vi[0] - vj[0]) * s0, (vi[1] - vj[1]) * s1, (vi[2] - vj[2]) * s2
    D = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if D > 0.0:
        n0, n1, n2 = d0 / D, d1 / D, d2 / D
    else:  # one point: apart along x (any way is as good; D = 0 is inside the radius)
        n0, n1, n2 = 1.0, 0.0, 0.0
    Ddot = n0 * w0 + n1 * w1 + n2 * w2
    gap = D - radius
    if gap > 0.0:
        root = np.sqrt(braking * gap)
        h = 2.0 * root + Ddot
        bend = ((w0 * w0 + w1 * w1 + w2 * w2) - Ddot * Ddot) / D
        c = -gain * h - braking * Ddot / root - bend
    else:
        c = 2.0 * braking
    need = 0.5 * c + margin
    m0, m1, m2 = n0 * s0, n1 * s1, n2 * s2  # S n
    r = 0.0
    for a in range(3):
        row[a] = -(G[0, a] * m0 + G[1, a] * m1 + G[2, a] * m2)
        r += (m0 * E[0, a] + m1 * E[1, a] + m2 * E[2, a]) * vi[a]
    r += m0 * di[0] + m1 * di[1] + m2 * di[2]
    r -= need
    norm = np.sqrt(row[0] * row[0] + row[1] * row[1] + row[2] * row[2])
    for a in range(3):
        row[a] /= norm
    return r / norm


@_jit
def nnls(E: Arr, f: Arr, x: Arr, passive: Arr, z: Arr, Q: Arr, R: Arr, cols: Arr) -> bool:
    """Lawson and Hanson's NNLS: ``x`` (m,) >= 0 minimising ``|E x - f|`` (``E`` (4, m),
    ``f`` (4,)); ``passive`` (m,) bool, ``z`` (m,), ``Q`` (4, 4), ``R`` (4, 4), ``cols``
    (4,) int64 are working space. False when it stopped at its iteration limit."""
    rows, m = E.shape[0], E.shape[1]
    norm1 = 0.0
    for j in range(m):
        col = 0.0
        for r in range(rows):
            col += abs(E[r, j])
        norm1 = max(norm1, col)
    tol = 10.0 * max(rows, m) * _EPS * norm1
    x[:m] = 0.0
    passive[:m] = False
    resid = np.empty(rows)
    for _ in range(3 * m + 10):
        for r in range(rows):
            acc = f[r]
            for j in range(m):
                acc -= E[r, j] * x[j]
            resid[r] = acc
        t, best = -1, tol
        for j in range(m):
            if not passive[j]:
                w = 0.0
                for r in range(rows):
                    w += E[r, j] * resid[r]
                if w > best:
                    t, best = j, w
        if t < 0:
            return True
        passive[t] = True
        for _inner in range(3 * m + 10):
            _passive_lstsq(E, f, passive, z, Q, R, cols)
            alpha, blocked = 2.0, False
            for j in range(m):
                if passive[j] and z[j] <= 0.0:
                    blocked = True
                    gap = x[j] - z[j]  # >= 0; 0 only where both are 0
                    alpha = min(alpha, x[j] / gap if gap > 0.0 else 0.0)
            if not blocked:
                for j in range(m):
                    x[j] = z[j] if passive[j] else 0.0
                break
            for j in range(m):
                if passive[j]:
                    x[j] += alpha * (z[j] - x[j])
                    if x[j] <= tol:
                        x[j] = 0.0
                        passive[j] = False
    return False


@_jit
def _passive_lstsq(E: Arr, f: Arr, passive: Arr, z: Arr, Q: Arr, R: Arr, cols: Arr) -> None:
    """``z`` (m,): the least-squares solution on the passive columns of ``E`` (0 elsewhere),
    by modified Gram-Schmidt; a column dependent on those before it gets 0."""
    rows, m = E.shape[0], E.shape[1]
    k = 0
    for j in range(m):
        z[j] = 0.0
        if not passive[j] or k == rows:
            continue
        scale = 0.0
        for r in range(rows):
            Q[r, k] = E[r, j]
            scale += E[r, j] * E[r, j]
        for c in range(k):
            dot = 0.0
            for r in range(rows):
                dot += Q[r, c] * Q[r, k]
            R[c, k] = dot
            for r in range(rows):
                Q[r, k] -= dot * Q[r, c]
        nrm = 0.0
        for r in range(rows):
            nrm += Q[r, k] * Q[r, k]
        nrm = np.sqrt(nrm)
        if nrm <= 1e-13 * np.sqrt(scale):
            continue
        R[k, k] = nrm
        for r in range(rows):
            Q[r, k] /= nrm
        cols[k] = j
        k += 1
    qf = np.zeros(rows)
    for c in range(k):
        acc = 0.0
        for r in range(rows):
            acc += Q[r, c] * f[r]
        qf[c] = acc
    for c in range(k - 1, -1, -1):
        acc = qf[c]
        for e in range(c + 1, k):
            acc -= R[c, e] * z[cols[e]]
        z[cols[c]] = acc / R[c, c]


@_jit
def least_distance(u0: Arr, a: Arr, r: Arr, m: int, u: Arr, work: Arr, iw: Arr, flags: Arr) -> bool:
    """``u`` (3,): the command closest to ``u0`` with ``a[:m] u <= r[:m]`` (unit rows);
    False when none keeps them all (``u`` is then undefined). ``work`` (>= 6 m + 32,)
    float, ``iw`` (>= 4,) int64 and ``flags`` (>= m,) bool are working space."""
    viol = False
    for k in range(m):
        if a[k, 0] * u0[0] + a[k, 1] * u0[1] + a[k, 2] * u0[2] - r[k] > 0.0:
            viol = True
            break
    if not viol:
        u[:] = u0
        return True
    E = work[: 4 * m].reshape(4, m)
    for k in range(m):
        for c in range(3):
            E[c, k] = -a[k, c]
        E[3, k] = a[k, 0] * u0[0] + a[k, 1] * u0[1] + a[k, 2] * u0[2] - r[k]
    f = np.zeros(4)
    f[3] = 1.0
    x = work[4 * m : 5 * m]
    z = work[5 * m : 6 * m]
    Q = work[6 * m : 6 * m + 16].reshape(4, 4)
    R = work[6 * m + 16 : 6 * m + 32].reshape(4, 4)
    passive = flags[:m]
    cols = iw[:4]
    nnls(E, f, x, passive, z, Q, R, cols)
    res = np.zeros(4)
    for c in range(4):
        acc = -f[c]
        for k in range(m):
            acc += E[c, k] * x[k]
        res[c] = acc
    if -res[3] < INFEASIBLE_TOL:
        return False
    for c in range(3):
        u[c] = u0[c] - res[c] / res[3]
    unorm = np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    for k in range(m):
        lhs = a[k, 0] * u[0] + a[k, 1] * u[1] + a[k, 2] * u[2] - r[k]
        if lhs > FEASIBLE_TOL * (1.0 + abs(r[k]) + unorm):
            return False
    return True


@_inline
def _within(u: Arr, u_max: float, norm_limit: bool, out: Arr) -> None:
    """``out`` (3,): ``u`` clipped to the limit as the plant clips it."""
    out[:] = u
    if not np.isfinite(u_max):
        return
    if norm_limit:
        m = np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
        if m > u_max:
            for c in range(3):
                out[c] = u[c] * (u_max / m)
    else:
        for c in range(3):
            out[c] = min(max(u[c], -u_max), u_max)


@_jit
def solve_drone(
    u0: Arr, a: Arr, r: Arr, m: int, u_max: float, norm_limit: bool, u: Arr,
    work: Arr, iw: Arr, flags: Arr,
) -> bool:  # fmt: skip
    """The mirror of ``safety.barrier.solve_drone``: ``a``, ``r`` hold ``m`` half-spaces and
    room for ``6 + NORM_CUTS`` more (the limit's rows and cuts are appended)."""
    if np.isfinite(u_max) and not norm_limit:
        for c in range(3):
            for s in range(2):
                k = m + c + 3 * s  # +e_c rows, then -e_c
                a[k, 0], a[k, 1], a[k, 2] = 0.0, 0.0, 0.0
                a[k, c] = 1.0 if s == 0 else -1.0
                r[k] = u_max
        m += 6
    cut = norm_limit and np.isfinite(u_max)
    for _ in range(NORM_CUTS + 1):
        ok = least_distance(u0, a, r, m, u, work, iw, flags)
        if not ok or not cut:
            return ok
        nrm = np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
        if nrm <= u_max * (1.0 + LIMIT_RTOL):
            return True
        for c in range(3):
            a[m, c] = u[c] / nrm
        r[m] = u_max
        m += 1
    for c in range(3):  # (the last cut's point, onto the ball)
        u[c] *= u_max / nrm
    return True


@_jit
def filter_range(
    p: Arr, v: Arr, u: Arr, dist: Arr, start: Arr, nbr: Arr, E_nom: Arr, G_nom: Arr,
    u_max: Arr, norm_limit: bool, prm: Arr, out: Arr, change: Arr, status: Arr,
    lo: int, hi: int,
) -> None:  # fmt: skip
    """Drones ``lo <= i < hi`` of ``safety.barrier.filter_commands`` (``dist`` (N, 3) the
    measured model errors): ``out`` (N, 3) the
    commands to apply, ``change`` (N,) ``|out - u|``, ``status`` (N,) KEPT, CHANGED or
    FALLBACK. ``prm``: radius, gain, braking, stretch, margin."""
    most = 0
    for i in range(lo, hi):
        most = max(most, start[i + 1] - start[i])
    rows = most + 6 + NORM_CUTS + 1
    a = np.empty((rows, 3))
    r = np.empty(rows)
    work = np.empty(6 * rows + 32)
    iw = np.empty(4, dtype=np.int64)
    flags = np.empty(rows, dtype=np.bool_)
    applied = np.empty(3)
    safe = np.empty(3)
    base = np.empty(rows)
    for i in range(lo, hi):
        out[i, :] = u[i]
        change[i] = 0.0
        status[i] = KEPT
        m = start[i + 1] - start[i]
        if m == 0:
            continue
        for k in range(m):
            j = nbr[start[i] + k]
            r[k] = pair_row(p[i], v[i], p[j], v[j], E_nom[i], G_nom[i], dist[i], prm, a[k])
        _within(u[i], u_max[i], norm_limit, applied)
        keeps = True
        for k in range(m):
            if a[k, 0] * applied[0] + a[k, 1] * applied[1] + a[k, 2] * applied[2] > r[k]:
                keeps = False
                break
        if keeps:
            continue
        if solve_drone(u[i], a, r, m, u_max[i], norm_limit, safe, work, iw, flags):
            status[i] = CHANGED
        else:
            relaxed(u[i], a, r, m, u_max[i], norm_limit, safe, work, iw, flags, base, applied)
            status[i] = FALLBACK
        out[i, :] = safe
        d0, d1, d2 = safe[0] - u[i, 0], safe[1] - u[i, 1], safe[2] - u[i, 2]
        change[i] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@_jit
def relaxed(
    u0: Arr, a: Arr, r: Arr, m: int, u_max: float, norm_limit: bool, u: Arr,
    work: Arr, iw: Arr, flags: Arr, base: Arr, applied: Arr,
) -> None:  # fmt: skip
    """The mirror of ``safety.barrier.relaxed`` into ``u`` (3,); ``base`` (>= m,) and
    ``applied`` (3,) are working space (``r[:m]`` is restored)."""
    _within(u0, u_max, norm_limit, applied)
    hi = 0.0
    for k in range(m):
        base[k] = r[k]
        hi = max(hi, a[k, 0] * applied[0] + a[k, 1] * applied[1] + a[k, 2] * applied[2] - r[k])
    lo = 0.0
    for _ in range(RELAX_STEPS):
        mid = 0.5 * (lo + hi)
        for k in range(m):
            r[k] = base[k] + mid
        if solve_drone(u0, a, r, m, u_max, norm_limit, u, work, iw, flags):
            hi = mid
        else:
            lo = mid
    for k in range(m):
        r[k] = base[k] + hi
    if not solve_drone(u0, a, r, m, u_max, norm_limit, u, work, iw, flags):
        u[:] = applied
    _within(u.copy(), u_max, norm_limit, u)
    for k in range(m):
        r[k] = base[k]
