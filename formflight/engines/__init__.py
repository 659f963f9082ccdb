"""The swarm engines: continuous-time (one ODE) and sampled-data (digital controllers)."""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import xarray as xr

from ..blas import single_threaded
from ..gains import ChordCare
from ..kernels import BLOWUP_M
from ..scenario.model import Scenario, SimulationSettings, paper_scenario
from .continuous import simulate_continuous
from .sampled import simulate_sampled

__all__ = ["BLOWUP_M", "simulate", "simulate_continuous", "simulate_sampled", "warm_up"]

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
    if settings.mode == "sampled":
        if not internal_model:
            raise ValueError("internal_model=False is only available in continuous mode")
        return simulate_sampled(scenario, progress=progress)
    return simulate_continuous(scenario, progress=progress, internal_model=internal_model)


@single_threaded()
def warm_up() -> None:
    """Compile every kernel (or load it from numba's cache) on a tiny problem, so that
    processes started afterwards (one per drone) find them cached instead of each
    compiling them at once."""
    sc = paper_scenario(1).with_settings(duration=0.05, sample_interval=0.05)
    simulate(sc)
    simulate(sc.with_settings(mode="sampled"))
    ChordCare("warm-up")(-np.eye(2)[None], np.ones((1, 2, 1)), np.eye(2), np.eye(1))
