"""The exact minimum-sum-of-squares assignment of many drones on a sparse candidate set.

The dense solver needs the (N, N) matrix and about N^3 time (800 MB and a quarter of an
hour at 10,000 drones). This one keeps a few candidate slots per drone and proves, against
the whole matrix, that no slot left out could lower the sum:

1. **Candidates.** The assignment of least ``sum |b_sigma(i) - a_i|^2`` is the one of
   largest ``sum a_i . b_sigma(i)`` (the squares of each point are summed once whatever
   ``sigma``). The drones' cloud is moved by the optimal-transport map between the
   Gaussians of the two clouds (their means and covariances, a linear map that is the
   gradient of a convex function like the assignment's own), and each drone keeps its
   :data:`NEAREST` nearest slots to where the map takes it, each slot its nearest
   drones, and every drone its own index slot (so that a full matching always exists).
2. **Matching with prices.** The least full matching on the candidates by shortest
   augmenting paths (:func:`formflight.kernels.assign.augment`), with prices ``u``
   (drones) and ``v`` (slots) in m^2 such that ``c_ij - u_i - v_j >= 0`` on every
   candidate and ``= 0`` on the matched ones.
3. **Pricing.** Every pair ``(i, j)`` of the whole matrix (a row at a time, never held:
   :func:`formflight.kernels.assign.price_rows`) with ``c_ij - u_i - v_j < 0`` could
   lower the sum: the most negative :data:`ADD_PER_ROW` of each drone join the
   candidates, the drones they undercut are set free and matched again, warm from the
   prices. When none is left the matching is the optimum of the whole problem (linear
   programming duality).

Any prices give the lower bound ``sum_j v_j + sum_i min_j (c_ij - v_j)`` on the sum of
every assignment (weak duality): it is computed with the pricing, so the gap is measured,
not assumed, also if the rounds run out (:data:`MAX_ROUNDS`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formflight.kernels.assign import (
    NO_MATCHING,
    augment,
    initial_prices,
    price_rows,
    reprice_rows,
)

#: Candidate slots per drone (and drones per slot) at the start.
NEAREST = 16
#: Slots kept around each slot a drone gets by ranks along a principal axis.
AROUND = 4
#: The most pairs a drone gains per pricing round.
ADD_PER_ROW = 32
#: The most rounds of matching and pricing.
MAX_ROUNDS = 60
#: The most entries of the cost matrix held at once by the pricing (16 MiB of float64).
BLOCK_ENTRIES = 1 << 21
_EPS = float(np.finfo(float).eps)


@dataclass(frozen=True)
class SparseResult:
    """``slot`` (N,) int: the slot of each drone; ``lower_bound`` in m^2 on the sum of
    squared distances of every assignment; ``rounds``: matchings solved;
    ``candidates``: drone-slot pairs kept at the end."""

    slot: np.ndarray
    lower_bound: float
    rounds: int
    candidates: int


def _gaussian_map(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a`` (N, 3) moved by the optimal-transport map between the Gaussians of the two
    clouds' means and covariances (``T = S^-1/2 (S^1/2 Sb S^1/2)^1/2 S^-1/2``, ``S`` the
    covariance of ``a`` made positive definite), a gradient of a convex function like
    the least-squares assignment itself."""
    ca = a - a.mean(axis=0)
    cb = b - b.mean(axis=0)
    sa = ca.T @ ca / len(a)
    sb = cb.T @ cb / len(b)
    floor = 1e-6 * max(float(np.trace(sa)), float(np.trace(sb)), 1e-300)
    w, q = np.linalg.eigh(sa)
    w = np.maximum(w, floor)
    half = (q * np.sqrt(w)) @ q.T
    ihalf = (q / np.sqrt(w)) @ q.T
    w2, q2 = np.linalg.eigh(half @ sb @ half)
    mid = (q2 * np.sqrt(np.maximum(w2, 0.0))) @ q2.T
    return ca @ (ihalf @ mid @ ihalf) + b.mean(axis=0)


def _rank_targets(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The slot each drone gets by matching ranks along each principal axis of the two
    clouds (the least-squares assignment of the projections on that axis, exact in one
    dimension), (N, 6) int: a vertical ring over a ground grid, whose covariance looks
    like a disc's, pairs drones and slots by their order across the ring this way."""
    axes = []
    for p in (a, b):
        c = p - p.mean(axis=0)
        axes.append(np.linalg.eigh(c.T @ c)[1].T)
    out = np.empty((len(a), 6), np.int64)
    for k, w in enumerate(np.concatenate(axes)):
        out[np.argsort(a @ w, kind="stable"), k] = np.argsort(b @ w, kind="stable")
    return out


def initial_candidates(a: np.ndarray, b: np.ndarray, k: int = NEAREST) -> np.ndarray:
    """Candidate pairs as sorted keys ``i * N + j``, (M,) int64, from drones ``a`` and
    slots ``b`` ((N, 3) m): each drone's ``k`` nearest slots to where the Gaussian map
    takes it and each slot's ``k`` nearest drones so mapped; the slot each drone gets by
    ranks along each principal axis, and that slot's :data:`AROUND` nearest slots; every
    index pair ``(i, i)``."""
    import scipy.spatial

    n = len(a)
    k = min(k, n)
    an = _gaussian_map(a, b)
    tree_b = scipy.spatial.cKDTree(b)
    _, near_b = tree_b.query(an, k)
    _, near_a = scipy.spatial.cKDTree(an).query(b, k)
    ranks = _rank_targets(a, b)
    _, around = tree_b.query(b, min(AROUND, n))
    around = np.asarray(around, np.int64).reshape(n, -1)[ranks].reshape(n, -1)
    idx = np.arange(n, dtype=np.int64)
    rows = np.concatenate(
        [
            np.repeat(idx, k),
            np.asarray(near_a, np.int64).ravel(),
            np.repeat(idx, around.shape[1]),
            idx,
        ]
    )
    cols = np.concatenate(
        [np.asarray(near_b, np.int64).ravel(), np.repeat(idx, k), around.ravel(), idx]
    )
    return _sorted_unique(rows * n + cols)


def _sorted_unique(keys: np.ndarray) -> np.ndarray:
    """``keys`` (M,) int64 sorted, each once (a sort: numpy's hashed ``unique`` took
    seconds on millions of keys)."""
    k = np.sort(keys)
    return k[np.r_[True, k[1:] != k[:-1]]] if k.size else k


def _costs(a: np.ndarray, b: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    d = a[rows] - b[cols]
    return np.einsum("ij,ij->i", d, d)


def sparse_assignment(a: np.ndarray, b: np.ndarray) -> SparseResult:
    """The assignment of least sum of squared distances from drones at ``a`` (N, 3) m to
    distinct slots ``b`` (N, 3) m, exact with its lower bound (the module's steps).
    Inputs are taken as checked (:func:`formflight.shows.assign.solve_assignment`)."""
    a = np.array(a, dtype=float, order="C")  # writable: numba types read-only apart
    b = np.array(b, dtype=float, order="C")
    n = len(a)
    keys = initial_candidates(a, b)
    u, v = np.zeros(n), np.zeros(n)
    col_of_row = np.full(n, -1, np.int64)
    row_of_col = np.full(n, -1, np.int64)
    bound = -float("inf")
    rounds = 0
    tol = 0.0
    while True:
        rows, cols = keys // n, keys % n
        c = _costs(a, b, rows, cols)
        ptr = np.searchsorted(rows, np.arange(n + 1)).astype(np.int64)
        if rounds == 0:
            initial_prices(ptr, cols, c, u, v, col_of_row, row_of_col)
        else:
            reprice_rows(ptr, cols, c, u, v, col_of_row, row_of_col, tol)
        if augment(ptr, cols, c, u, v, col_of_row, row_of_col) == NO_MATCHING:
            raise ArithmeticError("no full matching on the candidates, which hold (i, i)")
        rounds += 1
        mine = _costs(a, b, np.arange(n), col_of_row)
        scale = float(c.max()) + float(np.abs(u).max()) + float(np.abs(v).max())
        tol = 8.0 * _EPS * scale
        ni, nj, _, lo = price_rows(a, b, u, v, tol, ADD_PER_ROW)
        bound = max(bound, float(v.sum()) + lo)
        new = ni * n + nj
        grown = _sorted_unique(np.concatenate([keys, new]))
        if grown.size == keys.size or rounds >= MAX_ROUNDS:
            break
        keys = grown
    cost = float(mine.sum())
    return SparseResult(col_of_row.copy(), min(bound, cost), rounds, int(keys.size))
