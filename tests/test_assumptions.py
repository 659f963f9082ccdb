"""Each standing assumption is one predicate with one message: the constructors of the core
objects, the scenario loader and ``formflight check`` agree on it."""

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from formflight.core import assumptions
from formflight.core.graph import Graph
from formflight.core.leader import Leader
from formflight.core.plant import Plant
from formflight.errors import ScenarioError
from formflight.scenario import parse_document
from formflight.scenario.checks import check

PAPER = tomllib.loads((Path(__file__).resolve().parents[1] / "examples" / "paper.toml").read_text())


def _doc(**changes):
    doc = copy.deepcopy(PAPER)
    for key, value in changes.items():
        section, name = key.split("__")
        doc[section][name] = value
    return doc


def test_reachability():
    edges = [[0, 1], [1, 2], [2, 3], [4, 5], [5, 4]]
    spec = parse_document(_doc(graph__edges=edges), "f.toml")
    A = spec.graph.adjacency
    assert assumptions.unreachable(A) == spec.unreachable() == [4, 5]
    with pytest.raises(ScenarioError) as info:
        Graph(A)
    assert info.value.message == spec.violations()[0].message
    standing = [c for c in check(spec, margins=False).conditions if c.grade == "standing"]
    assert standing[0].ok is False and standing[0].drones == [4, 5]


def test_decaying_leader_modes():
    S0 = [[-0.5, 0.0], [0.0, 0.0]]
    doc = _doc()
    doc["leader"] = {"S0": S0, "W0": [[1.0, 1.0], [0.0, 0.0], [0.0, 0.0]], "r0": [1.0, 1.0]}
    spec = parse_document(doc)
    assert assumptions.decaying_modes(np.array(S0)).tolist() == [-0.5]
    with pytest.raises(ScenarioError) as info:
        Leader(np.array(S0), np.ones((3, 2)), np.ones(2))
    assert info.value.message == spec.violations()[0].message
    assert not assumptions.decaying_modes(np.array([[0.0, 1.0], [-1e-12, 0.0]])).size


def test_rank_of_gamma():
    G = np.broadcast_to(np.eye(3), (5, 3, 3)).copy()
    G[1] = np.diag([1.0, 1.0, 0.0])
    spec = parse_document(_doc(drones__Gamma_nom=G.tolist()))
    ranks, _ = assumptions.gamma_ranks(G)
    assert ranks.tolist() == [3, 2, 3, 3, 3] and spec.rank_deficient() == [2]
    with pytest.raises(ScenarioError) as info:
        Plant(-2 * np.eye(3), G, 0.0, 0.0)
    err = spec.violations()[0]
    assert (info.value.field, info.value.message) == (err.field, err.message)
    row = check(spec, margins=False).drones[1]
    assert row.rank_gamma == 2


@pytest.mark.parametrize(
    "edge", [[0, 1, -1.0], [1, 1], [1, 0], [0, 9]], ids=["weight", "self-loop", "leader", "range"]
)
def test_the_edge_rules_are_shared(edge):
    edges = [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], edge]
    with pytest.raises(ScenarioError) as from_file:
        parse_document(_doc(graph__edges=edges))
    with pytest.raises(ScenarioError) as from_python:
        Graph.from_edges(5, [tuple(e) for e in edges])
    assert from_file.value.field == from_python.value.field == "graph.edges[5]"
    assert from_file.value.message == from_python.value.message
