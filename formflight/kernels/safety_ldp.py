"""The safety filter's least-distance problems, compiled (numba): the mirror of
:mod:`formflight.safety.ldp` (Lawson and Hanson's NNLS, the tangent cuts of a norm
limit, the relaxed fallback), on caller-provided working space."""

from __future__ import annotations

import numba as nb
import numpy as np

from ._args import Arr

_jit = nb.njit(cache=True, nogil=True)
_inline = nb.njit(cache=True, nogil=True, inline="always")

# the numbers of safety.ldp (tests/test_safety.py ties them)
NORM_CUTS = 16
LIMIT_RTOL = 1e-6
FEASIBLE_TOL = 1e-9
INFEASIBLE_TOL = 1e-12
RELAX_STEPS = 30
_EPS = 2.220446049250313e-16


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
    for _ in range(50 * (m + 4)):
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
        for _inner in range(50 * (m + 4)):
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
def within(u: Arr, u_max: float, norm_limit: bool, out: Arr) -> None:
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
            if nrm > u_max:
                for c in range(3):
                    u[c] *= u_max / nrm
            return True
        for c in range(3):
            a[m, c] = u[c] / nrm
        r[m] = u_max
        m += 1
    for c in range(3):  # (the last cut's point, onto the ball)
        u[c] *= u_max / nrm
    return True


@_jit
def relaxed(
    u0: Arr, a: Arr, r: Arr, m: int, u_max: float, norm_limit: bool, u: Arr,
    work: Arr, iw: Arr, flags: Arr, base: Arr, applied: Arr,
) -> None:  # fmt: skip
    """The mirror of ``safety.barrier.relaxed`` into ``u`` (3,); ``base`` (>= m,) and
    ``applied`` (3,) are working space (``r[:m]`` is restored)."""
    within(u0, u_max, norm_limit, applied)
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
    within(u.copy(), u_max, norm_limit, u)
    for k in range(m):
        r[k] = base[k]
