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
from dataclasses import replace
from pathlib import Path

import numpy as np
import xarray as xr
from tqdm.auto import tqdm

from ..core.controller import internal_model_effect
from ..core.observer import estimate
from ..core.plant import state_matrices
from ..core.zoh import zoh
from ..errors import SimulationError
from ..gains import CompiledGains, GainSolver, ReferenceGains
from ..kernels import BLOWUP_M
from ..plants import make_plant
from ..plants.limits import held_integration
from ..results.dataset import NetCDFStream, dataset_attrs, make_dataset
from ..scenario.model import Scenario, SimulationSettings
from .links import NetworkLayer
from .loop import gain_solver, model_start
from .safety import SafetyRecord
from .show import MovingSlots
from .threads import over_split
from .ticks import CompiledTicks, ReferenceTicks, Ticks
from .ticks import SwarmState as SwarmState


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
        self._ticks: Ticks = self.gains.pick(self._reference_ticks, self._compiled_ticks)
        self.model = self._ticks.start()
        if scenario.simulation.model_start == "slot":  # from the first gains, as the tick's
            self.state.z[:] = model_start(scenario, self.model.K)

    def _reference_ticks(self, gains: ReferenceGains) -> Ticks:
        return ReferenceTicks(self, gains)

    def _compiled_ticks(self, gains: CompiledGains) -> Ticks:
        return CompiledTicks(self, gains)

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


def simulate_sampled(
    scenario: Scenario,
    settings: SimulationSettings | None = None,
    progress: bool = False,
    stream_to: str | Path | None = None,
    ready: Callable[[], None] | None = None,
) -> xr.Dataset:
    """Run the sampled-data swarm; results as in :func:`engines.simulate`.

    ``stream_to``: write samples to that netCDF file as they are produced (the returned
    dataset is then opened lazily from it) instead of holding them in memory. ``ready``:
    called once the swarm and its stream are set up, before the first tick (the command
    line's check, run beside the set-up, refuses there); what it raises ends the run, the
    stream removed.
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
    if ready is not None:
        try:
            ready()
        except BaseException:
            if stream is not None:
                stream.abort()
            raise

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
        ds = stream.dataset(path)  # its p and e in memory, for the figures and summary
        ds.attrs.update(attrs)  # the wall time too, which the file stores only when asked
        return ds
    return make_dataset(scenario, t, arrays, attrs).assign(extra)
