"""What one scenario may ask for across its tables, checked when it is built: the size of
its results, its network and switching against its settings, its safety filter, its
vehicles and its actuator limits. Each ``*_error`` raises the :class:`ScenarioError` that
names the field and the fix."""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ScenarioError
from ..network import NetworkModel, switch_tick
from ..plants import Actuation, VehicleSpec

if TYPE_CHECKING:
    from ..core.plant import Plant
    from ..safety import BarrierFilter
    from .settings import SimulationSettings

#: The most a run may store, in bytes (checked before it starts).
MAX_RESULT_BYTES = 4 * 2**30
#: The most graph switches a random ``[network.switching]`` may make over a flight.
MAX_SWITCHES = 1_000_000
#: Numbers a result stores per drone and sample besides ``alpha`` (phi more): p, v, e, u,
#: p_hat, three each (the dataset's layout; tests/test_limits.py ties the two together).
STORED_PER_DRONE = 15


def safety_error(
    flt: BarrierFilter | None,
    settings: SimulationSettings,
    linked: bool = False,
    limited: bool = False,
) -> None:
    """Raise the error for a safety filter ``flt`` (``[safety] filter``; None: off) these
    settings cannot run (``linked``: a ``[network]`` table; ``limited``: ``drones.u_max``
    is set for every drone)."""
    if flt is not None and settings.mode != "sampled":
        raise ScenarioError(
            "safety.filter",
            f"the safety filter acts on each drone's command at its controller ticks: it "
            f"needs the sampled-data mode, not {settings.mode!r}: set simulation.mode = "
            '"sampled" (or --mode sampled), or safety.filter = "none"',
        )
    if flt is None or flt.neighbours != "links":
        return
    if not linked:
        raise ScenarioError(
            "safety.neighbours",
            '"links" receives the neighbours\' states over the [network] links: add a '
            '[network] table, or set safety.neighbours = "sensed"',
        )
    if not limited and flt.neighbour_accel is None:
        raise ScenarioError(
            "safety.neighbour_accel",
            "over the links each drone receives the others' states late and keeps away from "
            "where they can have got to since: it needs a bound on their acceleration: set "
            "drones.u_max or safety.neighbour_accel (m/s^2)",
        )


def sample_bytes(n_drones: int, phi: int) -> int:
    """Bytes of one saved sample: float64 p, v, e, u, p_hat, alpha of every drone, and p0."""
    return 8 * (n_drones * (STORED_PER_DRONE + phi) + 3)


def internal_bytes(n_drones: int, phi: int) -> int:
    """Bytes of one sample of the internal states (``simulation.save_internal``): float64
    zeta (phi, 3) and z (3, phi + 1) of every drone."""
    return 8 * n_drones * (3 * phi + 3 * (phi + 1))


def result_bytes(settings: SimulationSettings, n_drones: int, phi: int) -> int:
    """Size in bytes of a run's samples (the data of its dataset, without headers)."""
    extra = internal_bytes(n_drones, phi) if settings.save_internal else 0
    return settings.n_samples * (sample_bytes(n_drones, phi) + extra)


def result_size_error(
    settings: SimulationSettings, n_drones: int, phi: int
) -> ScenarioError | None:
    """The error for a run whose results would exceed :data:`MAX_RESULT_BYTES`, else None."""
    size = result_bytes(settings, n_drones, phi)
    if size <= MAX_RESULT_BYTES:
        return None
    return ScenarioError(
        "simulation.sample_interval",
        f"{settings.sample_interval:g} s over {settings.duration:g} s gives "
        f"{settings.n_samples:,} samples of {n_drones} drones, about {size / 2**30:.3g} GiB of "
        f"results; a run may store at most {MAX_RESULT_BYTES / 2**30:g} GiB: save fewer "
        "samples (a longer sample_interval) or fly a shorter duration",
    )


def network_error(network: NetworkModel, settings: SimulationSettings) -> None:
    """Raise the error for a ``[network]`` table these settings cannot run."""
    if settings.mode != "sampled":
        raise ScenarioError(
            "network",
            f"unreliable links need the sampled-data mode, not {settings.mode!r}: set "
            'simulation.mode = "sampled" (or --mode sampled), or remove the [network] table',
        )
    switching_error(network, settings)
    rate = network.rate_hz
    if rate is None:
        return
    ratio = settings.rate_hz / rate
    if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-9 * ratio:
        raise ScenarioError(
            "network.rate_hz",
            f"{rate:g} Hz must be the controller rate {settings.rate_hz:g} Hz divided by a "
            "whole number (drones send at most once a tick)",
        )


def switching_error(network: NetworkModel, settings: SimulationSettings) -> None:
    """Raise the error for a random ``[network.switching]`` that would switch faster than
    the controller ticks or more than :data:`MAX_SWITCHES` times (bounded before any graph
    sequence is made)."""
    sw = network.switching
    if sw is not None and sw.kind == "schedule":
        ticks = [switch_tick(t, settings.rate_hz) for t in sw.times]
        for k in range(len(ticks) - 1):
            if ticks[k] == ticks[k + 1] and sw.times[k] <= settings.duration:
                raise ScenarioError(
                    "network.switching.times",
                    f"times[{k}] = {sw.times[k]:g} s and times[{k + 1}] = {sw.times[k + 1]:g} "
                    f"s fall on one controller tick (tick {ticks[k]} at {settings.rate_hz:g} "
                    "Hz: a graph holds from the first tick at or after its time), so the "
                    "first would never fly; space them at least one period "
                    f"({1.0 / settings.rate_hz:g} s) apart",
                )
    if sw is not None and sw.kind == "random":
        period = 1.0 / settings.rate_hz
        if sw.dwell < period * (1 - 1e-9):
            raise ScenarioError(
                "network.switching.dwell",
                f"{sw.dwell:g} s is shorter than one controller period ({period:g} s): the "
                "graph can change at most once a tick; give at least that",
            )
        switches = settings.duration / sw.dwell + 1
        if switches > MAX_SWITCHES:
            raise ScenarioError(
                "network.switching.dwell",
                f"{sw.dwell:g} s over {settings.duration:g} s makes {switches:,.0f} switches; at "
                f"most {MAX_SWITCHES:,} (a longer dwell or a shorter flight)",
            )


def per_drone_actuation(actuation: Actuation, n: int) -> Actuation:
    """``actuation`` with one limit per drone (a single limit applies to every drone)."""
    u = actuation.u_max
    if u is None or u.shape == (n,):
        return actuation
    if u.shape != (1,):
        raise ScenarioError("drones.u_max", f"needs one value or one per drone ({n}), got {u.size}")
    return replace(actuation, u_max=np.full(n, u[0]))


def vehicle_error(
    vehicle: VehicleSpec, s: SimulationSettings, actuation: Actuation, plant: Plant
) -> None:
    """Raise the error for RotorPy vehicles a scenario of these settings, actuator limits
    and (double-integrator) plant cannot fly."""
    if s.mode != "sampled":
        raise ScenarioError(
            "plant.model",
            f"RotorPy vehicles need the sampled-data mode, not {s.mode!r}: set "
            'simulation.mode = "sampled" (or --mode sampled); the law then runs at rate_hz '
            "and RotorPy at plant.physics_step",
        )
    vehicle.substeps(1.0 / s.rate_hz)
    if actuation.u_max is not None:
        raise ScenarioError(
            "drones.u_max",
            "RotorPy vehicles are limited by their own motors (rotor_speed_max); drones.u_max "
            "applies to the double integrator: remove it",
        )
    for name in ("dE", "dGamma"):
        if np.any(getattr(plant, name) != 0):
            raise ScenarioError(
                f"drones.{name}",
                "the true dynamics of a RotorPy vehicle are RotorPy's; an uncertainty of the "
                "double integrator does not apply: remove it (E_nom and Gamma_nom are what "
                "the law is told)",
            )
