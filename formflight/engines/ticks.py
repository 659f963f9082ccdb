"""The sampled engine's tick, two ways: the numpy reference and the compiled kernels.

:class:`engines.sampled.SampledSwarm` holds the swarm (its state, models, plant and
network) and picks one :class:`Ticks` with its gains: :class:`ReferenceTicks` (the plain
numpy composition of :func:`core.law.controller_tick`, new arrays every tick) or
:class:`CompiledTicks` (every drone's refresh, consensus terms and step in compiled calls
over the drones' ranges, in place), which the tests hold to the reference.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..core.controller import control
from ..core.law import ControllerModel, controller_model, controller_tick, gains_moved
from ..core.observer import estimate
from ..errors import RiccatiError
from ..gains import CompiledGains, ReferenceGains
from ..gains.parts import distinct, spread
from ..kernels import (
    GainArgs,
    HeldInputs,
    SampledLoop,
    SwarmArrays,
    bind,
    swarm_control,
    swarm_drones,
    swarm_held_innovations,
    swarm_innovations,
    swarm_leader,
    swarm_moved,
    swarm_refresh,
)
from ..scenario.model import Scenario
from .links import NetworkLayer
from .loop import neighbours, riccati_failed
from .threads import Task, over_ranges, over_tasks, ranges, split, thread_count


@dataclass
class SwarmState:
    """Everything that changes from tick to tick, stacked over the N drones."""

    t: float
    p: np.ndarray  # (N, 3)
    v: np.ndarray  # (N, 3)
    alpha: np.ndarray  # (N, phi)
    zeta: np.ndarray  # (N, phi, 3)
    z: np.ndarray  # (N, 3, phi+1)
    r0: np.ndarray  # (q,) leader state


class Swarm(Protocol):
    """What a tick reads and writes of the sampled swarm (:class:`engines.sampled.SampledSwarm`)."""

    scenario: Scenario
    state: SwarmState
    model: ControllerModel
    dt: float  # the controller period (s)
    tol: float  # the gains' relative tolerance on alpha
    degree: np.ndarray  # (N,) in-degrees (the network's, which change, when it has one)
    network: NetworkLayer | None
    plant_Phi: np.ndarray  # (N, 6, 6) the plant's transition over one period
    plant_Gam: np.ndarray  # (N, 6, 3) its input matrix
    leader_Phi: np.ndarray  # (q, q) the leader's transition
    pf: np.ndarray  # (N, 3) the offsets the law reads now


class Ticks(Protocol):
    """One implementation of the sampled swarm's tick (reference or compiled)."""

    def start(self) -> ControllerModel:
        """The drones' first gains and models (at ``alpha = 0``, not counted as refreshes)."""
        ...

    def refresh(self, force: bool = False, ahead: bool = False) -> int:
        """Re-form the drones whose ``alpha`` moved beyond the tolerance (``force``: every
        drone); how many were. ``ahead``: :meth:`advance` follows with perfect links, and
        its consensus terms may be computed now, beside the refreshes."""
        ...

    def advance(self, held: HeldInputs | None = None) -> np.ndarray:
        """Every drone's control (N, 3) applied now, then the swarm one period on; ``held``:
        the in-neighbours' values as received (None: this tick's, perfect links)."""
        ...

    def control(self) -> np.ndarray:
        """The controls (N, 3) :meth:`advance` applies next (a new array), for the record."""
        ...


class ReferenceTicks:
    """The numpy composition over all drones at once (new arrays every tick)."""

    def __init__(self, swarm: Swarm, gains: ReferenceGains) -> None:
        self.swarm, self.gains = swarm, gains

    def _form(self, alpha: np.ndarray, index: np.ndarray | None) -> ControllerModel:
        sw = self.swarm
        idx = slice(None) if index is None else index
        try:
            L, K = self.gains(alpha, index)
        except RiccatiError as exc:
            raise riccati_failed(exc, sw.state.t) from None
        mu_z = sw.scenario.gains.mu_zeta[idx]
        return controller_model(alpha, L, K, sw.degree[idx], mu_z, sw.dt)

    def start(self) -> ControllerModel:
        return self._form(self.swarm.state.alpha, None)

    def refresh(self, force: bool = False, ahead: bool = False) -> int:
        sw = self.swarm
        a = sw.state.alpha
        moved = np.ones(a.shape[0], dtype=bool) if force else gains_moved(a, sw.model.alpha, sw.tol)
        idx = np.flatnonzero(moved)
        if idx.size == 0:
            return 0
        new = self._form(a[idx], idx)
        for name, value in zip(ControllerModel._fields, new):
            getattr(sw.model, name)[idx] = value
        return int(idx.size)

    def control(self) -> np.ndarray:
        st = self.swarm.state
        return control(self.swarm.model.K, st.p, st.v, st.z)

    def advance(self, held: HeldInputs | None = None) -> np.ndarray:
        sw = self.swarm
        sc, st = sw.scenario, sw.state
        p0 = sc.leader.W0 @ st.r0
        phat = estimate(st.zeta)
        if held is None or sw.network is None:
            ia = sc.graph.innovation(st.alpha, sc.leader.alpha0)
            ip = sc.graph.innovation(phat, p0)
        else:
            ia, ip = sw.network.innovations(held, st.alpha, phat)
        u = control(sw.model.K, st.p, st.v, st.z)
        alpha, zeta, z = controller_tick(
            sw.model,
            st.alpha,
            st.zeta,
            st.z,
            st.p,
            sw.pf,
            ia,
            ip,
            sw.degree,
            sc.gains.mu_alpha,
            sw.dt,
        )
        x = np.concatenate([st.p, st.v], axis=1)
        x = np.einsum("nij,nj->ni", sw.plant_Phi, x) + np.einsum("nij,nj->ni", sw.plant_Gam, u)
        sw.state = SwarmState(
            st.t + sw.dt, x[:, :3], x[:, 3:], alpha, zeta, z, sw.leader_Phi @ st.r0
        )
        return u


class CompiledTicks:
    """Two compiled calls a tick for all drones, in place; kernels bound on first use."""

    def __init__(self, swarm: Swarm, gains: CompiledGains) -> None:
        self.swarm, self.gains = swarm, gains
        sc, n = swarm.scenario, swarm.scenario.n_drones
        f64 = np.ascontiguousarray
        self.fixed = SampledLoop(
            f64(swarm.plant_Phi),
            f64(swarm.plant_Gam),
            f64(swarm.leader_Phi),
            f64(sc.leader.W0, dtype=float),
            f64(sc.leader.alpha0, dtype=float),
            neighbours(sc) if swarm.network is None else swarm.network.graph,
            swarm.degree if swarm.network is not None else f64(swarm.degree, dtype=float),
            f64(sc.gains.mu_alpha, dtype=float),
            f64(sc.gains.mu_zeta, dtype=float),
            swarm.pf,  # (its own array: a show writes p_f(t) into it)
            swarm.dt,
        )
        self.rows = np.arange(n)
        self.status = np.zeros(n, dtype=np.int64)
        self.moved = np.zeros(n, dtype=np.int64)  # the drones to refresh, first so many
        self.u = np.zeros((n, 3))
        self.ia = np.zeros((n, sc.phi))
        self.ip = np.zeros((n, 3))
        #: the threads and the drones' ranges they share (:mod:`engines.threads`), fixed
        #: for the run
        self.threads = thread_count()
        self.parts = ranges(n, self.threads)
        self._consensus_done = False  # this tick's by refresh(ahead=True)
        self._moved: Callable[..., int] | None = None
        self._refresh: Callable[..., int] | None = None
        self._innovations: Callable[..., None] | None = None
        self._held: Callable[..., None] | None = None
        self._drones: Callable[..., None] | None = None
        self._leader: Callable[..., None] | None = None
        self._control: Callable[..., None] | None = None

    def start(self) -> ControllerModel:
        n, phi = self.swarm.scenario.n_drones, self.swarm.scenario.phi
        m = 2 * phi + 1
        self.swarm.model = ControllerModel(
            np.full((n, phi), np.nan),
            np.zeros((n, phi)),
            np.zeros((n, 3, 6 + 3 * (phi + 1))),
            np.zeros((n, m, m)),
            np.zeros((n, m, 2)),
        )
        first, which = self._alike()
        if first.size == n:
            self._run(-1.0)  # every drone
            return self.swarm.model
        self._run(-1.0, only=first)  # drones alike solved once, the others given the same
        self.gains.share(first, which)
        spread([*self.swarm.model, self.status], first, which)
        return self.swarm.model

    def _alike(self) -> tuple[np.ndarray, np.ndarray]:
        """``(first, which)`` (:func:`gains.parts.distinct`) of the drones whose first
        gains and models are equal: equal ``alpha``, nominal plant, ``kappa``, degree and
        ``mu_zeta``, from empty caches (every drone its own when the caches are not)."""
        sw = self.swarm
        n = sw.scenario.n_drones
        keys = self.gains.alike_keys()
        if keys is None or keys.shape[0] != n:
            return np.arange(n), np.arange(n)
        fixed = self.fixed
        return distinct(np.column_stack([keys, sw.state.alpha, fixed.degree, fixed.mu_zeta]))

    def _run(self, tol: float, ahead: bool = False, only: np.ndarray | None = None) -> int:
        """The gains of the drones whose ``alpha`` moved beyond ``tol`` (negative: all;
        ``only``: those drones (0-based, increasing) whatever their ``alpha``)."""
        st, md = self.swarm.state, self.swarm.model
        count = 0

        def run(args: GainArgs) -> bool:
            nonlocal count
            if self._moved is None:
                self._moved = bind(swarm_moved, st.alpha, tol, md.alpha, self.moved, self.status)
            moved = self._moved(st.alpha, tol, md.alpha, self.moved, self.status)
            if only is not None:
                moved = only.size
                self.moved[:moved] = only
            if moved == 0:
                count = 0
                return True
            call = (st.alpha, self.moved, md, self.fixed, args, self.status)
            if self._refresh is None:
                self._refresh = bind(swarm_refresh, *call, 0, 0)
            kernel = self._refresh

            def refresh(lo: int, hi: int) -> int:
                return kernel(*call, lo, hi)

            # the moved drones in equal parts: each thread gets about as many refreshes
            tasks: list[Task] = [(refresh, lo, hi) for lo, hi in split(moved, self.threads)]
            # ahead: this tick's consensus terms after them, in the same parallel phase
            # (they read the state, the refreshes write the gains), so that a thread done
            # with its refreshes takes them rather than wait for the last refresh
            more = self._consensus() if ahead and not self._consensus_done else []
            counts = over_tasks(tasks + more, self.threads)[: len(tasks)]
            self._consensus_done |= bool(more)  # (not redone by a retry)
            count = -1 if min(counts) < 0 else sum(counts)
            return count >= 0

        try:
            self.gains.solve(run, st.alpha, self.rows, self.status)
        except RiccatiError as exc:
            raise riccati_failed(exc, st.t) from None
        return count

    def refresh(self, force: bool = False, ahead: bool = False) -> int:
        return self._run(-1.0 if force else self.swarm.tol, ahead)

    def _consensus(self) -> list[Task]:
        """Every drone's consensus terms from this tick's values (perfect links), into
        ``ia, ip``, as tasks over the drones' ranges."""
        st = self.swarm.state
        x = SwarmArrays(st.p, st.v, st.alpha, st.zeta, st.z, st.r0)
        ia, ip, fixed = self.ia, self.ip, self.fixed
        if self._innovations is None:
            self._innovations = bind(swarm_innovations, x, fixed, ia, ip, 0, 0)
        inn = self._innovations

        def work(lo: int, hi: int) -> None:
            inn(x, fixed, ia, ip, lo, hi)

        return [(work, lo, hi) for lo, hi in self.parts]

    def control(self) -> np.ndarray:
        st, model = self.swarm.state, self.swarm.model
        x = SwarmArrays(st.p, st.v, st.alpha, st.zeta, st.z, st.r0)
        u = np.empty_like(self.u)
        if self._control is None:
            self._control = bind(swarm_control, x, model, u, 0, 0)
        kernel = self._control
        over_ranges(lambda lo, hi: kernel(x, model, u, lo, hi), self.parts, self.threads)
        return u

    def advance(self, held: HeldInputs | None = None) -> np.ndarray:
        """One tick: every drone's consensus terms from this tick's values, then every
        drone's step, then the leader's; the first two over the drones' ranges."""
        sw = self.swarm
        st = sw.state
        x = SwarmArrays(st.p, st.v, st.alpha, st.zeta, st.z, st.r0)
        ia, ip, fixed = self.ia, self.ip, self.fixed
        if held is None:
            if not self._consensus_done:  # (else computed beside this tick's refreshes)
                over_tasks(self._consensus(), self.threads)
        else:
            if self._held is None:
                self._held = bind(swarm_held_innovations, x, fixed, held, ia, ip, 0, 0)
            hinn = self._held
            over_ranges(
                lambda lo, hi: hinn(x, fixed, held, ia, ip, lo, hi), self.parts, self.threads
            )
        if self._drones is None:
            self._drones = bind(swarm_drones, x, sw.model, fixed, ia, ip, self.u, 0, 0)
            self._leader = bind(swarm_leader, x, fixed)
        step, model, u = self._drones, sw.model, self.u
        over_ranges(
            lambda lo, hi: step(x, model, fixed, ia, ip, u, lo, hi), self.parts, self.threads
        )
        assert self._leader is not None
        self._leader(x, fixed)
        st.t += sw.dt
        self._consensus_done = False
        return self.u.copy()
