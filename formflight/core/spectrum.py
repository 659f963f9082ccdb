"""The smallest real part of an eigenvalue of ``H = L_s + diag(a_i0)`` (a block of one
strongly connected component): dense for small blocks, certified Collatz-Wielandt bounds
from the Perron vector beyond (Arnoldi products, then shift-invert by a sparse LU)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

#: Strongly connected components of at most this many drones have the spectrum of their
#: block of ``H`` computed densely; larger ones by sparse iterations (ARPACK, the Perron
#: root of ``s I - H``), which :meth:`~.graph.Graph.spectrum_note` reports.
DENSE_SPECTRUM_MAX = 400
#: the largest relative gap of the certified bounds accepted before a second method
_BOUND_GAP = 1e-6
#: the most Arnoldi restarts of the products-only method before shift-invert takes over:
#: a graph of slow convergence (a grid of drones hearing their nearest, whose Perron gap
#: shrinks as 1/N) has a sparse LU of small fill (10 s -> 1 s at 100,000 drones), while an
#: expander (a random graph, whose LU would fill) converges well within them (at the first,
#: at 5,000-100,000 drones of 3-4 random in-neighbours; a grid of 100,000 had not after 12,
#: 1.5 s of products)
_ARNOLDI_RESTARTS = 3
#: the most solves with the LU of inverse iteration from the all-ones vector before
#: ARPACK's shift-invert takes over (a grid of 100,000 drones reached the gap in 7)
_INVERSE_STEPS = 30


def _collatz_wielandt(M: Any, x: np.ndarray) -> tuple[float, float]:
    """Bounds ``lo <= min Re eig(M) <= hi`` of an irreducible M-matrix ``M`` from any
    vector: ``min_i (M x)_i / x_i`` and ``max_i ...`` with ``x = |x|`` (valid for every
    positive ``x``; tight when ``x`` is the Perron vector)."""
    x = np.abs(np.real(x)).ravel()
    if not np.all(x > 0):
        return -math.inf, math.inf
    r = (M @ x) / x
    return float(r.min()), float(r.max())


def min_re_eig(H: Any) -> float:
    """Smallest real part of an eigenvalue of ``H`` (dense or sparse), a (block of the)
    matrix ``L_s + diag(a_i0)`` of one strongly connected component: dense up to
    :data:`DENSE_SPECTRUM_MAX` rows; beyond, from the Perron vector, certified.

    ``H`` has non-positive off-diagonal entries and is diagonally dominant by rows (an
    irreducible M-matrix): its eigenvalue of smallest real part is real, with a positive
    eigenvector, and any positive ``x`` bounds it by ``min_i (Hx)_i / x_i <= lambda <=
    max_i (Hx)_i / x_i`` (Collatz-Wielandt). ARPACK gives ``x`` as the Perron vector of the
    non-negative ``s I - H`` (``s = max_i H_ii``; only products with ``H``, at most
    :data:`_ARNOLDI_RESTARTS` restarts), or, when it has not converged by then or its
    bounds are not within :data:`_BOUND_GAP` (relative) of each other (a non-normal ``H``
    whose leftmost eigenvalues crowd), by shift-invert about 0 (a sparse LU of ``H``; the
    eigenvalue of smallest real part of an M-matrix is also its smallest in modulus):
    inverse iteration from all ones, and ARPACK on ``H^-1`` if that has not reached the
    gap in :data:`_INVERSE_STEPS` solves. The lower bound is returned: it is never above
    the true value, and within :data:`_BOUND_GAP` of it whichever method gave it.
    """
    import scipy.sparse

    n = H.shape[0]
    if n <= DENSE_SPECTRUM_MAX:
        dense = H.toarray() if scipy.sparse.issparse(H) else np.asarray(H)
        return float(np.linalg.eigvals(dense).real.min())
    import scipy.sparse.linalg

    M = scipy.sparse.csr_array(H, dtype=float)
    shift = float(M.diagonal().max())
    B = scipy.sparse.csr_array(scipy.sparse.identity(n, format="csr") * shift - M)
    lo, hi = -math.inf, math.inf
    try:
        _, vec = scipy.sparse.linalg.eigs(
            B, k=1, which="LR", tol=1e-12, ncv=min(n - 1, 40), maxiter=_ARNOLDI_RESTARTS,
            v0=np.ones(n),  # positive, as the Perron vector; and deterministic
        )  # fmt: skip
        lo, hi = _collatz_wielandt(M, vec)
    except scipy.sparse.linalg.ArpackNoConvergence:
        pass
    if not _tight(lo, hi):
        lo, hi = _shift_invert(M, lo, hi)
    return lo if math.isfinite(lo) else math.nan


def _shift_invert(M: Any, lo: float, hi: float) -> tuple[float, float]:
    """Tighter Collatz-Wielandt bounds of ``M`` than ``lo, hi`` (when found) from vectors
    toward the Perron vector of ``M^-1`` (by its sparse LU): inverse iteration, then, if
    that has not reached :data:`_BOUND_GAP`, ARPACK on ``M^-1``."""
    import scipy.sparse
    import scipy.sparse.linalg

    try:
        lu = scipy.sparse.linalg.splu(scipy.sparse.csc_array(M))
    except RuntimeError:  # singular: no eigenvalue of smallest real part above 0
        return lo, hi
    lo, hi = _inverse_iteration(M, lu.solve, lo, hi)
    if _tight(lo, hi):
        return lo, hi
    try:
        op = scipy.sparse.linalg.LinearOperator(M.shape, matvec=lu.solve, dtype=float)
        _, vec = scipy.sparse.linalg.eigs(op, k=1, which="LM", tol=1e-12, v0=np.ones(M.shape[0]))
        lo2, hi2 = _collatz_wielandt(M, vec)
        if hi2 - lo2 < hi - lo:
            lo, hi = lo2, hi2
    except (scipy.sparse.linalg.ArpackNoConvergence, RuntimeError):
        pass
    return lo, hi


def _tight(lo: float, hi: float) -> bool:
    """The bounds ``lo <= lambda <= hi`` within :data:`_BOUND_GAP` of each other."""
    return math.isfinite(hi - lo) and hi - lo <= _BOUND_GAP * max(abs(hi), 1e-300)


def _inverse_iteration(
    M: Any, solve: Callable[[np.ndarray], np.ndarray], lo: float, hi: float
) -> tuple[float, float]:
    """The tightest Collatz-Wielandt bounds of ``M`` (N, N), from ``lo, hi``, over the
    iterates ``x <- M^-1 x`` from all ones (``solve``: ``M^-1`` by its LU), until within
    :data:`_BOUND_GAP` or after :data:`_INVERSE_STEPS`: ``M^-1`` of an irreducible
    M-matrix is positive, so every iterate is, and they turn toward its Perron vector,
    the eigenvector of ``M``'s eigenvalue of smallest real part."""
    x = np.ones(M.shape[0])
    for _ in range(_INVERSE_STEPS):
        x = solve(x)
        x = x / np.abs(x).max()
        lo2, hi2 = _collatz_wielandt(M, x)
        if hi2 - lo2 < hi - lo or not math.isfinite(hi - lo):
            lo, hi = lo2, hi2
        if _tight(lo, hi):
            break
    return lo, hi
