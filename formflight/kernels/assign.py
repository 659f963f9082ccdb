"""The least-cost full matching of a sparse bipartite graph, with its dual prices (numba).

Shortest augmenting paths (Jonker-Volgenant, Dijkstra on reduced costs with a binary
heap), on a candidate set given as CSR rows: row ``i`` (a drone) may take the columns
(slots) ``cols[ptr[i]:ptr[i+1]]`` at costs ``cost[ptr[i]:ptr[i+1]]``. Prices ``u`` (rows)
and ``v`` (columns) keep every reduced cost ``c_ij - u_i - v_j`` at or above zero (up
to rounding: a reduced cost a rounding below zero counts as zero) and at zero on matched
pairs; they are what :mod:`formflight.shows.assign_sparse` prices the whole matrix with.
The caller warms a later solve with the previous prices and matching
(:func:`reprice_rows`).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ._args import Arr

_jit = nb.njit(cache=True, nogil=True)

#: Returned by :func:`augment` when a row reaches no free column (no full matching).
NO_MATCHING = -1


@_jit
def initial_prices(
    ptr: Arr, cols: Arr, cost: Arr, u: Arr, v: Arr, col_of_row: Arr, row_of_col: Arr
) -> None:
    """Cold start: column reduction ``v_j = min_i c_ij``, row reduction ``u_i = min_j
    (c_ij - v_j)``, and each row matched to its tightest column if that one is free.
    Fills ``u`` (n,), ``v`` (n,), ``col_of_row`` (n,) and ``row_of_col`` (n,) (-1: free)."""
    n = ptr.size - 1
    v[:] = np.inf
    for i in range(n):
        for e in range(ptr[i], ptr[i + 1]):
            j = cols[e]
            if cost[e] < v[j]:
                v[j] = cost[e]
    for j in range(v.size):
        if not np.isfinite(v[j]):
            v[j] = 0.0
    col_of_row[:] = -1
    row_of_col[:] = -1
    for i in range(n):
        best = np.inf
        arg = -1
        for e in range(ptr[i], ptr[i + 1]):
            r = cost[e] - v[cols[e]]
            if r < best:
                best = r
                arg = cols[e]
        u[i] = best if arg >= 0 else 0.0
        if arg >= 0 and row_of_col[arg] < 0:
            row_of_col[arg] = i
            col_of_row[i] = arg


@_jit
def reprice_rows(
    ptr: Arr, cols: Arr, cost: Arr, u: Arr, v: Arr, col_of_row: Arr, row_of_col: Arr, tol: float
) -> int:
    """Warm start on a grown candidate set: each row gets ``u_i = min_j (c_ij - v_j)``
    where that undercuts its price, and is set free where it undercuts it by more than
    ``tol`` m^2 (its matched pair no longer the tightest, beyond rounding). Returns the
    rows set free."""
    n = ptr.size - 1
    freed = 0
    for i in range(n):
        best = np.inf
        for e in range(ptr[i], ptr[i + 1]):
            r = cost[e] - v[cols[e]]
            if r < best:
                best = r
        if best < u[i]:
            drop = u[i] - best
            u[i] = best
            j = col_of_row[i]
            if j >= 0 and drop > tol:
                row_of_col[j] = -1
                col_of_row[i] = -1
                freed += 1
    return freed


@_jit
def _push(heap_d: Arr, heap_j: Arr, size: int, d: float, j: int) -> int:
    """Put ``(d, j)`` on the binary min-heap of ``size`` entries; returns the new size."""
    k = size
    while k > 0:
        p = (k - 1) >> 1
        if heap_d[p] <= d:
            break
        heap_d[k] = heap_d[p]
        heap_j[k] = heap_j[p]
        k = p
    heap_d[k] = d
    heap_j[k] = j
    return size + 1


@_jit
def _pop(heap_d: Arr, heap_j: Arr, size: int) -> int:
    """Drop the least entry (the top) of the heap of ``size``; returns the new size."""
    size -= 1
    last_d = heap_d[size]
    last_j = heap_j[size]
    k = 0
    while True:
        c = 2 * k + 1
        if c >= size:
            break
        if c + 1 < size and heap_d[c + 1] < heap_d[c]:
            c += 1
        if heap_d[c] >= last_d:
            break
        heap_d[k] = heap_d[c]
        heap_j[k] = heap_j[c]
        k = c
    heap_d[k] = last_d
    heap_j[k] = last_j
    return size


@_jit
def augment(
    ptr: Arr, cols: Arr, cost: Arr, u: Arr, v: Arr, col_of_row: Arr, row_of_col: Arr
) -> int:
    """Match every free row by shortest augmenting paths, keeping the prices feasible.

    Per free row: Dijkstra over columns on reduced costs (a lazy binary heap; only the
    columns it reached are reset), up to the first free column; the scanned columns'
    and rows' prices move by the distances, then the path is flipped. Returns the rows
    matched, or :data:`NO_MATCHING` if one reaches no free column.
    """
    n = ptr.size - 1
    m = v.size
    dist = np.full(m, np.inf)
    pred = np.full(m, -1, np.int64)
    done = np.zeros(m, np.bool_)
    touched = np.empty(m, np.int64)
    scanned = np.empty(m, np.int64)
    heap_d = np.empty(max(cols.size, 1) + m)
    heap_j = np.empty(max(cols.size, 1) + m, np.int64)
    matched = 0
    for r0 in range(n):
        if col_of_row[r0] >= 0:
            continue
        nt = 0
        ns = 0
        size = 0
        row = r0
        d_row = 0.0
        sink = -1
        d_sink = 0.0
        while True:
            # relax the edges of `row`, reached at distance d_row
            for e in range(ptr[row], ptr[row + 1]):
                j = cols[e]
                if done[j]:
                    continue
                r = cost[e] - u[row] - v[j]
                nd = d_row + (r if r > 0.0 else 0.0)
                if nd < dist[j]:
                    if dist[j] == np.inf:
                        touched[nt] = j
                        nt += 1
                    dist[j] = nd
                    pred[j] = row
                    size = _push(heap_d, heap_j, size, nd, j)
            # pop the nearest column not yet done
            j = -1
            while size > 0:
                top_d = heap_d[0]
                top_j = heap_j[0]
                size = _pop(heap_d, heap_j, size)
                if not done[top_j] and top_d == dist[top_j]:
                    j = top_j
                    break
            if j < 0:
                for t in range(nt):
                    dist[touched[t]] = np.inf
                    done[touched[t]] = False
                return NO_MATCHING
            done[j] = True
            scanned[ns] = j
            ns += 1
            if row_of_col[j] < 0:
                sink = j
                d_sink = dist[j]
                break
            row = row_of_col[j]
            d_row = dist[j]
        # prices: the start row, the rows of scanned columns, the scanned columns
        u[r0] += d_sink
        for t in range(ns):
            j = scanned[t]
            if j != sink:
                u[row_of_col[j]] += d_sink - dist[j]
                v[j] -= d_sink - dist[j]
        # flip the path
        j = sink
        while True:
            i = pred[j]
            row_of_col[j] = i
            nxt = col_of_row[i]
            col_of_row[i] = j
            if i == r0:
                break
            j = nxt
        matched += 1
        for t in range(nt):
            dist[touched[t]] = np.inf
            done[touched[t]] = False
    return matched


@_jit
def price_rows(a: Arr, b: Arr, u: Arr, v: Arr, tol: float, k: int) -> tuple[Arr, Arr, int, float]:
    """Price the whole (N, M) matrix of squared distances ``c_ij = |a_i - b_j|^2`` (``a``
    (N, 3), ``b`` (M, 3) m) against the prices ``u`` (N,), ``v`` (M,) m^2, one row at a
    time, never holding it.

    Returns the pairs ``(i, j)`` (two (count,) int64 arrays, in row order) of the ``k``
    most negative reduced costs ``c_ij - u_i - v_j < -tol`` of each row, their count,
    and ``sum_i min_j (c_ij - v_j)`` (with ``sum v`` the weak-duality lower bound).
    """
    n = a.shape[0]
    m = b.shape[0]
    out_i = np.empty(n * k, np.int64)
    out_j = np.empty(n * k, np.int64)
    val = np.empty(k)
    idx = np.empty(k, np.int64)
    count = 0
    total = 0.0
    for i in range(n):
        x, y, z = a[i, 0], a[i, 1], a[i, 2]
        lo = np.inf
        cut = u[i] - tol  # r - u_i < -tol  <=>  c_ij - v_j < cut
        held = 0
        worst = 0  # the least negative of those held, once k are
        for j in range(m):
            dx = x - b[j, 0]
            dy = y - b[j, 1]
            dz = z - b[j, 2]
            r = dx * dx + dy * dy + dz * dz - v[j]
            if r < lo:
                lo = r
            if r < cut:
                if held < k:
                    val[held] = r
                    idx[held] = j
                    held += 1
                    if held == k:
                        worst = 0
                        for t in range(1, k):
                            if val[t] > val[worst]:
                                worst = t
                elif r < val[worst]:
                    val[worst] = r
                    idx[worst] = j
                    worst = 0
                    for t in range(1, k):
                        if val[t] > val[worst]:
                            worst = t
        total += lo
        for t in range(held):
            out_i[count] = i
            out_j[count] = idx[t]
            count += 1
    return out_i[:count], out_j[:count], count, total
