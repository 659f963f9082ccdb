"""The graph held as its edges: the same answers as the dense matrix, O(N + E) memory,
exact spectra through strongly connected components, and estimates said to be so."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import scipy.sparse
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.core.graph import Graph
from formflight.core.spectrum import _BOUND_GAP, DENSE_SPECTRUM_MAX
from formflight.errors import ScenarioError


def _random(n: int, p: float, seed: int, cycles: bool = True) -> np.ndarray:
    """A dense adjacency (N+1, N+1): a random tree from the leader plus random links."""
    rng = np.random.default_rng(seed)
    A = np.zeros((n + 1, n + 1))
    for i in range(1, n + 1):
        A[i, rng.integers(0, i)] = rng.uniform(0.5, 2.0)  # a tree from node 0
    extra = rng.random((n + 1, n + 1)) < p
    if not cycles:
        extra &= np.tril(np.ones_like(extra), -1).astype(bool)
    extra[0] = False
    np.fill_diagonal(extra, False)
    A[extra & (A == 0)] = rng.uniform(0.5, 2.0, int((extra & (A == 0)).sum()))
    return A


def _dense_H(A: np.ndarray) -> np.ndarray:
    Ad = A[1:, 1:]
    return np.diag(Ad.sum(axis=1)) - Ad + np.diag(A[1:, 0])


@pytest.mark.parametrize("seed", range(8))
def test_edges_answer_as_the_dense_matrix(seed: int) -> None:
    n = int(np.random.default_rng(seed).integers(2, 40))
    A = _random(n, 0.15, seed, cycles=seed % 2 == 0)
    g = Graph(A)
    dst, src = np.nonzero(A)
    assert g.edges == [(int(j), int(i), float(A[i, j])) for i, j in zip(dst, src)]
    for other in (
        Graph(scipy.sparse.csr_array(A)),
        Graph.from_edges(n, g.edges[::-1]),
        Graph.from_arrays(n, src[::-1], dst[::-1], A[dst, src][::-1]),
    ):
        assert other.edges == g.edges
    np.testing.assert_array_equal(g.adjacency, A)
    np.testing.assert_array_equal(g.leader_weights, A[1:, 0])
    np.testing.assert_allclose(g.in_degree, A[1:].sum(axis=1), rtol=1e-15)
    np.testing.assert_allclose(g.H.toarray(), _dense_H(A), rtol=1e-15)
    want = float(np.linalg.eigvals(_dense_H(A)).real.min())
    assert g.min_re_eig_H == pytest.approx(want, rel=1e-9, abs=1e-12)
    assert g.spectrum_note() is None
    nilpotent = np.allclose(np.linalg.matrix_power((A[1:, 1:] > 0).astype(float), n), 0)
    assert g.acyclic == nilpotent
    ptr, idx, w = g.in_neighbour_csr
    for i in range(n):
        assert list(idx[ptr[i] : ptr[i + 1]] + 1) == list(np.flatnonzero(A[i + 1, 1:]) + 1)
        assert g.in_neighbours(i + 1) == list(idx[ptr[i] : ptr[i + 1]] + 1)
        np.testing.assert_array_equal(w[ptr[i] : ptr[i + 1]], A[i + 1, 1:][A[i + 1, 1:] > 0])
    back = pickle.loads(pickle.dumps(g))
    assert back.edges == g.edges and back.n_drones == n
    perm = np.random.default_rng(seed).permutation(n)
    r = g.relabel(perm)
    order = np.concatenate([[0], perm + 1])
    np.testing.assert_array_equal(r.adjacency, A[np.ix_(order, order)])
    assert r.min_re_eig_H == pytest.approx(g.min_re_eig_H, rel=1e-9, abs=1e-12)


def test_bad_edges_are_named_by_their_position() -> None:
    for src, dst, w, at, why in (
        ([0, 1, 1], [1, 2, 2], 1.0, 2, "duplicate edge 1 -> 2"),
        ([0, 2], [1, 2], 1.0, 1, "self-loop"),
        ([0, 1], [1, 0], 1.0, 1, "into the leader"),
        ([0, 1], [1, 2], [1.0, -1.0], 1, "must be > 0"),
        ([0, 1], [1, 7], 1.0, 1, "out of range"),
        ([0, 1], [1, 2], [1.0, np.nan], 1, "finite"),
    ):
        with pytest.raises(ScenarioError, match=why) as info:
            Graph.from_arrays(2, src, dst, w)
        assert info.value.field == f"graph.edges[{at}]"
    with pytest.raises(ScenarioError, match="Assumption 1"):
        Graph.from_arrays(3, [0, 1], [1, 2])
    g = Graph.from_arrays(3, [0, 1], [1, 2], require_reachable=False)
    assert g.unreachable == [3]


def test_a_large_graph_stays_sparse_and_its_spectrum_exact() -> None:
    """100,000 drones: each hears the leader or up to 3 earlier drones (a DAG), plus
    bidirectional pairs (small cycles). Nothing dense is formed; the spectrum is exact,
    from the strongly connected components (singletons: the in-degree; pairs: 2x2)."""
    n = 100_000
    rng = np.random.default_rng(1)
    dst = np.repeat(np.arange(2, n + 1), 3)
    src = np.maximum(1, (dst - 1 - rng.integers(0, 50, dst.size)))
    keep = src < dst
    src, dst = src[keep], dst[keep]
    key = np.unique(src * (n + 1) + dst)
    src, dst = key // (n + 1), key % (n + 1)
    back = (dst % 1000 == 0) & (dst - src == 1)  # close a few 2-cycles
    src, dst = np.concatenate([[0], src, dst[back]]), np.concatenate([[1], dst, src[back]])
    g = Graph.from_arrays(n, src, dst, 1.0)
    assert g.n_edges == src.size and "adjacency" not in g.__dict__
    lam = g.min_re_eig_H
    assert g.spectrum_note() is None
    assert "adjacency" not in g.__dict__
    assert not g.acyclic and g.unreachable == []
    # the pairs' 2x2 blocks [[d_a, -1], [-1, d_b]] reach below the in-degrees
    assert lam < float(g.in_degree.min()) + 1e-12
    assert lam > 0


def test_a_giant_cycle_is_estimated_and_said_to_be() -> None:
    """A bidirectional ring of DENSE_SPECTRUM_MAX + 1 drones, one hearing the leader: H is
    symmetric positive definite; ARPACK's estimate matches the dense eigenvalue."""
    n = DENSE_SPECTRUM_MAX + 1
    i = np.arange(1, n + 1)
    src = np.concatenate([[0], i, np.roll(i, 1)])
    dst = np.concatenate([[1], np.roll(i, 1), i])
    g = Graph.from_arrays(n, src, dst, 1.0)
    want = float(np.linalg.eigvalsh(g.H.toarray()).min())
    assert g.min_re_eig_H == pytest.approx(want, rel=1e-6)
    note = g.spectrum_note()
    assert note is not None and "sparse iterations" in note and str(n) in note


def test_a_giant_directed_cycle_by_its_perron_root_matches_the_dense_spectrum() -> None:
    """A one-way ring (non-normal H, complex eigenvalues on a circle) with random weights
    and two drones hearing the leader: the M-matrix's eigenvalue of smallest real part is
    real, and the Perron root of s I - H gives it as the dense solver does."""
    n = DENSE_SPECTRUM_MAX + 50
    rng = np.random.default_rng(4)
    i = np.arange(1, n + 1)
    src = np.concatenate([[0, 0], np.roll(i, 1)])
    dst = np.concatenate([[1, n // 2], i])
    g = Graph.from_arrays(n, src, dst, np.concatenate([[1.0, 0.5], rng.uniform(0.5, 2, n)]))
    eig = np.linalg.eigvals(g.H.toarray())
    want = float(eig.real.min())
    assert abs(eig[np.argmin(eig.real)].imag) < 1e-8  # real, as Perron-Frobenius says
    # a certified lower bound, within the bounds' accepted gap of the eigenvalue
    got = g.min_re_eig_H
    assert want * (1 - _BOUND_GAP) <= got <= want * (1 + 1e-9)
    assert g.spectrum_note() is not None


def test_slow_products_hand_over_to_shift_invert(monkeypatch) -> None:
    """A grid of drones hearing their 4 nearest (a Perron gap that shrinks with N, slow
    for products alone): past the restarts allowed, shift-invert about 0 gives the dense
    solver's eigenvalue, as a certified lower bound."""
    from formflight.core import spectrum
    from formflight.scenario import generators as gen

    monkeypatch.setattr(spectrum, "_ARNOLDI_RESTARTS", 1)
    n = DENSE_SPECTRUM_MAX + 100
    side = 25
    xy = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
    points = np.column_stack([3.0 * xy, np.zeros(n)])
    edges = gen.knn(range(1, n + 1), points, 4) + gen.leader_edges([1, 2], 1.0)
    g = Graph.from_edges(n, edges)
    want = float(np.linalg.eigvals(g.H.toarray()).real.min())
    got = g.min_re_eig_H
    assert got <= want * (1 + 1e-9) and got == pytest.approx(want, rel=1e-6)


@settings(max_examples=10, deadline=None)
@given(
    kind=st.sampled_from(["grid", "random", "ring"]),
    extra=st.integers(1, 120),
    seed=st.integers(0, 2**16),
    steps=st.sampled_from([1, 30]),
)
def test_sparse_spectra_are_certified_lower_bounds_within_the_gap(kind, extra, seed, steps) -> None:  # type: ignore[no-untyped-def]
    """Every way of the sparse path (products alone, inverse iteration with the LU, and,
    with one step of it allowed, ARPACK on ``H^-1``) on giant components of random
    weights: a lower bound of the dense eigenvalue of smallest real part, within the
    accepted gap of it (Collatz-Wielandt: ``lo <= lambda <= hi``, ``hi - lo <= gap hi``)."""
    from formflight.core import spectrum
    from formflight.scenario import generators as gen

    n = DENSE_SPECTRUM_MAX + extra
    rng = np.random.default_rng(seed)
    if kind == "grid":  # slow for products alone
        side = int(np.ceil(n**0.5))
        xy = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
        edges = gen.knn(range(1, n + 1), np.column_stack([3.0 * xy, np.zeros(n)]), 4)
        src, dst = np.array([e[0] for e in edges]), np.array([e[1] for e in edges])
    elif kind == "random":  # a ring (one component) and three random in-neighbours each
        i = np.arange(1, n + 1)
        src = np.concatenate([np.roll(i, 1), rng.integers(1, n + 1, 3 * n)])
        dst = np.concatenate([i, np.repeat(i, 3)])
        key = np.unique(src * (n + 1) + dst)
        src, dst = key // (n + 1), key % (n + 1)
        keep = src != dst
        src, dst = src[keep], dst[keep]
    else:  # a one-way ring: non-normal, its eigenvalues on a circle
        i = np.arange(1, n + 1)
        src, dst = np.roll(i, 1), i
    lead = rng.choice(np.arange(1, n + 1), 2, replace=False)
    src, dst = np.concatenate([[0, 0], src]), np.concatenate([lead, dst])
    g = Graph.from_arrays(n, src, dst, rng.uniform(0.5, 2.0, src.size))
    want = float(np.linalg.eigvals(g.H.toarray()).real.min())
    with pytest.MonkeyPatch.context() as m:
        m.setattr(spectrum, "_INVERSE_STEPS", steps)
        got = g.min_re_eig_H
    assert want * (1 - _BOUND_GAP) - 1e-12 * want <= got <= want * (1 + 1e-9)
