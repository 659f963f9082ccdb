"""The closest pair of drones at each sample: minimum pairwise distance and who.

:func:`closest_pairs` is the numpy reference of separation in formflight (``formflight
check``'s formation spacing; result datasets from ``results.separation.GRID_FROM`` drones
take its compiled mirror ``kernels.separation.closest_pairs_grid``, which gives the same
distances). It picks a method by the number of drones (:data:`KDTREE_FROM`, measured on
the 2-core development machine):

* ``"dense"`` (N < :data:`PAIRS_FROM`): every pair's distance, vectorised over a block
  of samples at once, the block sized so that its ``(block, N (N - 1) / 2)`` arrays stay
  under :data:`CHUNK_BYTES`;
* ``"pairs"`` (up to :data:`KDTREE_FROM`): per sample, every pair's distance by scipy's
  ``pdist`` (compiled; ``N (N - 1) / 2`` numbers of memory);
* ``"kdtree"`` (from :data:`KDTREE_FROM` drones): per sample, a
  :class:`scipy.spatial.cKDTree`, a bound on the closest distance from a few drones'
  nearest neighbours and every pair within it (``O(N log N)`` time and ``O(N)`` memory
  per sample, as long as few pairs are within the bound).

Both are exact (differences of coordinates, never the Gram-matrix shortcut, which loses
precision for far-off swarms) and agree with a plain double loop.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

Method = Literal["auto", "dense", "pairs", "kdtree"]
#: From this many drones on, ``"auto"`` computes each sample apart with ``pdist`` ...
PAIRS_FROM = 48
#: ... and from this many on, with a k-d tree (``benchmarks/separation.py``).
KDTREE_FROM = 550
#: Drones whose nearest neighbours bound the closest distance of the k-d tree method.
PROBES = 64
#: Most bytes of the pairwise-distance block of the dense method.
CHUNK_BYTES = 1 << 25


def closest_pairs(p: np.ndarray, method: Method = "auto") -> tuple[np.ndarray, np.ndarray]:
    """The minimum pairwise distance of each sample and the pair achieving it.

    ``p``: positions, shape (T, N, 3) in m (any number of coordinates works). Returns
    ``dist`` (T,) in m and ``pair`` (T, 2) of 0-based drone indexes ``i < j`` with
    ``|p[t, i] - p[t, j]| == dist[t]`` (on a tie, one of the tied pairs). Drones with a
    non-finite coordinate in a sample are left out of it; a sample with fewer than two
    finite drones gets ``nan`` and the pair ``(-1, -1)``.
    """
    p = np.asarray(p, dtype=float)
    if p.ndim != 3:
        raise ValueError(f"positions must have shape (time, drone, axis), got {p.shape}")
    T, n, _ = p.shape
    dist = np.full(T, np.nan)
    pair = np.full((T, 2), -1, dtype=np.int64)
    if n < 2 or T == 0:
        return dist, pair
    if method == "auto":
        method = "dense" if n < PAIRS_FROM else "pairs" if n < KDTREE_FROM else "kdtree"
    if method == "dense":
        _dense(p, dist, pair)
    elif method in ("pairs", "kdtree"):
        per_sample = _pairs if method == "pairs" else _kdtree
        for t in range(T):
            per_sample(p[t], t, dist, pair)
    else:
        raise ValueError(f"unknown method {method!r}")
    return dist, pair


def _dense(p: np.ndarray, dist: np.ndarray, pair: np.ndarray) -> None:
    """Fill ``dist`` and ``pair`` block by block of samples (every pair at once)."""
    T, n, d = p.shape
    iu, ju = np.triu_indices(n, k=1)
    block = max(1, CHUNK_BYTES // (3 * 8 * iu.size))
    for a in range(0, T, block):
        b = min(T, a + block)
        sq = np.zeros((b - a, iu.size))  # squared distance of every pair (i < j)
        for c in range(d):  # one coordinate at a time: contiguous gathers, small temporaries
            x = p[a:b, :, c]
            diff = x[:, iu] - x[:, ju]
            sq += diff * diff
        sq[np.isnan(sq)] = np.inf
        k = sq.argmin(axis=1)
        best = sq[np.arange(b - a), k]
        ok = np.isfinite(best)
        dist[a:b] = np.where(ok, np.sqrt(best), np.nan)
        pair[a:b, 0] = np.where(ok, iu[k], -1)
        pair[a:b, 1] = np.where(ok, ju[k], -1)


def _pairs(q: np.ndarray, t: int, dist: np.ndarray, pair: np.ndarray) -> None:
    """Sample ``t`` (positions ``q``, (N, d)) by every pair's distance (``pdist``)."""
    idx = np.flatnonzero(np.isfinite(q).all(axis=1))
    m = idx.size
    if m < 2:
        return
    import scipy.spatial.distance  # 0.2 s of imports, not for the dense method's swarms

    d = scipy.spatial.distance.pdist(q[idx])
    k = int(d.argmin())  # condensed index: row i starts at i m - i (i + 1) / 2
    rows = np.arange(m - 1)
    starts = rows * m - rows * (rows + 1) // 2
    i = int(np.searchsorted(starts, k, side="right")) - 1
    j = k - int(starts[i]) + i + 1
    dist[t] = float(d[k])
    pair[t] = (idx[i], idx[j])


def _kdtree(q: np.ndarray, t: int, dist: np.ndarray, pair: np.ndarray) -> None:
    """Sample ``t`` (positions ``q``, (N, d)) by a k-d tree: a bound ``r`` on the closest
    distance from the nearest neighbours of :data:`PROBES` drones, then every pair within
    ``r`` (:meth:`cKDTree.query_pairs`), of which the closest; about three times faster
    than asking every drone for its nearest neighbour."""
    idx = np.flatnonzero(np.isfinite(q).all(axis=1))
    if idx.size < 2:
        return
    import scipy.spatial

    pts = q[idx]
    tree = scipy.spatial.cKDTree(pts, balanced_tree=False, compact_nodes=False)
    probes = np.unique(np.linspace(0, idx.size - 1, min(PROBES, idx.size)).astype(np.int64))
    dd, nn = tree.query(pts[probes], k=2)
    # the probes' own distance 0 comes first, a duplicate's 0 too: the second column bounds
    r = float(dd[:, 1].min())
    if r == 0.0:  # two drones at one point (both columns at 0 from the probe): the closest
        # pair, found without listing every pair of a heap of coincident drones (N^2)
        p = int(np.argmin(dd[:, 1]))
        i, j = sorted((int(idx[nn[p, 0]]), int(idx[nn[p, 1]])))
        dist[t], pair[t] = 0.0, (i, j)
        return
    near = tree.query_pairs(r * (1.0 + 1e-9) + 1e-300, output_type="ndarray")
    diff = pts[near[:, 0]] - pts[near[:, 1]]
    d2 = np.sum(diff * diff, axis=1)
    k = int(d2.argmin())
    i, j = sorted((int(idx[near[k, 0]]), int(idx[near[k, 1]])))
    dist[t] = float(np.sqrt(np.sum((q[i] - q[j]) ** 2)))
    pair[t] = (i, j)
