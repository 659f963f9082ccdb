"""Scenarios: the :class:`Scenario` of one flight, and scenario files (TOML or YAML).

Modules: ``model`` (Scenario, Safety, Gains, the paper's scenario), ``settings``
(SimulationSettings), ``bounds`` (checks across tables), ``serial`` (stored), ``schema``
(the file schema), ``read`` (file syntax), ``messages`` (errors in the file's words),
``values``, ``build_leader``, ``build_graph``, ``build`` (a document into a
``ScenarioSpec``), ``spec``, ``generators`` (named graphs and shapes), ``checks`` and
``report`` (``formflight check``), ``starter`` (``formflight init``).

The names below are imported on first use (module ``__getattr__``), so that
``formflight.scenario.model`` alone (what the command line's options need) loads no
file-reading or schema code.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_attributes

if TYPE_CHECKING:
    from .build import load_scenario as load_scenario
    from .build import load_spec as load_spec
    from .build import load_swarm_key as load_swarm_key
    from .build import loads_scenario as loads_scenario
    from .build import parse_document as parse_document
    from .model import Gains as Gains
    from .model import Scenario as Scenario
    from .model import paper_scenario as paper_scenario
    from .read import FORMATS as FORMATS
    from .read import file_format as file_format
    from .read import parse_text as parse_text
    from .read import read_document as read_document
    from .schema import ScenarioFile as ScenarioFile
    from .schema import json_schema as json_schema
    from .schema import json_schema_text as json_schema_text
    from .settings import INTEGRATORS as INTEGRATORS
    from .settings import SimulationSettings as SimulationSettings
    from .spec import ScenarioSpec as ScenarioSpec
    from .spec import SwarmKey as SwarmKey

_LAZY = {
    "load_scenario": ".build",
    "load_spec": ".build",
    "load_swarm_key": ".build",
    "loads_scenario": ".build",
    "parse_document": ".build",
    "INTEGRATORS": ".settings",
    "Gains": ".model",
    "Scenario": ".model",
    "SimulationSettings": ".settings",
    "paper_scenario": ".model",
    "FORMATS": ".read",
    "file_format": ".read",
    "parse_text": ".read",
    "read_document": ".read",
    "ScenarioFile": ".schema",
    "json_schema": ".schema",
    "json_schema_text": ".schema",
    "ScenarioSpec": ".spec",
    "SwarmKey": ".spec",
}
__all__ = sorted(_LAZY)


__getattr__ = lazy_attributes(__name__, _LAZY, globals())
