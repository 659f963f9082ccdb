"""Warm-started chord iterations for stacks of Riccati equations (the compiled path).

:class:`ChordCare` keeps, per system of a stack, the last solution and chord operator,
and restarts a system from the checked Hamiltonian solution of :mod:`core.care` when it
is new or its iteration fails.
"""

from __future__ import annotations

import numpy as np

from ..core.care import _gram, check_solution, solve_care_hamiltonian
from ..errors import RiccatiError
from ..kernels import CareCache, Chord, care_chord_batch, packing, slow_ratio
from .parts import distinct
from .retry import restart_once


class ChordCare:
    """Stabilising CARE solutions for a stack of systems that drift slowly between calls.

    Each call iterates ``X <- X - J^-1 F(X)`` from the previous call's solution, with
    ``F`` the Riccati residual and ``J^-1`` the inverse Fréchet derivative (the Lyapunov
    operator of ``A - G X``) kept from an earlier call: a chord method, linearly
    convergent at a rate proportional to how far the systems drifted since ``J`` was
    formed. A system's ``J`` is re-formed (a true Newton step) when a step gains less
    than 10x (5x above ``kernels.care.SMALL_N``). A system seen for the first time, or
    whose iteration fails, restarts from the batched Hamiltonian solver, with the residual
    checked (:func:`retry.restart_once`). The iteration stops once the relative residual is
    below ``tol`` and then takes one more (free) chord step with the residual it just
    computed: the solution must be accurate to rounding, not just to ``tol``, because the
    gains multiply large states and a history-dependent error shows up as noise in the
    ODE's right-hand side (it cost DOP853 2.8x more evaluations on the paper scenario).
    ``J^-1`` has ``(n(n+1)/2)^2`` entries per system (53,361 for the full 21x21 controller
    equation). The iterations are compiled (:func:`kernels.care_chord`).

    The stack is ``(M, n, n)``; ``index`` (M,) says which systems of a cache of ``size``
    these are (default: all of them), so a caller can refresh a subset. The same cache
    row may appear several times in ``index``: those systems are solved in order, each
    warm-started from the one before.
    """

    def __init__(self, what: str, tol: float = 1e-13, max_iter: int = 30) -> None:
        self.what = what
        self.tol = tol
        self.max_iter = max_iter
        self.X = np.zeros((0, 0, 0))  # (size, n, n) last solutions
        self.Jinv = np.zeros((0, 0, 0))  # (size, ns, ns) kept chord operators
        self.fresh = np.zeros(0, dtype=bool)  # Jinv must be re-formed before use
        self.valid = np.zeros(0, dtype=bool)  # X holds a solution to start from

    def ensure(self, size: int, n: int) -> None:
        """Size the cache for ``size`` systems of order ``n`` (emptying it if it changes)."""
        if self.X.shape[:2] != (size, n):
            ns = n * (n + 1) // 2
            self.X = np.zeros((size, n, n))
            self.Jinv = np.zeros((size, ns, ns))
            self.fresh = np.zeros(size, dtype=bool)
            self.valid = np.zeros(size, dtype=bool)

    @property
    def chord(self) -> Chord:
        """The iteration's stopping and re-forming rule for this cache's order."""
        return Chord(self.tol, self.max_iter, slow_ratio(self.X.shape[-1]))

    @property
    def cache(self) -> CareCache:
        """The cache as the kernels take it."""
        return CareCache(self.X, self.Jinv, self.fresh, packing(self.X.shape[-1]))

    def restart(
        self, A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, index: np.ndarray
    ) -> None:
        """Cache rows ``index`` start again from the Hamiltonian solutions (checked).

        Equal systems are solved once (a swarm starts with every ``alpha_i = 0``: one
        equation per distinct nominal plant); each solution is that of its own system
        alone."""
        M = A.shape[0]
        parts = [np.broadcast_to(x, (M, *x.shape[-2:])).reshape(M, -1) for x in (A, B, Q, R)]
        first, inverse = distinct(np.concatenate(parts, axis=1))

        def one(x: np.ndarray) -> np.ndarray:
            return np.broadcast_to(x, (M, *x.shape[-2:]))[first]

        Au, Bu, Qu, Ru = one(A), one(B), one(Q), one(R)
        try:
            X = solve_care_hamiltonian(Au, Bu, Qu, Ru)
        except np.linalg.LinAlgError as exc:  # no stable invariant subspace to speak of
            raise RiccatiError(
                f"{self.what} Riccati equation not solved ({exc})", (int(index[0]),)
            ) from None
        try:
            check_solution(Au, Bu, Qu, Ru, X, self.what)
        except RiccatiError as exc:
            raise RiccatiError(str(exc), (int(index[first[exc.index[0]]]),)) from None
        self.X[index] = X[inverse]
        self.fresh[index] = True
        self.valid[index] = True

    def __call__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        Q: np.ndarray,
        R: np.ndarray,
        index: np.ndarray | None = None,
        size: int | None = None,
    ) -> np.ndarray:
        M, n = A.shape[0], A.shape[-1]
        B = np.broadcast_to(B, (M, *B.shape[-2:]))
        Q = np.ascontiguousarray(np.broadcast_to(Q, (M, n, n)), dtype=float)
        R = np.broadcast_to(R, (M, *R.shape[-2:]))
        A = np.ascontiguousarray(A, dtype=float)
        if index is None:
            index, size = np.arange(M), M
        index = np.asarray(index, dtype=np.int64)
        self.ensure(int(size if size is not None else index.max() + 1), n)
        cold = ~self.valid[index]
        if cold.any():
            self.restart(A[cold], B[cold], Q[cold], R[cold], index[cold])
        G = np.ascontiguousarray(np.broadcast_to(_gram(B, R), (M, n, n)))
        chord = self.chord
        out = np.empty_like(A)
        todo = np.arange(M)

        def run() -> np.ndarray:
            status, out[todo] = care_chord_batch(
                A[todo], G[todo], Q[todo], self.cache, index[todo], chord
            )
            return todo[np.flatnonzero(status)]

        def restart(failed: np.ndarray) -> None:
            nonlocal todo
            self.restart(A[failed], B[failed], Q[failed], R[failed], index[failed])
            todo = failed

        again = restart_once(run, restart)
        if again.size:
            self.valid[index[again]] = False
            raise RiccatiError(
                f"{self.what} Riccati iteration did not converge from the Hamiltonian "
                "solution (ill-conditioned equation)",
                (int(index[again[0]]),),
            )
        return out
