"""Sampled-data (digital) swarm engine: how the controller really runs on a drone.

Every drone's controller ticks at ``rate_hz``. At tick ``t_k`` it reads its own state and
the latest messages of its in-neighbours (their ``alpha_j, phat_j`` for ``t_k``, sent at
their previous tick) and, if it hears the leader, ``alpha_0, p0(t_k)``; it applies
``u_i = K_i1 x_i + K_i2 z_i``, held until the next tick (zero-order hold), advances its
observer and internal model exactly over one period with those inputs held
(:func:`kernels.drone_tick`, the function each drone process runs too; its numpy
reference is :func:`core.law.controller_tick`), and sends ``alpha_i, phat_i`` for ``t_{k+1}``.
The plant between ticks is integrated exactly (its matrix exponential). A drone's gains
are recomputed when its ``alpha_i`` has moved by more than ``gain_tolerance`` (relative)
since they were last formed; 0 recomputes them on every tick that ``alpha_i`` changed.

One Python loop over ticks; every tick is two compiled calls for all drones (or, on the
reference backend, ``riccati = "reference"``, the numpy composition over all drones at once).
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import numpy as np
import xarray as xr
from tqdm.auto import tqdm

from ..core.controller import control, internal_model_effect
from ..core.law import ControllerModel, controller_model, controller_tick, gains_moved
from ..core.observer import estimate
from ..core.plant import state_matrices
from ..core.zoh import zoh
from ..errors import RiccatiError, SimulationError
from ..gains import CompiledGains, GainSolver, ReferenceGains
from ..kernels import (
    BLOWUP_M,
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
from ..plants import make_plant
from ..plants.limits import held_integration
from ..results.dataset import NetCDFStream, dataset_attrs, make_dataset
from ..scenario.model import Scenario, SimulationSettings
from .continuous import gain_solver, model_start, neighbours
from .links import NetworkLayer
from .safety import SafetyRecord
from .show import MovingSlots
from .threads import Task, over_ranges, over_split, over_tasks, ranges, split, thread_count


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


class SampledSwarm:
    """The digital swarm: :meth:`step` advances all drones by one controller period.

    On the compiled backend the whole tick is compiled (:func:`kernels.swarm_refresh`,
    :func:`kernels.swarm_innovations`, :func:`kernels.swarm_drones`, cut into ranges of
    drones for threads by :mod:`engines.threads`) and the state is updated in place; on
    the reference
    backend it is the plain numpy composition of :func:`core.law.controller_tick` and
    friends, which the tests hold the compiled tick to.
    """

    def __init__(self, scenario: Scenario, gains: GainSolver | None = None) -> None:
        s = scenario.simulation
        self.scenario = scenario
        self.dt = 1.0 / s.rate_hz
        self.tol = s.gain_tolerance
        self.gains = gains or gain_solver(scenario)
        n, phi = scenario.n_drones, scenario.phi
        self.degree = scenario.graph.in_degree
        #: the unreliable network (``[network]``), None for perfect links
        self.network = NetworkLayer(scenario) if scenario.network is not None else None
        if self.network is not None:
            self.degree = self.network.degree  # changes in place when the graph switches
        self.tick = 0
        #: the true plant when it is stepped outside the tick (actuator limits, RotorPy);
        #: None: the tick integrates the double integrators itself (exact ZOH)
        #: the safety filter between the law and the plant (``[safety] filter``), or None
        self.safety = (
            None if scenario.safety.filter is None else SafetyRecord(scenario, self.gains, self.dt)
        )
        self.true_plant = make_plant(
            scenario.plant, scenario.actuation, scenario.vehicle,
            scenario.p_init, scenario.v_init, self.dt, outside=self.safety is not None,
            over=over_split,
        )  # fmt: skip
        if self.true_plant is None:
            A, B = state_matrices(scenario.plant.E, scenario.plant.Gamma)
            self.plant_Phi, self.plant_Gam = zoh(A, B, self.dt)  # true plant, exact ZOH
        else:  # the tick leaves p, v alone; true_plant moves them
            self.plant_Phi = np.broadcast_to(np.eye(6), (n, 6, 6)).copy()
            self.plant_Gam = np.zeros((n, 6, 3))
        # the compiled tick adds p as a double integrator's transition does: exactly
        if not (self.plant_Phi[:, :, :3] == np.eye(6)[:, :3]).all():
            raise RuntimeError("the plant's transition is not a double integrator's")
        #: drones whose command met an actuator limit in the last period
        self.clipped = np.zeros(n, dtype=bool)
        self._freeze_z = scenario.actuation.anti_windup == "conditional"
        self.leader_Phi, _ = zoh(scenario.leader.S0, np.zeros((scenario.leader.q, 1)), self.dt)
        self.state = SwarmState(
            0.0,
            np.array(scenario.p_init, dtype=float),
            np.array(scenario.v_init, dtype=float),
            np.zeros((n, phi)),
            np.zeros((n, phi, 3)),
            np.zeros((n, 3, phi + 1)),
            np.array(scenario.leader.r0, dtype=float),
        )
        self.refreshes = 0  # drone-ticks on which gains were recomputed
        #: the offsets the law reads now (N, 3): ``p_f(t)`` of a show, else the formation
        self.pf = np.array(scenario.formation, dtype=float)
        #: a show's moving slots (``formation.schedule``), or None
        self.slots = MovingSlots(scenario) if scenario.show and scenario.show.moving else None
        self._ticks: _Ticks = self.gains.pick(self._reference_ticks, self._compiled_ticks)
        self.model = self._ticks.start()
        if scenario.simulation.model_start == "slot":  # from the first gains, as the tick's
            self.state.z[:] = model_start(scenario, self.model.K)

    def _reference_ticks(self, gains: ReferenceGains) -> _Ticks:
        return _ReferenceTicks(self, gains)

    def _compiled_ticks(self, gains: CompiledGains) -> _Ticks:
        return _CompiledTicks(self, gains)

    def _refresh(self) -> None:
        """Re-form the gains of every drone whose alpha moved more than the tolerance."""
        self.refreshes += self._ticks.refresh()

    def outputs(self) -> dict[str, np.ndarray]:
        """The recorded quantities at the current tick (``u`` is what is applied now)."""
        self._refresh()  # the gains this tick applies (step() then finds nothing to do)
        st, sc = self.state, self.scenario
        p0 = sc.leader.W0 @ st.r0
        pf, ff = (
            (sc.formation, None)
            if self.slots is None
            else self.slots.at(st.t, self.model.K, self.dt)
        )
        u = self._ticks.control()
        out = {
            "p": st.p,
            "v": st.v,
            "e": st.p - p0 - pf,
            "u": u if ff is None else u + ff,
            "p_hat": estimate(st.zeta),
            "alpha": st.alpha,
            "p0": p0,
        }
        if sc.simulation.save_internal:
            out.update(zeta=st.zeta, z=st.z)
        if self.true_plant is not None:
            if sc.actuation.limited or sc.vehicle is not None:
                out["saturated"] = self.clipped.astype(float)
            out.update(self.true_plant.sample())
        if self.safety is not None:
            out.update(self.safety.sample())
        if self.slots is not None:
            out.update(self.slots.record(st.t))
        return out

    def step(self) -> np.ndarray:
        """One controller period for every drone; returns the applied ``u`` (N, 3)."""
        held = None
        if self.network is not None:
            st = self.state
            p0 = self.scenario.leader.W0 @ st.r0
            if self.network.update(self.tick, st.alpha, st.zeta, p0):
                self.refreshes += self._ticks.refresh(force=True)  # the degrees changed
            held = self.network.held_inputs(st.alpha, st.zeta)
        self.refreshes += self._ticks.refresh(ahead=held is None)
        self.tick += 1
        ff = None
        if self.slots is not None:  # this tick's slots, into the offsets the law reads
            self.pf[:], ff = self.slots.at(self.state.t, self.model.K, self.dt)
        if self.true_plant is None:
            u = self._ticks.advance(held)
            if ff is None:
                return u
            st = self.state  # the tick's exact ZOH took u; the plant is linear in it
            st.p += np.einsum("nij,nj->ni", self.plant_Gam[:, :3], ff)
            st.v += np.einsum("nij,nj->ni", self.plant_Gam[:, 3:], ff)
            return u + ff
        t0 = self.state.t
        z_before = self.state.z.copy() if self._freeze_z else None
        u = self._ticks.advance(held)
        if ff is not None:
            u = u + ff
        st = self.state  # (the reference tick makes a new state)
        applied = u
        if self.safety is not None:  # p, v are still this tick's: the tick left them
            applied, filtered = self.safety.apply(st.p, st.v, u, t0)
        self.clipped = self.true_plant.advance(t0, st.p, st.v, applied)
        conditioned = self.safety is not None and self.safety.conditioned
        held_z = None
        if z_before is not None:
            held_z = self.clipped
            if self.safety is not None and filtered.any() and not conditioned:
                du = internal_model_effect(self.model.K, st.z, z_before)
                held_z = held_integration(held_z, filtered, du, applied - u)
            if held_z.any():  # conditional integration (plants.limits)
                st.z[held_z] = z_before[held_z]
        if self.safety is not None and conditioned and filtered.any():  # safety.conditioning
            which = filtered if held_z is None else filtered & ~held_z
            self.safety.condition(st.z, self.model.K, u, applied, which)
        return u

    def check(self) -> None:
        st = self.state
        # one pass over each array; the drone is looked for only when something is wrong
        if np.isfinite(st.zeta).all() and np.isfinite(st.z).all():
            if np.abs(st.p).max(initial=0.0) < BLOWUP_M:  # (NaN compares false: not here)
                return
        bad = ~np.isfinite(st.p).all(axis=1) | (np.abs(st.p).max(axis=1) >= BLOWUP_M)
        bad |= ~np.isfinite(st.zeta).all(axis=(1, 2)) | ~np.isfinite(st.z).all(axis=(1, 2))
        if bad.any():
            raise SimulationError(
                "state is non-finite or blew up", time=st.t, drone=int(np.flatnonzero(bad)[0]) + 1
            )


class _Ticks(Protocol):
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


def _riccati_failed(exc: RiccatiError, t: float) -> SimulationError:
    drone = int(exc.index[0]) + 1 if exc.index else None  # the gains' drone index
    return SimulationError(str(exc), time=t, drone=drone)


class _ReferenceTicks:
    """The numpy composition over all drones at once (new arrays every tick)."""

    def __init__(self, swarm: SampledSwarm, gains: ReferenceGains) -> None:
        self.swarm, self.gains = swarm, gains

    def _form(self, alpha: np.ndarray, index: np.ndarray | None) -> ControllerModel:
        sw = self.swarm
        idx = slice(None) if index is None else index
        try:
            L, K = self.gains(alpha, index)
        except RiccatiError as exc:
            raise _riccati_failed(exc, sw.state.t) from None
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


class _CompiledTicks:
    """Two compiled calls a tick for all drones, in place; kernels bound on first use."""

    def __init__(self, swarm: SampledSwarm, gains: CompiledGains) -> None:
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
        self._run(-1.0)  # every drone
        return self.swarm.model

    def _run(self, tol: float, ahead: bool = False) -> int:
        st, md = self.swarm.state, self.swarm.model
        count = 0

        def run(args: GainArgs) -> bool:
            nonlocal count
            if self._moved is None:
                self._moved = bind(swarm_moved, st.alpha, tol, md.alpha, self.moved, self.status)
            moved = self._moved(st.alpha, tol, md.alpha, self.moved, self.status)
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
            raise _riccati_failed(exc, st.t) from None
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


def simulate_sampled(
    scenario: Scenario,
    settings: SimulationSettings | None = None,
    progress: bool = False,
    stream_to: str | Path | None = None,
) -> xr.Dataset:
    """Run the sampled-data swarm; results as in :func:`engines.simulate`.

    ``stream_to``: write samples to that netCDF file as they are produced (the returned
    dataset is then opened lazily from it) instead of holding them in memory.
    """
    settings = replace(settings or scenario.simulation, mode="sampled")
    scenario = replace(scenario, simulation=settings)
    swarm = SampledSwarm(scenario)
    t = settings.times
    ticks_per_sample = round(settings.sample_interval * settings.rate_hz)
    n_ticks = round(settings.duration * settings.rate_hz)
    sample_ticks = np.minimum(np.round(t * settings.rate_hz).astype(int), n_ticks)
    stream = NetCDFStream(stream_to, scenario, t) if stream_to is not None else None
    arrays: dict[str, np.ndarray] = {}

    def record(k: int) -> None:
        out = swarm.outputs()
        if stream is not None:
            stream.write(k, out)
        else:
            for name, value in out.items():
                if name not in arrays:
                    arrays[name] = np.empty((t.size, *np.shape(value)))
                arrays[name][k] = value

    bar = tqdm(
        total=n_ticks,
        bar_format="{l_bar}{bar}| {n}/{total} ticks [{elapsed}<{remaining}{postfix}]",
        disable=not progress,
        leave=False,
        unit="tick",
        desc=f"{scenario.n_drones} drones",
    )
    start = _time.perf_counter()
    try:
        k_sample = 0
        for tick in range(n_ticks + 1):
            while k_sample < t.size and sample_ticks[k_sample] == tick:
                record(k_sample)
                k_sample += 1
            if tick == n_ticks:
                break
            swarm.step()
            if tick % ticks_per_sample == 0:
                swarm.check()
            if progress and tick % 100 == 99:
                wall = _time.perf_counter() - start
                bar.update(100)
                bar.set_postfix_str(
                    f"t = {swarm.state.t:.1f} s, {swarm.state.t / max(wall, 1e-9):.2f} sim-s/s"
                )
        swarm.check()
    except BaseException:
        if stream is not None:
            stream.abort()
        raise
    finally:
        bar.close()
    wall = _time.perf_counter() - start
    attrs = dataset_attrs(
        scenario, "sampled", wall, gain_refreshes=swarm.refreshes, call="engines.simulate_sampled"
    )
    extra: dict[str, tuple] = {}
    if swarm.network is not None:
        extra, net_attrs = swarm.network.results(settings.duration)
        attrs.update(net_attrs)
    if swarm.safety is not None:
        more, filter_attrs = swarm.safety.results(settings.duration)
        extra.update(more)
        attrs.update(filter_attrs)
    if swarm.true_plant is not None and (scenario.actuation.limited or scenario.vehicle):
        frac = swarm.true_plant.saturation_fraction
        extra["saturation"] = (
            ("drone",),
            frac,
            {"long_name": "fraction of the time at an actuator limit", "units": "1"},
        )
        attrs["saturation_max"] = float(frac.max())
    if stream is not None:
        path = stream.close(attrs, extra)
        ds = xr.open_dataset(path, engine="h5netcdf", decode_times=False)
        ds.attrs.update(attrs)  # the wall time too, which the file stores only when asked
        return ds
    return make_dataset(scenario, t, arrays, attrs).assign(extra)
