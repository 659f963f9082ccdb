"""formflight: fully distributed robust formation flying of drone swarms.

Implements the cooperative-output-regulation scheme of Gao, Li & Cai (Drones 2022).
"""

from __future__ import annotations

import logging

from .campaign import sweep
from .core.graph import Graph
from .core.leader import Leader, minimal_polynomial
from .core.plant import Plant
from .engines import simulate
from .errors import (
    FormflightError,
    OutputExistsError,
    RiccatiError,
    ScenarioError,
    SimulationError,
)
from .scenario import Gains, Scenario, SimulationSettings, paper_scenario
from .version import __version__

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
