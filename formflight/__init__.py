"""formflight: fully distributed robust formation flying of drone swarms.

Implements the cooperative-output-regulation scheme of Gao, Li & Cai (Drones 2022).

The public names below are imported on first use (module ``__getattr__``), so that
``import formflight`` and the command line's ``--help`` load neither scipy, xarray, numba,
dask nor matplotlib.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from .errors import (
    FormflightError,
    OutputExistsError,
    RiccatiError,
    ScenarioError,
    SimulationError,
)
from .lazy import lazy_attributes
from .version import __version__

if TYPE_CHECKING:
    from .campaign import sweep
    from .core.graph import Graph
    from .core.leader import Leader, minimal_polynomial
    from .core.plant import Plant
    from .engines import simulate
    from .scenario import Gains, Scenario, SimulationSettings, paper_scenario

#: public name -> the module that defines it (imported when the name is first used)
_LAZY = {
    "sweep": ".campaign",
    "Graph": ".core.graph",
    "Leader": ".core.leader",
    "minimal_polynomial": ".core.leader",
    "Plant": ".core.plant",
    "simulate": ".engines",
    "Gains": ".scenario",
    "Scenario": ".scenario",
    "SimulationSettings": ".scenario",
    "paper_scenario": ".scenario",
}


__getattr__ = lazy_attributes(__name__, _LAZY, globals())


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])


# The library reports through the ``formflight`` logger hierarchy and leaves the output to
# the application (the command line configures it: formflight.cli.logs).
logging.getLogger(__name__).addHandler(logging.NullHandler())

__all__ = [
    "FormflightError",
    "Gains",
    "Graph",
    "Leader",
    "OutputExistsError",
    "Plant",
    "RiccatiError",
    "Scenario",
    "ScenarioError",
    "SimulationError",
    "SimulationSettings",
    "__version__",
    "minimal_polynomial",
    "paper_scenario",
    "simulate",
    "sweep",
]
