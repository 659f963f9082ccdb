"""Which fleet a run's RotorPy vehicles are: batched (one compiled kernel) or RotorPy's own
classes one at a time, as ``[plant] fleet`` and their number say; what a step costs."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from .vehicle import VehicleSpec

if TYPE_CHECKING:
    from .batched import BatchedFleet
    from .fleet import RotorPyFleet

#: ``over(work, n)`` runs ``work(lo, hi)`` over disjoint ranges covering ``0 .. n`` (threads)
Over = Callable[[Callable[[int, int], None], int], None]


def _serial(work: Callable[[int, int], None], n: int) -> None:
    work(0, n)


def vehicle_fleet(
    vehicle: VehicleSpec,
    p_init: np.ndarray,
    v_init: np.ndarray,
    control_dt: float,
    over: Over = _serial,
) -> RotorPyFleet | BatchedFleet:
    """N RotorPy vehicles from ``p_init, v_init`` (N, 3): a :class:`BatchedFleet` (its
    ranges of vehicles run by ``over``, e.g. in threads) or a :class:`RotorPyFleet`, as
    ``vehicle.fleet`` and N say (:meth:`VehicleSpec.batched`)."""
    if vehicle.batched(int(p_init.shape[0])):
        from .batched import BatchedFleet

        return BatchedFleet(vehicle, p_init, v_init, control_dt, over)
    from .fleet import RotorPyFleet

    return RotorPyFleet(vehicle, p_init, v_init, control_dt)


def step_cost(spec: VehicleSpec, steps: int = 25, n: int = 1) -> float:
    """Seconds one vehicle's physics step takes here (the wind, the command and the step)
    in a fleet of ``n`` vehicles hovering (the fleet ``spec`` gives ``n``: batched or
    RotorPy's, :func:`vehicle_fleet`), one thread: what a real-time
    plant must budget for."""
    import time

    p, v = np.zeros((n, 3)), np.zeros((n, 3))
    fleet = vehicle_fleet(spec, p.copy(), v.copy(), spec.physics_step)
    u = np.zeros((n, 3))
    fleet.advance(0.0, p, v, u)  # first call: imports and caches (or compiles)
    start = time.perf_counter()
    for k in range(steps):
        fleet.advance(k * spec.physics_step, p, v, u)
    return (time.perf_counter() - start) / (steps * n)
