"""What a result file says about its run, read from the file alone.

The one reader of a result dataset's description (the graph, the formation): the reports
(``formflight animate``, ``formflight report``) and anything else that needs the run's
structure without its scenario file use these functions. They read the variables that
:func:`formflight.results.cf.static_variables` writes (``edge_source``, ``edge_target``,
``edge_weight``, ``formation_offset``), and the stored scenario (JSON) of a file written
before them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..scenario.model import stored_dict


def scenario_dict(ds: Any) -> dict[str, Any]:
    """The resolved scenario stored with the run (``Scenario.to_dict``), as plain data."""
    return stored_dict(ds.attrs)


def graph_edges(ds: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The communication graph's edges ``(source, target, weight)``, each of shape (E,):
    node 0 is the virtual leader, drones are 1..N; ``source`` sends to ``target``."""
    if "edge_source" in ds.variables:
        return (
            np.asarray(ds["edge_source"].values, dtype=np.int64),
            np.asarray(ds["edge_target"].values, dtype=np.int64),
            np.asarray(ds["edge_weight"].values, dtype=float),
        )
    edges = scenario_dict(ds)["graph"]["edges"]
    if not edges:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty.copy(), np.zeros(0)
    arr = np.asarray(edges, dtype=float)
    return arr[:, 0].astype(np.int64), arr[:, 1].astype(np.int64), arr[:, 2]


def formation_offsets(ds: Any) -> np.ndarray:
    """The formation offsets ``p_fi`` (N, 3), m."""
    if "formation_offset" in ds.variables:
        return np.asarray(ds["formation_offset"].values, dtype=float)
    return np.asarray(scenario_dict(ds)["formation"], dtype=float)
