"""GainSolver: the observer and controller gains of every drone from its ``alpha_i``."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Literal

import numpy as np

from ..core.controller import augmented_system, axis_system, controller_riccati, feedback_gain
from ..core.observer import observer_care, observer_gain, observer_riccati
from ..errors import RiccatiError
from ..kernels import gains_batch, packing
from .chord import ChordCare

#: ``"reference"``: scipy's solver per drone on the full 21x21 equation (the plain path);
#: ``"fast"``: batched Hamiltonian solves, with the exact 3 x (7x7) split when it applies.
RiccatiMethod = Literal["reference", "fast"]


def _isotropic(M: np.ndarray) -> np.ndarray | None:
    """Scalars ``c`` with ``M = c I3`` for every matrix of the stack, else ``None``."""
    c = M[..., 0, 0]
    return c if np.array_equal(M, c[..., None, None] * np.eye(3)) else None


@dataclass
class _GainMemo:
    """Each drone's last gains and the ``alpha`` they were formed at (NaN: none)."""

    alpha_at: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    L: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    K: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 0)))


@dataclass(frozen=True, eq=False)
class GainSolver:
    """Computes ``(L_i, K_i)`` from ``alpha_i`` for fixed nominal parameters.

    ``E_nom, Gamma_nom`` (N, 3, 3) and ``kappa`` (N,) for N drones (or (3, 3) and () for
    one). The fast path solves both Riccati equations of each drone by compiled chord
    iterations warm-started from that drone's last solutions (:class:`riccati.ChordCare`,
    :func:`kernels.drone_gains`), on three identical axis equations when
    ``E_i^o, Gamma_i^o`` are multiples of ``I3``. Results do not depend on that history
    beyond rounding, since every solution is iterated to a relative Riccati residual of
    1e-13 and polished once more.
    """

    E_nom: np.ndarray
    Gamma_nom: np.ndarray
    kappa: np.ndarray
    method: RiccatiMethod = "fast"
    _observer: ChordCare = field(default_factory=lambda: ChordCare("observer"), repr=False)
    _controller: ChordCare = field(default_factory=lambda: ChordCare("controller"), repr=False)
    _memo: _GainMemo = field(default_factory=lambda: _GainMemo(), repr=False)

    @cached_property
    def _scalars(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(e_i, gamma_i)`` when every ``E_i^o = e_i I3`` and ``Gamma_i^o = gamma_i I3``."""
        e, g = _isotropic(np.asarray(self.E_nom)), _isotropic(np.asarray(self.Gamma_nom))
        return None if e is None or g is None else (e, g)

    @cached_property
    def _params(self) -> tuple[np.ndarray, ...]:
        """Per-drone ``(e, g, E_nom, Gamma_nom, kappa)`` as contiguous (D, ...) arrays."""
        kappa = np.array(self.kappa, dtype=float).reshape(-1)
        d = kappa.size
        # own writable copies: numba compiles read-only arrays as another type
        E = np.array(np.broadcast_to(self.E_nom, (d, 3, 3)), dtype=float)
        G = np.array(np.broadcast_to(self.Gamma_nom, (d, 3, 3)), dtype=float)
        if self._scalars is None:
            e, g = np.zeros(d), np.zeros(d)
        else:
            e, g = (np.array(x, dtype=float).reshape(-1) for x in self._scalars)
        return e, g, E, G, kappa

    @property
    def drones(self) -> int:
        """How many drones' parameters this solver holds (its cache rows)."""
        return int(np.asarray(self.kappa).size)

    def _controller_care(
        self, alpha: np.ndarray, rows: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        e, g, E, G, _ = self._params
        if self._scalars is not None:
            a, b = axis_system(alpha, e[rows], g[rows])
            return a, b, np.eye(a.shape[-1]), np.eye(1)
        Abar, Bbar = augmented_system(alpha, E[rows], G[rows])
        return Abar, Bbar, np.eye(Abar.shape[-1]), np.eye(3)

    def restart(self, alpha: np.ndarray, rows: np.ndarray) -> None:
        """Drones ``rows`` (M,) start again from Hamiltonian solutions at ``alpha`` (M, phi)."""
        phi = alpha.shape[-1]
        n = 2 + phi + 1 if self._scalars is not None else 6 + 3 * (phi + 1)
        self._observer.ensure(self.drones, phi)
        self._controller.ensure(self.drones, n)
        memo = self._memo
        if memo.alpha_at.shape != (self.drones, phi):
            memo.alpha_at = np.full((self.drones, phi), np.nan)
            memo.L = np.zeros((self.drones, phi))
            memo.K = np.zeros((self.drones, 3, 6 + 3 * (phi + 1)))
        memo.alpha_at[rows] = np.nan
        self._observer.restart(*observer_care(alpha), rows)
        self._controller.restart(*self._controller_care(alpha, rows), rows)

    def kernel_args(self, phi: int) -> tuple[Any, ...]:
        """The ``gains`` tuple of :func:`kernels.drone_gains` (caches, parameters, memo)."""
        e, g, E, G, kappa = self._params
        o, c = self._observer, self._controller
        if o.X.shape[-1] != phi:
            raise ValueError("kernel_args before the first restart")
        n = c.X.shape[-1]
        opack = (packing(phi)[2], *packing(phi)[:2])
        cpack = (packing(n)[2], *packing(n)[:2])
        return (
            self._scalars is not None, e, g, E, G, kappa,
            o.X, o.Jinv, o.fresh, c.X, c.Jinv, c.fresh, opack, cpack, o.tol, o.max_iter,
            self._memo.alpha_at, self._memo.L, self._memo.K,
        )  # fmt: skip

    def invalidate(self, rows: np.ndarray) -> None:
        """Forget the solutions of drones ``rows``: the next call restarts them."""
        self._observer.valid[rows] = False
        self._controller.valid[rows] = False
        self._memo.alpha_at[rows] = np.nan

    def prepare(self, alpha: np.ndarray, rows: np.ndarray) -> None:
        """Restart the drones among ``rows`` that have no solution to start from yet."""
        phi = alpha.shape[-1]
        if self._observer.X.shape[-1] != phi or self._observer.X.shape[0] != self.drones:
            self.restart(alpha, rows)
            return
        cold = ~(self._observer.valid[rows] & self._controller.valid[rows])
        if cold.any():
            self.restart(alpha[cold], rows[cold])

    def _fast(self, a: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        M, phi = a.shape
        a = np.ascontiguousarray(a, dtype=float)
        L = np.empty((M, phi))
        K = np.empty((M, 3, 6 + 3 * (phi + 1)))
        status = np.zeros(M, dtype=np.int64)
        for attempt in range(2):
            self.prepare(a, rows)
            try:
                gains_batch(a, rows, self.kernel_args(phi), L, K, status)
            except np.linalg.LinAlgError:  # a singular Lyapunov operator
                status[:] = 2
            failed = np.flatnonzero(status)
            if failed.size == 0:
                break
            if attempt == 0:
                self.restart(a[failed], rows[failed])  # raises RiccatiError if that fails
                continue
            what = "observer" if status[failed[0]] == 1 else "controller"
            self._observer.valid[rows[failed]] = False
            raise RiccatiError(
                f"{what} Riccati iteration did not converge from the Hamiltonian solution "
                "(ill-conditioned equation)",
                (int(rows[failed[0]]),),
            )
        return L, K

    def _fast_series(self, a: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Drones repeated along ``a`` (M, phi), e.g. a time series: each solve warm-starts
        from the row before of the same drone. A failure restarts row block by row block."""
        M, phi = a.shape
        a = np.ascontiguousarray(a, dtype=float)
        L = np.empty((M, phi))
        K = np.empty((M, 3, 6 + 3 * (phi + 1)))
        status = np.zeros(M, dtype=np.int64)
        d = self.drones
        self.prepare(a[:d], rows[:d])
        try:
            gains_batch(a, rows, self.kernel_args(phi), L, K, status)
        except np.linalg.LinAlgError:
            status[:] = 2
        if status.any():
            for k in range(0, M, d):
                L[k : k + d], K[k : k + d] = self._fast(a[k : k + d], rows[k : k + d])
        return L, K

    def __call__(
        self, alpha: np.ndarray, index: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``L`` (..., phi) and ``K`` (..., 3, 6 + 3(phi+1)) for ``alpha`` (..., phi).

        ``alpha``'s leading shape is that of the parameters (or ends with it); with
        ``index`` (M,), ``alpha`` (M, phi) holds only the drones ``index`` (each at most once).
        """
        lead, phi = alpha.shape[:-1], alpha.shape[-1]
        a = alpha.reshape(-1, phi)
        if index is None:
            rows = np.arange(a.shape[0]) % self.drones
        else:
            rows = np.asarray(index, dtype=np.int64).reshape(-1)
        if self.method == "reference":
            _, _, E, G, kappa = self._params
            try:
                L = observer_gain(observer_riccati(a, "scipy"))
                Lam, Bbar = controller_riccati(a, E[rows], G[rows], "scipy")
            except RiccatiError as exc:  # report the drone, not the position in the stack
                raise RiccatiError(str(exc), (int(rows[exc.index[0]]),)) from None
            K = feedback_gain(Lam, Bbar, kappa[rows])
        elif a.shape[0] > self.drones and index is None:  # e.g. (time, drone)
            L, K = self._fast_series(a, rows)
        else:
            L, K = self._fast(a, rows)
        return L.reshape(*lead, phi), K.reshape(*lead, *K.shape[-2:])
