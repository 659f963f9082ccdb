"""The gains backends: the drones' ``(L_i, K_i)`` from their ``alpha_i``, and the per-drone
sampled-data law that uses them, by the plain reference or by the compiled kernels.

:func:`solver_for` is where the reference/compiled choice is made, once: it constructs a
:class:`ReferenceGains` (``riccati = "reference"``) or a :class:`CompiledGains`
(``"fast"``). Both implement the one interface :class:`GainSolver` declares: ``__call__``
(the gains), :meth:`~GainSolver.drone_model` and :meth:`~GainSolver.drone_tick` (one
drone's sampled-data law), and :meth:`~GainSolver.pick`, by which an engine runs its own
reference or compiled implementation without asking which backend it has.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import ClassVar, Literal, TypeVar

import numpy as np

from ..core.care import solve_care_scipy
from ..core.controller import (
    augmented_system,
    axis_system,
    control,
    controller_riccati,
    feedback_gain,
)
from ..core.law import ControllerModel, controller_model, controller_tick
from ..core.observer import observer_care, observer_gain, observer_riccati
from ..errors import FormflightError, RiccatiError
from ..kernels import (
    CONTROLLER_FAILED,
    OBSERVER_FAILED,
    DroneLaw,
    DroneState,
    GainArgs,
    GainMemo,
    Nominal,
    drone_model,
    drone_tick,
    gains_batch,
)
from .chord import ChordCare
from .parts import over_parts, spread
from .retry import restart_once

#: ``"reference"``: scipy's solver per drone on the full 21x21 equation (the plain path);
#: ``"fast"``: compiled chord iterations, with the exact 3 x (7x7) split when it applies.
RiccatiMethod = Literal["reference", "fast"]

T = TypeVar("T")
_NONE = np.zeros(0, dtype=np.int64)  # no drone failed


def _isotropic(M: np.ndarray) -> np.ndarray | None:
    """Scalars ``c`` with ``M = c I3`` for every matrix of the stack, else ``None``."""
    c = M[..., 0, 0]
    return c if np.array_equal(M, c[..., None, None] * np.eye(3)) else None


@dataclass(frozen=True, eq=False)
class GainSolver(ABC):
    """Computes ``(L_i, K_i)`` from ``alpha_i`` for fixed nominal parameters.

    ``E_nom, Gamma_nom`` (N, 3, 3) and ``kappa`` (N,) for N drones (or (3, 3) and () for
    one). The interface of the two backends, :class:`ReferenceGains` and
    :class:`CompiledGains`; :func:`solver_for` makes the choice.
    """

    E_nom: np.ndarray
    Gamma_nom: np.ndarray
    kappa: np.ndarray
    #: the ``SimulationSettings.riccati`` spelling of this backend
    name: ClassVar[RiccatiMethod]

    @cached_property
    def _scalars(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(e_i, gamma_i)`` when every ``E_i^o = e_i I3`` and ``Gamma_i^o = gamma_i I3``."""
        e, g = _isotropic(np.asarray(self.E_nom)), _isotropic(np.asarray(self.Gamma_nom))
        return None if e is None or g is None else (e, g)

    @property
    def isotropic(self) -> bool:
        """Every ``E_i^o, Gamma_i^o`` is a multiple of ``I3`` (the controller equation splits)."""
        return self._scalars is not None

    @cached_property
    def _params(self) -> Nominal:
        """Per-drone nominal parameters as contiguous (D, ...) arrays."""
        kappa = np.array(self.kappa, dtype=float).reshape(-1)
        d = kappa.size
        # own writable C-ordered copies: numba compiles read-only or strided arrays as
        # other types (the kernels warmed up on one layout would compile again on another)
        E = np.array(np.broadcast_to(self.E_nom, (d, 3, 3)), dtype=float, order="C")
        G = np.array(np.broadcast_to(self.Gamma_nom, (d, 3, 3)), dtype=float, order="C")
        if self._scalars is None:
            e, g = np.zeros(d), np.zeros(d)
        else:
            e, g = (np.array(x, dtype=float).reshape(-1) for x in self._scalars)
        return Nominal(self._scalars is not None, e, g, E, G, kappa)

    @property
    def drones(self) -> int:
        """How many drones' parameters this solver holds (its cache rows)."""
        return int(np.asarray(self.kappa).size)

    def __call__(
        self, alpha: np.ndarray, index: np.ndarray | None = None, threads: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """``L`` (..., phi) and ``K`` (..., 3, 6 + 3(phi+1)) for ``alpha`` (..., phi).

        ``alpha``'s leading shape is that of the parameters (or ends with it, e.g. a time
        series); with ``index`` (M,), ``alpha`` (M, phi) holds only the drones ``index``
        (each at most once). ``threads``: the compiled backend splits the drones' solves
        over that many threads (:func:`parts.over_parts`; the numbers are those of one).
        """
        lead, phi = alpha.shape[:-1], alpha.shape[-1]
        a = alpha.reshape(-1, phi)
        if index is None:
            rows = np.arange(a.shape[0]) % self.drones
        else:
            rows = np.asarray(index, dtype=np.int64).reshape(-1)
        series = a.shape[0] > self.drones and index is None
        L, K = self._gains(a, rows, series, threads)
        return L.reshape(*lead, phi), K.reshape(*lead, *K.shape[-2:])

    def each(
        self, alpha: np.ndarray, threads: int = 1
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every drone's gains at ``alpha`` (D, phi), one batch, each drone on its own:
        ``L`` (D, phi), ``K`` (D, 3, 6 + 3(phi+1)) and ``solved`` (D,). A drone whose
        equations are not solved (:class:`RiccatiError`, a singular system) gets NaN gains
        and ``solved`` False instead of failing the others: the drone an error names is
        tried alone and the rest solved again in two halves (drones already solved are
        answered from their memo), an error naming none halves the batch; a drone alone
        that fails is the one not solved."""
        D, phi = alpha.shape
        L = np.full((D, phi), np.nan)
        K = np.full((D, 3, 6 + 3 * (phi + 1)), np.nan)
        solved = np.zeros(D, dtype=bool)
        todo = [np.arange(D)]
        while todo:
            rows = todo.pop()
            try:
                L[rows], K[rows] = self(alpha[rows], rows, threads)
                solved[rows] = True
            except (FormflightError, np.linalg.LinAlgError, ArithmeticError, ValueError) as exc:
                if rows.size == 1:
                    continue  # this drone's equations: not solved
                named = getattr(exc, "index", ())
                alone = rows == named[0] if named else np.zeros(rows.size, dtype=bool)
                rest = rows[~alone]
                half = (rest.size + 1) // 2
                todo += [part for part in (rows[alone], rest[:half], rest[half:]) if part.size]
        return L, K, solved

    @abstractmethod
    def _gains(
        self, a: np.ndarray, rows: np.ndarray, series: bool, threads: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """``L`` (M, phi), ``K`` (M, 3, n) of the drones ``rows`` (M,) at ``a`` (M, phi);
        ``series``: drones repeat along ``a`` (a time series); ``threads`` as
        :meth:`__call__`."""

    @abstractmethod
    def drone_model(
        self, alpha: np.ndarray, L: np.ndarray, K: np.ndarray, law: DroneLaw, dt: float
    ) -> ControllerModel:
        """One drone's exact ZOH model over ``dt`` (:func:`core.law.controller_model`)."""

    @abstractmethod
    def drone_tick(
        self,
        model: ControllerModel,
        x: DroneState,
        ia: np.ndarray,
        ip: np.ndarray,
        law: DroneLaw,
        dt: float,
    ) -> tuple[np.ndarray, DroneState]:
        """One controller period of one drone: the control ``u`` (3,) it applies and its
        state after the period (its controller state advanced with the innovations
        ``ia`` (phi,), ``ip`` (3,) held; :func:`core.law.controller_tick`)."""

    @abstractmethod
    def pick(
        self,
        reference: Callable[[ReferenceGains], T],
        compiled: Callable[[CompiledGains], T],
    ) -> T:
        """``reference(self)`` or ``compiled(self)``, whichever this backend is: an engine
        passes its two implementations and gets the one that runs on these gains."""


@dataclass(frozen=True, eq=False)
class ReferenceGains(GainSolver):
    """The plain path: scipy's solver per drone on the full ``6 + 3(phi+1)`` equation, and
    the numpy per-drone law of :mod:`core.law`."""

    name: ClassVar[RiccatiMethod] = "reference"

    def _gains(
        self, a: np.ndarray, rows: np.ndarray, series: bool, threads: int
    ) -> tuple[np.ndarray, np.ndarray]:
        nom = self._params
        try:
            L = observer_gain(observer_riccati(a, solve_care_scipy))
            Lam, Bbar = controller_riccati(a, nom.E[rows], nom.Gamma[rows], solve_care_scipy)
        except RiccatiError as exc:  # report the drone, not the position in the stack
            raise RiccatiError(str(exc), (int(rows[exc.index[0]]),)) from None
        return L, feedback_gain(Lam, Bbar, nom.kappa[rows])

    def drone_model(
        self, alpha: np.ndarray, L: np.ndarray, K: np.ndarray, law: DroneLaw, dt: float
    ) -> ControllerModel:
        return controller_model(alpha, L, K, law.degree, law.mu_zeta, dt)

    def drone_tick(
        self,
        model: ControllerModel,
        x: DroneState,
        ia: np.ndarray,
        ip: np.ndarray,
        law: DroneLaw,
        dt: float,
    ) -> tuple[np.ndarray, DroneState]:
        u = control(model.K, x.p, x.v, x.z)
        alpha, zeta, z = controller_tick(
            model, x.alpha, x.zeta, x.z, x.p, law.formation, ia, ip, law.degree, law.mu_alpha, dt
        )
        return u, DroneState(x.p, x.v, alpha, zeta, z)

    def pick(
        self,
        reference: Callable[[ReferenceGains], T],
        compiled: Callable[[CompiledGains], T],
    ) -> T:
        return reference(self)


@dataclass
class _KernelState:
    """Each drone's last gains, and the kernel arguments over the caches (rebuilt on restart)."""

    memo: GainMemo = field(
        default_factory=lambda: GainMemo(
            *(np.zeros((0, 0)),) * 2,
            np.zeros((0, 3, 0)),
            np.zeros((0, 0)),
            *(np.zeros((0, 0, 0)),) * 2,
            np.zeros((0, 0)),
            *(np.zeros((0, 0, 0)),) * 2,
        )
    )
    args: GainArgs | None = None
    ready: bool = False  # every drone has solutions to start from


@dataclass(frozen=True, eq=False)
class CompiledGains(GainSolver):
    """The fast path: both Riccati equations of each drone by compiled chord iterations
    warm-started from that drone's last solutions (:class:`ChordCare` caches,
    :func:`kernels.drone_gains`), on three identical axis equations when ``E_i^o, Gamma_i^o``
    are multiples of ``I3``; the per-drone law by :func:`kernels.drone_model` and
    :func:`kernels.drone_tick`. Results do not depend on that history beyond rounding,
    since every solution is iterated to a relative Riccati residual of 1e-13 and polished
    once more.
    """

    name: ClassVar[RiccatiMethod] = "fast"
    _observer: ChordCare = field(default_factory=lambda: ChordCare("observer"), repr=False)
    _controller: ChordCare = field(default_factory=lambda: ChordCare("controller"), repr=False)
    _state: _KernelState = field(default_factory=_KernelState, repr=False)

    def _controller_care(
        self, alpha: np.ndarray, rows: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        nom = self._params
        if self._scalars is not None:
            a, b = axis_system(alpha, nom.e[rows], nom.g[rows])
            return a, b, np.eye(a.shape[-1]), np.eye(1)
        Abar, Bbar = augmented_system(alpha, nom.E[rows], nom.Gamma[rows])
        return Abar, Bbar, np.eye(Abar.shape[-1]), np.eye(3)

    def restart(self, alpha: np.ndarray, rows: np.ndarray) -> None:
        """Drones ``rows`` (M,) start again from Hamiltonian solutions at ``alpha`` (M, phi)."""
        phi = alpha.shape[-1]
        n = 2 + phi + 1 if self._scalars is not None else 6 + 3 * (phi + 1)
        d = self.drones
        self._observer.ensure(d, phi)
        self._controller.ensure(d, n)
        st = self._state
        if st.memo.alpha_at.shape != (d, phi) or st.memo.X_ctrl.shape[1:] != (n, n):
            st.memo = GainMemo(
                np.full((d, phi), np.nan),
                np.zeros((d, phi)),
                np.zeros((d, 3, 6 + 3 * (phi + 1))),
                np.full((d, phi), np.nan),
                np.zeros((d, phi, phi)),
                np.zeros((d, n, n)),
                np.full((d, phi), np.nan),
                np.zeros((d, phi, phi)),
                np.zeros((d, n, n)),
            )
        st.args = None
        st.memo.alpha_at[rows] = np.nan
        self._observer.restart(*observer_care(alpha), rows)
        self._controller.restart(*self._controller_care(alpha, rows), rows)

    def alike_keys(self) -> np.ndarray | None:
        """(D, 19): each drone's nominal ``E, Gamma, kappa`` as its solves read them, while
        no drone has been solved (None after): from these empty caches, drones of equal rows
        at equal ``alpha`` get the same gains and caches, bit for bit (:meth:`share`)."""
        if self._observer.X.size or self._controller.X.size:  # solved before: a history
            return None
        nom = self._params
        d = nom.kappa.size
        return np.concatenate(
            [nom.E.reshape(d, 9), nom.Gamma.reshape(d, 9), nom.kappa[:, None]], axis=1
        )

    def share(self, first: np.ndarray, which: np.ndarray) -> None:
        """Every drone's caches and memo from those of drone ``first[which]`` (0-based; the
        drones ``first`` solved, the others alike: :meth:`alike_keys`), as if each had
        been solved on its own."""
        o, c = self._observer, self._controller
        spread([o.X, o.Jinv, o.fresh, o.valid, c.X, c.Jinv, c.fresh, c.valid], first, which)
        spread(self._state.memo, first, which)
        self._state.ready = bool(o.valid.all() and c.valid.all())

    def kernel_args(self) -> GainArgs:
        """The caches, parameters and memo as :func:`kernels.drone_gains` takes them."""
        st = self._state
        if st.args is None:
            if self._observer.X.shape[0] != self.drones:
                raise ValueError("kernel_args before the first restart")
            o, c = self._observer, self._controller
            st.args = GainArgs(self._params, o.cache, c.cache, o.chord, c.chord, st.memo)
        return st.args

    def invalidate(self, rows: np.ndarray) -> None:
        """Forget the solutions of drones ``rows``: the next call restarts them."""
        self._observer.valid[rows] = False
        self._controller.valid[rows] = False
        self._state.memo.alpha_at[rows] = np.nan
        self._state.ready = False

    def prepare(self, alpha: np.ndarray, rows: np.ndarray) -> None:
        """Restart the drones among ``rows`` that have no solution to start from yet."""
        phi = alpha.shape[-1]
        o, c = self._observer, self._controller
        if self._state.ready and o.X.shape[-1] == phi:
            return
        if o.X.shape[-1] != phi or o.X.shape[0] != self.drones:
            self.restart(alpha, rows)
        else:
            cold = ~(o.valid[rows] & c.valid[rows])
            if cold.any():
                self.restart(alpha[cold], rows[cold])
        self._state.ready = bool(o.valid.all() and c.valid.all())

    def solve(
        self,
        kernel: Callable[[GainArgs], bool],
        alpha: np.ndarray,
        rows: np.ndarray,
        status: np.ndarray,
    ) -> None:
        """Run ``kernel(args)``, a compiled call that solves the drones ``rows`` (M,) at
        ``alpha`` (M, phi), sets ``status`` (M,) as :func:`kernels.drone_gains` and returns
        whether all were solved, under the one retry policy (:func:`retry.restart_once`);
        raises :class:`RiccatiError` naming the first drone that failed twice."""

        def run() -> np.ndarray:
            st = self._state
            if not (st.ready and st.args is not None and st.memo.L.shape[1] == alpha.shape[-1]):
                self.prepare(alpha, rows)
            try:
                if kernel(self.kernel_args()):
                    return _NONE
            except np.linalg.LinAlgError:  # a singular Lyapunov operator: all start again
                status[:] = CONTROLLER_FAILED
            return np.flatnonzero(status)

        failed = restart_once(run, lambda f: self.restart(alpha[f], rows[f]))
        if failed.size:
            what = "observer" if status[failed[0]] == OBSERVER_FAILED else "controller"
            self.invalidate(rows[failed])
            raise RiccatiError(
                f"{what} Riccati iteration did not converge from the Hamiltonian solution "
                "(ill-conditioned equation)",
                (int(rows[failed[0]]),),
            )

    def _batch(
        self, a: np.ndarray, rows: np.ndarray, threads: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        M, phi = a.shape
        L = np.empty((M, phi))
        K = np.empty((M, 3, 6 + 3 * (phi + 1)))
        status = np.zeros(M, dtype=np.int64)

        def part(args: GainArgs, lo: int, hi: int) -> None:
            # each drone reads and writes only its own cache rows: ranges run at once
            gains_batch(a[lo:hi], rows[lo:hi], args, L[lo:hi], K[lo:hi], status[lo:hi])

        def kernel(args: GainArgs) -> bool:
            over_parts(lambda lo, hi: part(args, lo, hi), M, threads)
            return not status.any()

        self.solve(kernel, a, rows, status)
        return L, K

    def _gains(
        self, a: np.ndarray, rows: np.ndarray, series: bool, threads: int
    ) -> tuple[np.ndarray, np.ndarray]:
        a = np.ascontiguousarray(a, dtype=float)
        if not series:
            return self._batch(a, rows, threads)
        # drones repeat along a: each solve warm-starts from the row before of the same
        # drone; a failure redoes the series block by block under the retry policy
        M, phi = a.shape
        L = np.empty((M, phi))
        K = np.empty((M, 3, 6 + 3 * (phi + 1)))
        status = np.zeros(M, dtype=np.int64)
        d = self.drones
        self.prepare(a[:d], rows[:d])
        try:
            gains_batch(a, rows, self.kernel_args(), L, K, status)
        except np.linalg.LinAlgError:
            status[:] = CONTROLLER_FAILED
        if status.any():
            for k in range(0, M, d):
                L[k : k + d], K[k : k + d] = self._batch(a[k : k + d], rows[k : k + d])
        return L, K

    def drone_model(
        self, alpha: np.ndarray, L: np.ndarray, K: np.ndarray, law: DroneLaw, dt: float
    ) -> ControllerModel:
        m = 2 * alpha.shape[-1] + 1
        Phi, Gam = np.empty((m, m)), np.empty((m, 2))
        drone_model(alpha, L, law.degree, law.mu_zeta, dt, Phi, Gam)
        return ControllerModel(alpha, L, K, Phi, Gam)

    def drone_tick(
        self,
        model: ControllerModel,
        x: DroneState,
        ia: np.ndarray,
        ip: np.ndarray,
        law: DroneLaw,
        dt: float,
    ) -> tuple[np.ndarray, DroneState]:
        u = np.empty(3)
        drone_tick(model.Phi, model.Gam, model.K, x, ia, ip, law, dt, u)
        return u, x

    def pick(
        self,
        reference: Callable[[ReferenceGains], T],
        compiled: Callable[[CompiledGains], T],
    ) -> T:
        return compiled(self)


_BACKENDS: dict[str, type[GainSolver]] = {"reference": ReferenceGains, "fast": CompiledGains}


def solver_for(
    E_nom: np.ndarray, Gamma_nom: np.ndarray, kappa: np.ndarray, riccati: RiccatiMethod = "fast"
) -> GainSolver:
    """The gains backend ``riccati`` names (``SimulationSettings.riccati``) for these drones:
    ``E_nom, Gamma_nom`` (N, 3, 3) and ``kappa`` (N,), or (3, 3) and () for one drone."""
    return _BACKENDS[riccati](E_nom, Gamma_nom, kappa)
