"""The true plants the law flies: the paper's double integrators (with actuator limits) or
RotorPy quadrotors. One interface, :class:`PlantModel`; the law never sees which."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

from ..core.plant import Plant
from ..lazy import lazy_attributes
from .choice import Over as Over
from .choice import _serial
from .choice import vehicle_fleet as vehicle_fleet
from .command_limit import CommandLimit as CommandLimit
from .limits import ANTI_WINDUP as ANTI_WINDUP
from .limits import LIMIT_KINDS as LIMIT_KINDS
from .limits import Actuation as Actuation
from .linear import LinearPlant as LinearPlant
from .vehicle import BATCHED_FROM as BATCHED_FROM
from .vehicle import COMMANDS as COMMANDS
from .vehicle import FLEETS as FLEETS
from .vehicle import LIMITS as LIMITS
from .vehicle import VEHICLES as VEHICLES
from .vehicle import WIND_KINDS as WIND_KINDS
from .vehicle import VehicleSpec as VehicleSpec
from .vehicle import WindSpec as WindSpec
from .vehicle import max_acceleration as max_acceleration
from .vehicle import nominal_model as nominal_model

if TYPE_CHECKING:
    from .batched import BatchedFleet as BatchedFleet
    from .choice import step_cost as step_cost
    from .fleet import RotorPyFleet as RotorPyFleet
    from .identify import Identification as Identification
    from .identify import identify as identify

#: imported on first use: the fleets and the identification load scipy.signal, RotorPy, numba
_LAZY = {
    "BatchedFleet": ".batched",
    "RotorPyFleet": ".fleet",
    "step_cost": ".choice",
    "Identification": ".identify",
    "identify": ".identify",
}


__getattr__ = lazy_attributes(__name__, _LAZY, globals())


class PlantModel(Protocol):
    """A true plant stepped one controller period at a time under a held command."""

    def advance(self, t: float, p: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``p, v`` (N, 3) from time ``t`` (s) one period on under ``u`` (N, 3) m/s^2, in
        place; returns (N,) bool: the drones whose command met an actuator limit."""
        ...

    def sample(self) -> dict[str, np.ndarray]:
        """The plant's states worth keeping beside ``p, v`` (name: (N, ...) array)."""
        ...

    @property
    def saturation_fraction(self) -> np.ndarray:
        """(N,) fraction of steps so far on which each drone met an actuator limit."""
        ...


def make_plant(
    plant: Plant,
    actuation: Actuation,
    vehicle: VehicleSpec | None,
    p_init: np.ndarray,
    v_init: np.ndarray,
    control_dt: float,
    outside: bool = False,
    over: Over = _serial,
) -> PlantModel | None:
    """The plant a run steps outside the compiled tick; None where the tick's own exact
    integration of the unlimited double integrators does it (the fast path; ``outside``:
    never, the command is changed between the law and the plant). RotorPy vehicles:
    :func:`vehicle_fleet`."""
    if vehicle is not None:
        return vehicle_fleet(vehicle, p_init, v_init, control_dt, over)
    if actuation.limited or outside:
        return LinearPlant(plant, actuation, control_dt)
    return None
