"""The swarm engines: continuous-time (one ODE) and sampled-data (digital controllers)."""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from ..blas import single_threaded
from ..kernels import BLOWUP_M
from ..lazy import lazy_attributes
from ..scenario.model import Scenario, SimulationSettings
from .compile import MODES, cache_is_cold, prepare, say
from .compile import warm_up as _warm_modes

if TYPE_CHECKING:
    import xarray as xr

    from .continuous import simulate_continuous as simulate_continuous
    from .sampled import simulate_sampled as simulate_sampled

__all__ = [
    "BLOWUP_M",
    "cache_is_cold",
    "prepare",
    "simulate",
    "simulate_continuous",
    "simulate_sampled",
    "warm_up",
]

#: imported on first use: the engines load xarray and scipy.integrate, which a node
#: process of ``formflight swarm`` (it imports ``engines.links``) does not need
_LAZY = {"simulate_continuous": ".continuous", "simulate_sampled": ".sampled"}

__getattr__ = lazy_attributes(__name__, _LAZY, globals())

log = logging.getLogger(__name__)


@single_threaded()
def simulate(
    scenario: Scenario,
    settings: SimulationSettings | None = None,
    progress: bool = False,
    internal_model: bool = True,
) -> xr.Dataset:
    """Run ``scenario`` in the mode its settings name and return the result dataset.

    Coordinates ``time`` (s), ``drone`` (1..N), ``axis`` (x, y, z), ``coef`` (1..phi);
    variables ``p, v, e, u, p_hat`` (time, drone, axis), ``alpha`` (time, drone, coef),
    ``p0`` (time, axis). Raises :class:`SimulationError` on any numerical failure.
    ``internal_model=False`` runs the ablation with ``z`` frozen at zero (continuous mode).
    With ``progress`` the kernels are compiled first (:func:`prepare`, one line on standard
    error when numba's cache is cold), so the bar starts with the run.
    """
    settings = settings or scenario.simulation
    scenario = replace(scenario, simulation=settings)
    log.debug(
        "simulating %s: %d drones, %s mode, %g s",
        scenario.name,
        scenario.n_drones,
        settings.mode,
        settings.duration,
    )
    if progress:
        prepare([scenario])
    from .continuous import simulate_continuous
    from .sampled import simulate_sampled

    if settings.mode == "sampled":
        if not internal_model:
            raise ValueError("internal_model=False is only available in continuous mode")
        return simulate_sampled(scenario, progress=progress)
    return simulate_continuous(scenario, progress=progress, internal_model=internal_model)


def warm_up(notice: bool = True) -> None:
    """Compile every kernel of both modes (or load it from numba's cache) on a tiny
    problem, so that processes started afterwards (one per drone) find them cached instead
    of each compiling them at once; one line on standard error first when the cache is
    cold (``notice``). Free when they are already compiled in this process."""
    from ..gains import ChordCare

    _warm_modes(MODES, say if notice else None)
    with single_threaded():  # the stacked chord iteration of the Riccati caches
        ChordCare("warm-up")(-np.eye(2)[None], np.ones((1, 2, 1)), np.eye(2), np.eye(1))
