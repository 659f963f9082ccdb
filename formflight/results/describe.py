"""What a result file says about its run, read from the file alone.

The one reader of a result dataset's description (the graph, the formation): the reports
(``formflight animate``, ``formflight report``) and anything else that needs the run's
structure without its scenario file use these functions.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np


def scenario_dict(ds: Any) -> dict[str, Any]:
    """The resolved scenario stored with the run (``Scenario.to_dict``), as plain data."""
    text = ds.attrs.get("scenario")
    if not isinstance(text, str):
        raise ValueError("the dataset has no 'scenario' attribute: not a formflight result")
    out = json.loads(text)
    if not isinstance(out, dict):
        raise ValueError("the dataset's 'scenario' attribute is not a JSON object")
    return out


def graph_edges(ds: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The communication graph's edges ``(source, target, weight)``, each of shape (E,):
    node 0 is the virtual leader, drones are 1..N; ``source`` sends to ``target``."""
    edges = scenario_dict(ds)["graph"]["edges"]
    if not edges:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty.copy(), np.zeros(0)
    arr = np.asarray(edges, dtype=float)
    return arr[:, 0].astype(np.int64), arr[:, 1].astype(np.int64), arr[:, 2]


def formation_offsets(ds: Any) -> np.ndarray:
    """The formation offsets ``p_fi`` (N, 3), m."""
    return np.asarray(scenario_dict(ds)["formation"], dtype=float)
