"""The communication digraph: Laplacian, H, Assumption 1, consensus terms."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formflight.core.graph import Graph, local_innovation, paper_graph
from formflight.errors import ScenarioError


def test_paper_graph():
    g = paper_graph()
    assert g.n_drones == 5
    np.testing.assert_array_equal(g.leader_weights, [1, 0, 0, 0, 0])
    assert g.in_neighbours(3) == [1, 2]
    assert g.min_re_eig_H == pytest.approx(1.0)
    assert g.unreachable == []


@st.composite
def rooted_graphs(draw):
    n = draw(st.integers(1, 9))
    A = np.zeros((n + 1, n + 1))
    for i in range(1, n + 1):  # a random spanning tree first
        parent = draw(st.integers(0, i - 1))
        A[i, parent] = draw(st.floats(0.1, 3.0))
    extra = draw(st.lists(st.tuples(st.integers(0, n), st.integers(1, n)), max_size=2 * n))
    for j, i in extra:
        if i != j:
            A[i, j] = draw(st.floats(0.1, 3.0))
    perm = np.concatenate([[0], 1 + np.random.default_rng(draw(st.integers(0, 99))).permutation(n)])
    return Graph(A[np.ix_(perm, perm)])


@given(g=rooted_graphs(), seed=st.integers(0, 2**31))
def test_innovation_is_minus_H_plus_leader(g, seed):
    """sum_j a_ij (y_j - y_i) + a_i0 (y_0 - y_i) = -(H y)_i + a_i0 y_0."""
    rng = np.random.default_rng(seed)
    y = rng.normal(size=(g.n_drones, 4))
    y0 = rng.normal(size=4)
    expected = -g.H @ y + g.leader_weights[:, None] * y0
    np.testing.assert_allclose(g.innovation(y, y0), expected, atol=1e-12)
    assert np.linalg.eigvals(g.H.toarray()).real.min() > 0  # Assumption 1 => H is stable


@given(g=rooted_graphs(), seed=st.integers(0, 2**31))
def test_local_innovation_matches_swarm(g, seed):
    rng = np.random.default_rng(seed)
    y = rng.normal(size=(g.n_drones, 3))
    y0 = rng.normal(size=3)
    full = g.innovation(y, y0)
    for i in range(1, g.n_drones + 1):
        nb = g.in_neighbours(i)
        w = g.adjacency[i, nb]
        own = y[i - 1]
        local = local_innovation(
            own, y[np.array(nb, dtype=int) - 1].reshape(len(nb), 3), w, g.leader_weights[i - 1], y0
        )
        np.testing.assert_allclose(local, full[i - 1], atol=1e-12)


def test_unreachable_drones_are_named():
    with pytest.raises(ScenarioError, match="drones 3, 4") as info:
        Graph.from_edges(4, [(0, 1), (1, 2), (3, 4), (4, 3)])
    assert info.value.field == "graph"


@pytest.mark.parametrize(
    ("edges", "field", "text"),
    [
        ([(0, 1), (1, 1)], "graph.edges[1]", "self-loop"),
        ([(0, 1), (0, 1)], "graph.edges[1]", "duplicate"),
        ([(0, 1), (1, 5)], "graph.edges[1]", "out of range"),
        ([(0, 1), (-1, 1)], "graph.edges[1]", "out of range"),
        ([(0, 1, -2.0)], "graph.edges[0]", "> 0"),
        ([(0, 1, float("nan"))], "graph.edges[0]", "finite"),
    ],
)
def test_edge_list_errors(edges, field, text):
    with pytest.raises(ScenarioError, match=text) as info:
        Graph.from_edges(2, edges)
    assert info.value.field == field


@pytest.mark.parametrize(
    ("A", "field"),
    [
        ([[0, 0], [-1, 0]], "graph.adjacency[1][0]"),
        ([[0, 0], [1, 1]], "graph.adjacency[1][1]"),
        ([[0, 1], [1, 0]], "graph.adjacency[0][1]"),
        ([[0, 0], [np.inf, 0]], "graph.adjacency"),
        ([[0, 0, 0]], "graph.adjacency"),
    ],
)
def test_adjacency_errors(A, field):
    with pytest.raises(ScenarioError) as info:
        Graph(np.array(A, dtype=float))
    assert info.value.field == field
