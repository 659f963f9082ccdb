"""The barrier safety filter, compiled (numba): the mirror of
:mod:`formflight.safety.barrier`, one drone at a time.

:func:`sensed_neighbours` finds, for every drone, the drones within the sensing radius
through a hashed uniform grid of cells as wide as the radius (a counting sort into
``2 N`` buckets; each drone looks in its own and the 26 adjacent cells): ``O(N)`` a tick,
never all pairs. :func:`filter_range` forms each drone's separating planes against its
stopping segments (:func:`pair_plane`, the numbers of ``safety.barrier.pair_planes``, the
lower-numbered drone's segment first as there), keeps the law's command where it
:func:`holds`, and otherwise solves the least-distance problem of its rows
(:func:`drone_rows`; :mod:`.safety_ldp`), pulls a linearised solution back toward braking
where it does not hold, and falls back to the least common slack where none does. Rows
are independent: disjoint ranges of drones may run in parallel.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ._args import Arr
from .safety_ldp import FEASIBLE_TOL, NORM_CUTS, relaxed, solve_drone, within
from .safety_ldp import INFEASIBLE_TOL as INFEASIBLE_TOL
from .safety_ldp import LIMIT_RTOL as LIMIT_RTOL
from .safety_ldp import RELAX_STEPS as RELAX_STEPS
from .safety_ldp import least_distance as least_distance

_jit = nb.njit(cache=True, nogil=True)
_inline = nb.njit(cache=True, nogil=True, inline="always")

# the numbers of safety.barrier (tests/test_safety.py ties them)
SEGMENT_EPS = 1e-18
PULL_STEPS = 30
KEPT, CHANGED, FALLBACK, PULLED = 0, 1, 2, 3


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
def moved_apart(p: Arr, ref: Arr) -> float:
    """m: the largest distance of a drone's displacement ``p - ref`` (N, 3) from the
    drones' mean displacement (a pair's distance changed by at most twice this; NaN where
    a position is)."""
    n = p.shape[0]
    c0, c1, c2 = 0.0, 0.0, 0.0
    for i in range(n):
        c0 += p[i, 0] - ref[i, 0]
        c1 += p[i, 1] - ref[i, 1]
        c2 += p[i, 2] - ref[i, 2]
    c0, c1, c2 = c0 / max(n, 1), c1 / max(n, 1), c2 / max(n, 1)
    most = 0.0
    for i in range(n):
        d0 = p[i, 0] - ref[i, 0] - c0
        d1 = p[i, 1] - ref[i, 1] - c1
        d2 = p[i, 2] - ref[i, 2] - c2
        d = d0 * d0 + d1 * d1 + d2 * d2
        if not np.isfinite(d):
            return np.nan
        most = max(most, d)
    return np.sqrt(most)


@_inline
def _clip01(x: float) -> float:
    return min(max(x, 0.0), 1.0)


@_jit
def closest_points(P1: Arr, Q1: Arr, P2: Arr, Q2: Arr) -> tuple[float, float]:
    """The mirror of ``safety.barrier.closest_points`` for one pair of segments (3,)."""
    a = e = f = c = b = 0.0
    for x in range(3):
        d1, d2, r = Q1[x] - P1[x], Q2[x] - P2[x], P1[x] - P2[x]
        a += d1 * d1
        e += d2 * d2
        f += d2 * r
        c += d1 * r
        b += d1 * d2
    line1, line2 = a > SEGMENT_EPS, e > SEGMENT_EPS
    a1 = a if line1 else 1.0
    e1 = e if line2 else 1.0
    denom = a * e - b * b
    s = _clip01((b * f - c * e) / denom) if denom > SEGMENT_EPS * a * e else 0.0
    t = (b * s + f) / e1
    if t < 0.0:
        s = _clip01(-c / a1)
    elif t > 1.0:
        s = _clip01((b - c) / a1)
    t = _clip01(t)
    if not line2:
        s, t = _clip01(-c / a1), 0.0
    if not line1:
        t = _clip01(f / e1) if line2 else 0.0
        s = 0.0
    return s, t


@_inline
def _stop(p: Arr, v: Arr, tick: float, braking: float, sc: Arr, out: Arr) -> None:
    """``out`` (3,): the far end of the stopping segment, scaled by ``sc``."""
    speed = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    k = tick + speed / (2.0 * braking)
    for x in range(3):
        out[x] = (p[x] + v[x] * k) * sc[x]


@_jit
def pair_plane(
    p1: Arr, v1: Arr, p2: Arr, v2: Arr, first: bool, prm: Arr, m: Arr, work: Arr,
    share: float = 0.5, extra: float = 0.0,
) -> float:  # fmt: skip
    """The half-space ``m . x >= L`` of the first (``first``) or second drone of the pair
    (the lower-numbered drone first): fills ``m`` (3,), returns ``L``. ``work`` (8, 3) is
    working space. ``share``: the part of the pair's barrier the drone takes (half; the
    whole pair against a stale neighbour), ``extra``: m added to the radius (how far a
    stale neighbour's segment may have moved, :func:`formflight.safety.stale.stale_reach`)."""
    gain, braking, stretch, tick = prm[1], prm[2], prm[3], prm[5]
    sc, P1, Q1, P2 = work[0], work[1], work[2], work[3]
    Q2, ci, cj, d = work[4], work[5], work[6], work[7]
    sc[0], sc[1], sc[2] = 1.0, 1.0, 1.0 / stretch
    for x in range(3):
        P1[x] = p1[x] * sc[x]
        P2[x] = p2[x] * sc[x]
    _stop(p1, v1, tick, braking, sc, Q1)
    _stop(p2, v2, tick, braking, sc, Q2)
    s, t = closest_points(P1, Q1, P2, Q2)
    for x in range(3):
        ci[x] = P1[x] + s * (Q1[x] - P1[x])
        cj[x] = P2[x] + t * (Q2[x] - P2[x])
        d[x] = ci[x] - cj[x]
    D = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    if not D > 0.0:  # segments that touch: apart along the drones' offset, or along x
        for x in range(3):
            d[x] = P1[x] - P2[x]
        if not d[0] * d[0] + d[1] * d[1] + d[2] * d[2] > 0.0:
            d[0], d[1], d[2] = 1.0, 0.0, 0.0
    nd = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    eps = share * gain * tick * (D - prm[0] - extra - prm[7])
    sign = 1.0 if first else -1.0
    dot = 0.0
    for x in range(3):
        nx = d[x] / nd
        m[x] = sign * nx * sc[x]
        dot += nx * (ci[x] if first else cj[x])
    return sign * dot - eps


@_inline
def _norm3(x: Arr) -> float:
    return np.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])


@_jit
def braking(v: Arr, prm: Arr, out: Arr) -> None:
    """``out`` (3,): the mirror of ``safety.barrier.braking``."""
    speed = _norm3(v)
    size = min(prm[2], speed / prm[5])
    scale = size / speed if speed > 0.0 else 0.0
    for x in range(3):
        out[x] = -v[x] * scale


@_jit
def holds(
    p: Arr, v: Arr, drift: Arr, G: Arr, m: Arr, L: Arr, k: int, u: Arr, prm: Arr, work: Arr
) -> bool:
    """The mirror of ``safety.barrier.holds`` for the ``k`` planes ``m[:k]``, ``L[:k]``;
    ``work`` (4, 3) is working space."""
    b, eps, dt = prm[2], prm[4], prm[5]
    a, start, v1, end = work[0], work[1], work[2], work[3]
    for x in range(3):
        a[x] = drift[x] + G[x, 0] * u[0] + G[x, 1] * u[1] + G[x, 2] * u[2]
        start[x] = p[x] + v[x] * dt + 0.5 * dt * dt * a[x]
        v1[x] = v[x] + a[x] * dt
    sp1 = _norm3(v1)
    for x in range(3):
        end[x] = start[x] + v1[x] * (dt + sp1 / (2.0 * b))
    reach = dt * (1.5 * dt + sp1 / b) * eps
    for q in range(k):
        mn = _norm3(m[q])
        tol = FEASIBLE_TOL * (1.0 + abs(L[q]))
        ms = m[q, 0] * start[0] + m[q, 1] * start[1] + m[q, 2] * start[2]
        if ms - 0.5 * dt * dt * eps * mn < L[q] - tol:
            return False
        me = m[q, 0] * end[0] + m[q, 1] * end[1] + m[q, 2] * end[2]
        if me - reach * mn < L[q] - tol:
            return False
    if not np.isfinite(prm[6]):
        return True
    sp2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    top = 0.5 * prm[1] * (prm[6] * prm[6] - sp2) - eps * np.sqrt(sp2)
    va = v[0] * a[0] + v[1] * a[1] + v[2] * a[2]
    return va <= top + FEASIBLE_TOL * (1.0 + abs(top))


@_jit
def drone_rows(
    p: Arr, v: Arr, drift: Arr, G: Arr, m: Arr, L: Arr, k: int, prm: Arr, a: Arr, r: Arr,
    reach: float,
) -> int:  # fmt: skip
    """The mirror of ``safety.barrier.drone_rows`` into ``a``, ``r``; returns their count
    (the start rows of the ``k`` planes, then their end rows, then the speed row; those
    that no command within ``reach`` of 0 can break are left out)."""
    b, eps, dt = prm[2], prm[4], prm[5]
    a_b, v1, end_b, base = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    braking(v, prm, a_b)
    for x in range(3):
        v1[x] = v[x] + a_b[x] * dt
    sp = _norm3(v1)
    Js = np.zeros((3, 3))
    for x in range(3):
        Js[x, x] = 1.5 * dt * dt + dt / (2.0 * b) * sp
        for y in range(3):
            if sp > 0.0:
                Js[x, y] += dt / (2.0 * b) * v1[x] * v1[y] / sp
    for x in range(3):
        start_b = p[x] + v[x] * dt + 0.5 * dt * dt * a_b[x]
        end_b[x] = start_b + v1[x] * (dt + sp / (2.0 * b))
        base[x] = p[x] + v[x] * dt + 0.5 * dt * dt * drift[x]
    n = 0
    w = np.empty(3)
    for q in range(k):
        mn = _norm3(m[q])
        rr = -L[q] - 0.5 * dt * dt * eps * mn
        for x in range(3):
            a[n, x] = -(0.5 * dt * dt) * (m[q, 0] * G[0, x] + m[q, 1] * G[1, x] + m[q, 2] * G[2, x])
            rr += m[q, x] * base[x]
        r[n] = rr
        n += 1
    for q in range(k):
        for y in range(3):
            w[y] = m[q, 0] * Js[0, y] + m[q, 1] * Js[1, y] + m[q, 2] * Js[2, y]
        rr = -L[q] - _norm3(w) * eps
        for x in range(3):
            a[n, x] = -(w[0] * G[0, x] + w[1] * G[1, x] + w[2] * G[2, x])
            rr += m[q, x] * end_b[x] + w[x] * (drift[x] - a_b[x])
        r[n] = rr
        n += 1
    sp2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    if np.isfinite(prm[6]) and sp2 > 0.0:
        top = 0.5 * prm[1] * (prm[6] * prm[6] - sp2) - eps * np.sqrt(sp2)
        for x in range(3):
            a[n, x] = G[0, x] * v[0] + G[1, x] * v[1] + G[2, x] * v[2]
        r[n] = top - (v[0] * drift[0] + v[1] * drift[1] + v[2] * drift[2])
        n += 1
    kept = 0
    for q in range(n):
        nrm = _norm3(a[q])
        if nrm > 0.0 and r[q] / nrm < reach:
            for x in range(3):
                a[kept, x] = a[q, x] / nrm
            r[kept] = r[q] / nrm
            kept += 1
    return kept


@_jit
def needs_model(
    p: Arr, start: Arr, nbr: Arr, sensing: float, always: bool, need: Arr, lo: int, hi: int
) -> None:
    """Drones ``lo <= i < hi``: ``need[i]`` whether :func:`filter_range` reads drone ``i``'s
    model (sensed as they are: a candidate within ``sensing`` m; ``always``: a speed
    barrier or received states, where every drone's filter does); a drone that needs
    none keeps the law's command before its model is looked at."""
    r2 = sensing * sensing
    for i in range(lo, hi):
        found = always
        c = start[i]
        while not found and c < start[i + 1]:
            j = nbr[c]
            d0, d1, d2 = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1], p[j, 2] - p[i, 2]
            found = d0 * d0 + d1 * d1 + d2 * d2 <= r2
            c += 1
        need[i] = found


@_jit
def filter_range(
    p: Arr, v: Arr, u: Arr, dist: Arr, start: Arr, nbr: Arr, sensing: float, E_nom: Arr,
    G_nom: Arr, u_max: Arr, norm_limit: bool, prm: Arr, out: Arr, change: Arr, status: Arr,
    lo: int, hi: int, linked: bool, qp: Arr, qv: Arr, qr: Arr,
) -> None:  # fmt: skip
    """Drones ``lo <= i < hi`` of ``safety.barrier.filter_commands`` (``dist`` (N, 3) the
    fitted model's drift; ``E_nom``, ``G_nom`` (N, 3, 3) its ``E``, ``G``): ``out`` (N, 3)
    the commands to apply, ``change`` (N,) ``|out - u|``, ``status`` (N,) KEPT, CHANGED,
    FALLBACK or PULLED. A drone senses the candidates ``nbr[start[i]:start[i+1]]``
    (:func:`sensed_neighbours` of a larger radius) within ``sensing`` m; ``linked``: as
    the candidates' states ``qp``, ``qv`` (C, 3) received over the links (NaN: none yet),
    each farther by ``qr`` (C,) m, the drone taking the whole pair and braking where no
    command keeps its rules; else as they are.
    ``prm``: ``BarrierParams.vector()``."""
    most = 0
    for i in range(lo, hi):
        most = max(most, start[i + 1] - start[i])
    rows = 2 * most + 1 + 6 + NORM_CUTS + 1
    m = np.empty((max(most, 1), 3))
    L = np.empty(max(most, 1))
    a = np.empty((rows, 3))
    r = np.empty(rows)
    work = np.empty(6 * rows + 32)
    iw = np.empty(4, dtype=np.int64)
    flags = np.empty(rows, dtype=np.bool_)
    applied, safe, base, drift = np.empty(3), np.empty(3), np.empty(rows), np.empty(3)
    a_b, u_b, clipped, mix = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    here = np.zeros(3)  # the planes are measured from the drone itself
    scratch = np.empty((8, 3))  # pair_plane's and holds' working space
    r2 = sensing * sensing
    limited = np.isfinite(prm[6])
    for i in range(lo, hi):
        out[i, :] = u[i]
        change[i] = 0.0
        status[i] = KEPT
        k = 0
        for c in range(start[i], start[i + 1]):
            j = nbr[c]
            if linked:
                d0, d1, d2 = qp[c, 0] - p[i, 0], qp[c, 1] - p[i, 1], qp[c, 2] - p[i, 2]
                if not d0 * d0 + d1 * d1 + d2 * d2 <= r2:  # (NaN: nothing received)
                    continue
                L[k] = pair_plane(p[i], v[i], qp[c], qv[c], True, prm, m[k], scratch, 1.0, qr[c])
                L[k] -= m[k, 0] * p[i, 0] + m[k, 1] * p[i, 1] + m[k, 2] * p[i, 2]
                k += 1
                continue
            d0, d1, d2 = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1], p[j, 2] - p[i, 2]
            if d0 * d0 + d1 * d1 + d2 * d2 > r2:
                continue
            if i < j:
                L[k] = pair_plane(p[i], v[i], p[j], v[j], True, prm, m[k], scratch)
            else:
                L[k] = pair_plane(p[j], v[j], p[i], v[i], False, prm, m[k], scratch)
            L[k] -= m[k, 0] * p[i, 0] + m[k, 1] * p[i, 1] + m[k, 2] * p[i, 2]
            k += 1
        if k == 0 and not limited and not linked:  # nothing to keep: the law's command
            continue
        E, G = E_nom[i], G_nom[i]
        for x in range(3):
            drift[x] = dist[i, x] + E[x, 0] * v[i, 0] + E[x, 1] * v[i, 1] + E[x, 2] * v[i, 2]
        within(u[i], u_max[i], norm_limit, applied)
        if holds(here, v[i], drift, G, m, L, k, applied, prm, scratch):
            if linked:  # the others assume it within the limit: it is applied so
                out[i, :] = applied
                d0, d1, d2 = applied[0] - u[i, 0], applied[1] - u[i, 1], applied[2] - u[i, 2]
                change[i] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            continue
        reach = u_max[i] * (1.0 if norm_limit else np.sqrt(3.0)) * (1.0 + 2.0 * LIMIT_RTOL)
        n = drone_rows(here, v[i], drift, G, m, L, k, prm, a, r, reach)
        solved = solve_drone(u[i], a, r, n, u_max[i], norm_limit, safe, work, iw, flags)
        if solved and holds(here, v[i], drift, G, m, L, k, safe, prm, scratch):
            status[i] = CHANGED
        else:
            braking(v[i], prm, a_b)
            u_b[:] = np.linalg.solve(G, a_b - drift)
            within(u_b, u_max[i], norm_limit, clipped)
            inside = clipped[0] == u_b[0] and clipped[1] == u_b[1] and clipped[2] == u_b[2]
            if inside and holds(here, v[i], drift, G, m, L, k, u_b, prm, scratch):
                if not solved:  # toward the law's command
                    safe[:] = applied
                lo_, hi_ = 0.0, 1.0
                for _ in range(PULL_STEPS):
                    mid = 0.5 * (lo_ + hi_)
                    for x in range(3):
                        mix[x] = u_b[x] + mid * (safe[x] - u_b[x])
                    if holds(here, v[i], drift, G, m, L, k, mix, prm, scratch):
                        lo_ = mid
                    else:
                        hi_ = mid
                for x in range(3):
                    safe[x] = u_b[x] + lo_ * (safe[x] - u_b[x])
                status[i] = PULLED
            elif solved:
                status[i] = CHANGED
            elif linked:  # against stale neighbours: brake
                within(u_b, u_max[i], norm_limit, safe)
                status[i] = FALLBACK
            else:
                relaxed(u[i], a, r, n, u_max[i], norm_limit, safe, work, iw, flags, base, applied)
                status[i] = FALLBACK
        out[i, :] = safe
        d0, d1, d2 = safe[0] - u[i, 0], safe[1] - u[i, 1], safe[2] - u[i, 2]
        change[i] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
