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

from ..scenario.serial import stored_dict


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


def graph_schedule(ds: Any) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
    """The communication graph over time: ``[(start s, source, target, weight), ...]`` in
    time order, the first from 0 s, each in force until the next starts; one entry when the
    graph is fixed. A ``[network.switching]`` table's graphs (schedule or seeded random
    sequence, as the sampled engine follows it) replace the scenario's own graph from their
    start times. Nodes as in :func:`graph_edges`: 0 the leader, drones 1..N by position."""
    from ..network import graph_sequence
    from ..network.model import Switching

    scenario = scenario_dict(ds)
    base = graph_edges(ds)
    network = scenario.get("network") or {}
    sw = network.get("switching")
    if not sw:
        return [(0.0, *base)]
    switching = Switching(
        kind=sw["kind"],
        graphs=tuple(tuple((int(e[0]), int(e[1]), float(e[2])) for e in g) for g in sw["graphs"]),
        times=tuple(float(x) for x in sw.get("times") or ()),
        order=tuple(int(x) for x in sw.get("order") or ()),
        dwell=float(sw.get("dwell") or 0.0),
        seed=int(sw.get("seed") or 0),
        window=sw.get("window"),
    )
    ids = network.get("ids")
    n = len(scenario["formation"])
    position = {0: 0, **{int(d): k + 1 for k, d in enumerate(ids or range(1, n + 1))}}
    out = []
    for start, g in graph_sequence(switching, float(scenario["simulation"]["duration"])):
        if g < 0:
            out.append((start, *base))
            continue
        edges = switching.graphs[g]
        src = np.array([position[j] for j, _, _ in edges], dtype=np.int64)
        dst = np.array([position[i] for _, i, _ in edges], dtype=np.int64)
        out.append((start, src, dst, np.array([w for _, _, w in edges], dtype=float)))
    return out


def graph_at(
    schedule: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]], t: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``(source, target, weight)`` of :func:`graph_schedule`'s entry in force at ``t`` s."""
    starts = np.array([s for s, *_ in schedule])
    k = max(0, int(np.searchsorted(starts, t + 1e-9, side="right")) - 1)
    _, src, dst, w = schedule[k]
    return src, dst, w
