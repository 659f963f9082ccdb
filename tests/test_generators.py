"""Named graphs and formation shapes, on their own and through scenario files."""

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.core.assumptions import unreachable
from formflight.core.graph import Graph
from formflight.errors import ScenarioError
from formflight.scenario import generators as gen
from formflight.scenario import parse_document
from formflight.scenario.model import paper_scenario

ROOT = Path(__file__).resolve().parents[1]
PAPER = tomllib.loads((ROOT / "examples" / "paper.toml").read_text())


def _pairs(edges):
    return sorted((a, b) for a, b, _ in edges)


def _adjacency(n, edges):
    A = np.zeros((n + 1, n + 1))
    for a, b, w in edges:
        A[b, a] = w
    return A


def test_chain_ring_star():
    assert _pairs(gen.chain([1, 2, 3])) == [(1, 2), (2, 3)]
    assert _pairs(gen.ring([1, 2, 3])) == [(1, 2), (2, 3), (3, 1)]
    assert _pairs(gen.ring([1, 2])) == [(1, 2)]  # two nodes: a ring is a chain
    assert _pairs(gen.chain([1, 2, 3], bidirectional=True)) == [(1, 2), (2, 1), (2, 3), (3, 2)]
    assert _pairs(gen.star([1, 2, 3, 4], hub=2)) == [(2, 1), (2, 3), (2, 4)]
    assert all(w == 0.5 for *_, w in gen.star([1, 2, 3], 1, weight=0.5))
    assert gen.leader_edges([1, 3], 2.0) == [(0, 1, 2.0), (0, 3, 2.0)]


def test_knn_listens_to_the_nearest():
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [3, 0, 0], [7, 0, 0]])
    edges = gen.knn([1, 2, 3, 4], pts, k=1)
    # each drone hears its nearest: 1<-2, 2<-1, 3<-2, 4<-3
    assert _pairs(edges) == [(1, 2), (2, 1), (2, 3), (3, 4)]
    two = gen.knn([1, 2, 3, 4], pts, k=2)
    assert sorted(a for a, b, _ in two if b == 4) == [2, 3]
    # ties broken by the lower drone number
    square = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    assert sorted(a for a, b, _ in gen.knn([1, 2, 3, 4], square, k=2) if b == 1) == [2, 3]


def _knn_every_pair(nodes, points, k, weight=1.0, bidirectional=False):
    """The generator as it was before its k-d tree: every node against every node (the
    reference the k-d tree's edges must equal, in the same order)."""
    idx = np.array([int(i) for i in nodes], dtype=np.int64)
    P = np.asarray(points, float)[idx - 1]
    edges = []
    for a, i in enumerate(idx.tolist()):
        d = np.linalg.norm(P - P[a], axis=1)
        d[a] = np.inf
        order = np.lexsort((idx, d))[: min(k, idx.size - 1)]
        edges.extend((int(j), i, weight) for j in idx[order])
    return gen._both_ways(edges) if bidirectional else edges


def _points(kind, n, seed):
    """Points in general position, on a grid (ties in distance), with heaps of duplicates
    and at one point (every distance ties), or spread over many orders of magnitude."""
    rng = np.random.default_rng(seed)
    if kind == "random":
        return rng.normal(size=(n, 3)) * 10.0
    if kind == "grid":
        side = int(np.ceil(np.sqrt(n)))
        g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
        return np.column_stack([1.5 * g, np.zeros(n)])
    if kind == "duplicates":
        return rng.integers(0, 3, size=(n, 3)).astype(float)
    if kind == "heap":
        return np.zeros((n, 3))
    return rng.normal(size=(n, 3)) * 10.0 ** rng.integers(-8, 8, size=(n, 1))


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    kind=st.sampled_from(["random", "grid", "duplicates", "heap", "scales"]),
    n=st.integers(2, 60),
    k=st.integers(1, 12),
    seed=st.integers(0, 2**31),
    subset=st.booleans(),
    both=st.booleans(),
)
def test_knn_k_d_tree_equals_every_pair(kind, n, k, seed, subset, both):
    """The k-d tree's edges are the every-pair method's, in the same order, on random
    inputs (ties and duplicates included), over all drones or a subset of them."""
    points = _points(kind, n, seed)
    nodes = list(range(1, n + 1))
    if subset:
        nodes = sorted(np.random.default_rng(seed).permutation(nodes)[: max(2, n // 2)].tolist())
    kk = min(k, len(nodes) - 1)
    assert gen.knn(nodes, points, kk, 0.5, both) == _knn_every_pair(nodes, points, kk, 0.5, both)


def test_knn_many_ties_fall_back_to_every_node(monkeypatch):
    """Over a thousand drones at one point (more ties than the k-d tree is asked for):
    those drones' rows come from every node's distance, and the edges are the same."""
    points = np.zeros((1500, 3))
    points[::7] = 1.0
    nodes = list(range(1, 1501))
    rows = []
    every = gen._knn_rows
    monkeypatch.setattr(gen, "_knn_rows", lambda *a: rows.append(a[-1]) or every(*a))
    assert gen.knn(nodes, points, 3) == _knn_every_pair(nodes, points, 3)
    assert len(rows) == 1500 - 1500 // 7 - 1  # the drones at the origin


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(2, 30), st.integers(0, 10_000), st.floats(0.0, 0.5))
def test_random_graph_is_seeded_and_spans(n, seed, p):
    nodes = list(range(1, n + 1))
    a = gen.random_graph(nodes, p, seed, roots=[1])
    assert a == gen.random_graph(nodes, p, seed, roots=[1])
    edges = a + gen.leader_edges([1])
    assert unreachable(_adjacency(n, edges)) == []
    assert len(set(_pairs(a))) == len(a)
    assert all(x != y for x, y, _ in a)


def test_random_graph_without_tree_can_leave_drones_out():
    edges = gen.random_graph(list(range(1, 9)), 0.0, 1, tree=False)
    assert edges == []


def test_wedge_is_the_paper_formation():
    np.testing.assert_array_equal(gen.wedge(5, 5.0, 1.0), paper_scenario(1).formation)


def test_line_ring_grid_shapes():
    line = gen.line(4, 2.0)
    np.testing.assert_allclose(line[:, 0], [-3, -1, 1, 3])
    np.testing.assert_allclose(gen.line(3, 1.0, axis="z")[:, 2], [-1, 0, 1])
    ring = gen.ring_shape(6, spacing=4.0)
    np.testing.assert_allclose(np.linalg.norm(ring[1] - ring[0]), 4.0)
    np.testing.assert_allclose(ring[0], [0.0, 4.0, 0.0], atol=1e-12)  # radius = chord for n=6
    np.testing.assert_allclose(np.linalg.norm(gen.ring_shape(5, radius=3.0), axis=1), 3.0)
    grid = gen.grid(50, 3.0, 10)
    assert grid.shape == (50, 3)
    np.testing.assert_allclose(grid.mean(axis=0), 0.0, atol=1e-12)
    assert len(np.unique(grid[:, 1])) == 5 and len(np.unique(grid[:, 0])) == 10
    assert grid[0, 1] > grid[-1, 1]  # the first row is in front (+y)
    np.testing.assert_allclose(
        gen.rotate_z(np.array([[0.0, 1, 0]]), 90.0), [[-1, 0, 0]], atol=1e-12
    )


# -- through scenario files -----------------------------------------------------------------


def _doc(**sections):
    doc = copy.deepcopy(PAPER)
    for key, value in sections.items():
        doc[key] = value
    return doc


def test_formation_shape_in_a_file_matches_explicit_offsets():
    spec = parse_document(_doc(formation={"shape": "wedge", "spacing": 5.0, "drop": 1.0}))
    np.testing.assert_array_equal(spec.formation, paper_scenario(1).formation)
    turned = parse_document(
        _doc(
            formation={"shape": "v", "spacing": 5.0, "heading_deg": 90.0, "centre": [1.0, 2.0, 3.0]}
        )
    )
    np.testing.assert_allclose(turned.formation[1], [5.0 + 1, -5.0 + 2, 3.0])


def test_jitter_is_seeded():
    shape = {"shape": "grid", "spacing": 2.0, "jitter": 0.5, "seed": 4}
    doc = _doc()
    doc["drones"]["p_init"] = shape
    a, b = parse_document(doc).p_init, parse_document(copy.deepcopy(doc)).p_init
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - gen.grid(5, 2.0)).max() <= 0.5
    doc["drones"]["p_init"] = {"shape": "grid", "spacing": 2.0, "jitter": 0.5}
    with pytest.raises(ScenarioError, match=r"drones\.p_init\.seed"):
        parse_document(doc)


@pytest.mark.parametrize(
    ("graph", "pairs"),
    [
        ({"generator": "chain", "leader_to": [1]}, [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5)]),
        (
            {"generator": {"kind": "ring"}, "leader_to": [1, 3], "leader_weight": 2.0},
            [(0, 1), (0, 3), (1, 2), (2, 3), (3, 4), (4, 5), (5, 1)],
        ),
        (
            {
                "generator": [
                    {"kind": "star", "hub": 1, "nodes": [1, 2, 3]},
                    {"kind": "chain", "nodes": [3, 4, 5]},
                ],
                "leader_to": [1],
            },
            [(0, 1), (1, 2), (1, 3), (3, 4), (4, 5)],
        ),
        (
            {"generator": {"kind": "knn", "k": 1}, "leader_to": [1]},
            [(0, 1), (1, 2), (1, 3), (2, 1), (2, 4), (3, 5)],
        ),
        (
            {"edges": [[0, 1]], "generator": {"kind": "chain"}},
            [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5)],
        ),
    ],
)
def test_graph_generators_in_a_file(graph, pairs):
    spec = parse_document(_doc(graph=graph))
    A = spec.graph.adjacency
    got = sorted((int(j), int(i)) for i, j in zip(*np.nonzero(A)))
    assert got == sorted(pairs)
    if "leader_weight" in graph:
        assert A[1, 0] == A[3, 0] == 2.0
    spec.scenario()  # and Assumption 1 holds


def test_random_generator_in_a_file_is_reproducible():
    g = {"generator": {"kind": "random", "p": 0.3, "seed": 5}, "leader_to": [2]}
    a = parse_document(_doc(graph=g)).graph.adjacency
    b = parse_document(_doc(graph=copy.deepcopy(g))).graph.adjacency
    np.testing.assert_array_equal(a, b)
    assert unreachable(a) == []
    assert a[2, 0] == 1.0 and a[1:, 0].sum() == 1.0  # only drone 2 hears the leader


@pytest.mark.parametrize(
    ("graph", "field", "said"),
    [
        (  # a generator's edge that an explicit edge made first
            {"edges": [[2, 1]], "generator": {"kind": "knn", "k": 2}, "leader_to": [1]},
            "graph.generator",
            "duplicate edge 2 -> 1 (already made by graph.edges[0])",
        ),
        (  # two generators making one edge
            {"generator": [{"kind": "knn", "k": 1}, {"kind": "chain"}], "leader_to": [1]},
            "graph.generator[1]",
            "(already made by graph.generator[0])",
        ),
        (  # the leader's edge made again by leader_to
            {"edges": [[0, 1]], "generator": {"kind": "knn", "k": 2}, "leader_to": [1]},
            "graph.leader_to[0]",
            "duplicate edge 0 -> 1 (already made by graph.edges[0])",
        ),
    ],
)
def test_a_duplicate_edge_names_the_field_that_made_it_first(graph, field, said):
    """Edges of a generator (gathered as arrays) and single ones share one check: the
    first duplicate, in the order the fields are read, names both fields."""
    doc = _doc()
    doc["graph"] = graph
    with pytest.raises(ScenarioError) as err:
        parse_document(doc)
    assert field in str(err.value) and said in str(err.value)


def test_a_knn_generator_in_a_file_gives_the_edges_of_gen_knn():
    """The file's knn generator (arrays) makes exactly :func:`gen.knn`'s edges, both ways
    too, and the leader's."""
    for both in (False, True):
        doc = _doc()
        doc["graph"] = {"generator": {"kind": "knn", "k": 2, "bidirectional": both},
                        "leader_to": [1]}  # fmt: skip
        spec = parse_document(doc)
        n = spec.n_drones
        want = [*gen.knn(range(1, n + 1), spec.formation, 2, 1.0, both), (0, 1, 1.0)]
        assert spec.scenario().graph.edges == Graph.from_edges(n, want).edges
