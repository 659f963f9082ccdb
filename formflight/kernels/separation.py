"""The closest pair of drones per sample by a uniform grid (numba): the large-swarm path.

The compiled mirror of :func:`formflight.core.separation.closest_pairs` (same contract, same
distances; ``tests/test_separation.py`` holds the two to each other). Each sample's finite
drones are binned into cubic cells of side ``s`` by a counting sort; every pair in the
same or adjacent cells is measured. When the closest such pair is within ``s``, no pair
in cells further apart can be closer, so it is the closest pair; otherwise ``s`` doubles
and the sample is binned again. ``s`` starts at the mean spacing the swarm's bounding box
gives (a thin box counts as thin, not flat), and grows until the grid has at most
:data:`CELLS_PER_DRONE` cells a drone. About ``O(N)`` per sample for a spread swarm
(tens of drone pairs a drone), against a k-d tree's ``O(N log N)`` with a larger factor.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ._args import Arr

_jit = nb.njit(cache=True, nogil=True)

#: Most grid cells per drone (the cell table is counted and scanned per sample).
CELLS_PER_DRONE = 4
#: The closest pair found counts as the closest when within this fraction of a cell's side
#: (not the whole side: the cell of a coordinate is a rounded quotient).
_MARGIN = 0.999


@_jit
def closest_pairs_grid(p: Arr) -> tuple[Arr, Arr]:
    """The minimum pairwise distance of each sample and the pair achieving it.

    ``p``: positions (T, N, 3) in m. Returns ``dist`` (T,) in m and ``pair`` (T, 2) of
    0-based drone indexes ``i < j`` with ``|p[t, i] - p[t, j]| == dist[t]`` (on a tie, one
    of the tied pairs); drones with a non-finite coordinate in a sample are left out of
    it, and a sample with fewer than two finite drones gets ``nan`` and ``(-1, -1)``.
    """
    T, n = p.shape[0], p.shape[1]
    dist = np.full(T, np.nan)
    pair = np.full((T, 2), -1, dtype=np.int64)
    idx = np.empty(n, dtype=np.int64)
    cell = np.empty(n, dtype=np.int64)
    order = np.empty(n, dtype=np.int64)
    start = np.zeros(CELLS_PER_DRONE * n + 2, dtype=np.int64)
    for t in range(T):
        m = 0
        for i in range(n):
            if np.isfinite(p[t, i, 0]) and np.isfinite(p[t, i, 1]) and np.isfinite(p[t, i, 2]):
                idx[m] = i
                m += 1
        if m >= 2:
            _sample(p[t], idx[:m], cell, order, start, dist, pair, t)
    return dist, pair


@_jit
def _sample(
    q: Arr, idx: Arr, cell: Arr, order: Arr, start: Arr, dist: Arr, pair: Arr, t: int
) -> None:
    """Sample ``t``: positions ``q`` (N, 3), its finite drones ``idx`` (m,); ``cell``,
    ``order`` (N,) and ``start`` (CELLS_PER_DRONE N + 2,) are working space."""
    m = idx.size
    lo = np.empty(3)
    ext = np.empty(3)
    for a in range(3):
        lo[a], hi = np.inf, -np.inf
        for k in range(m):
            x = q[idx[k], a]
            lo[a] = min(lo[a], x)
            hi = max(hi, x)
        ext[a] = hi - lo[a]
    big = max(ext[0], ext[1], ext[2])
    if big == 0.0:  # every drone at one point
        dist[t] = 0.0
        pair[t, 0], pair[t, 1] = idx[0], idx[1]
        return
    # the cell side from the box's volume per drone, in units of ``big`` (an axis thinner
    # than big / m counts as that thin): the product of three tiny extents underflows
    v = 1.0
    for a in range(3):
        v *= max(ext[a] / big, 1.0 / m)
    s = big * (v / m) ** (1.0 / 3.0)
    if not s > 0.0:  # ``big`` itself near the smallest float: one cell per axis
        s = big
    cap = CELLS_PER_DRONE * m
    dims = np.empty(3, dtype=np.int64)
    while True:
        while True:  # a grid of at most ``cap`` cells
            total = 1.0
            for a in range(3):
                total *= np.floor(ext[a] / s) + 1.0
            if total <= cap:
                break
            s *= 1.5
        for a in range(3):
            dims[a] = np.int64(np.floor(ext[a] / s)) + 1
        best, bi, bj = _scan(q, idx, lo, s, dims, cell, order, start)
        if best <= (_MARGIN * s) ** 2:
            break
        s *= 2.0  # the closest pair may lie in cells further apart: coarser cells
    i, j = (bi, bj) if bi < bj else (bj, bi)
    dx, dy, dz = q[i, 0] - q[j, 0], q[i, 1] - q[j, 1], q[i, 2] - q[j, 2]
    dist[t] = np.sqrt(dx * dx + dy * dy + dz * dz)
    pair[t, 0], pair[t, 1] = i, j


@_jit
def _scan(
    q: Arr, idx: Arr, lo: Arr, s: float, dims: Arr, cell: Arr, order: Arr, start: Arr
) -> tuple[float, int, int]:
    """Bin the drones ``idx`` into cells of side ``s`` (``dims`` per axis, from ``lo``) and
    return the smallest squared distance over pairs in the same or adjacent cells, with
    the pair (drone indexes; ``inf`` and ``(-1, -1)`` when no cell has a neighbour)."""
    m = idx.size
    nx, ny, nz = dims[0], dims[1], dims[2]
    cells = nx * ny * nz
    start[: cells + 1] = 0
    for k in range(m):
        i = idx[k]
        cx = min(np.int64((q[i, 0] - lo[0]) / s), nx - 1)
        cy = min(np.int64((q[i, 1] - lo[1]) / s), ny - 1)
        cz = min(np.int64((q[i, 2] - lo[2]) / s), nz - 1)
        c = (cx * ny + cy) * nz + cz
        cell[k] = c
        start[c + 1] += 1
    for c in range(cells):  # counting sort: cell c holds order[start[c]:start[c + 1]]
        start[c + 1] += start[c]
    for k in range(m):
        c = cell[k]
        order[start[c]] = idx[k]
        start[c] += 1
    for c in range(cells - 1, -1, -1):  # the fills moved each start one cell on
        start[c + 1] = start[c]
    start[0] = 0
    best, bi, bj = np.inf, -1, -1
    for cx in range(nx):
        for cy in range(ny):
            for cz in range(nz):
                c = (cx * ny + cy) * nz + cz
                a0, a1 = start[c], start[c + 1]
                if a0 == a1:
                    continue
                # the cell itself and its 13 neighbours ahead of it: each pair once
                for ox in range(0, 2):
                    x = cx + ox
                    if x >= nx:
                        continue
                    for oy in range(-1, 2) if ox == 1 else range(0, 2):
                        y = cy + oy
                        if y < 0 or y >= ny:
                            continue
                        for oz in range(-1, 2) if (ox == 1 or oy == 1) else range(0, 2):
                            z = cz + oz
                            if z < 0 or z >= nz:
                                continue
                            d = (x * ny + y) * nz + z
                            same = d == c
                            for a in range(a0, a1):
                                i = order[a]
                                qx, qy, qz = q[i, 0], q[i, 1], q[i, 2]
                                for b in range(a + 1 if same else start[d], start[d + 1]):
                                    j = order[b]
                                    dx, dy, dz = qx - q[j, 0], qy - q[j, 1], qz - q[j, 2]
                                    d2 = dx * dx + dy * dy + dz * dz
                                    if d2 < best:
                                        best, bi, bj = d2, i, j
    return best, bi, bj
