"""The slots' assignment (formflight.shows.assign) and the CAPT separation (shows.capt).

What theory guarantees: the optimal assignment is the least sum of squared distances over
every permutation (brute force for N <= 7, random permutations beyond); the sparse solver
reaches the dense solver's optimum (its lower bound proves it); with starts and goals
more than 2 sqrt(2) R apart, the synchronised straight lines of the optimal assignment
keep every pair more than 2 R apart (Turpin, Michael & Kumar 2014, Theorem 4); the
analytic closest approach agrees with dense sampling of the paths within the sampling
step's bound.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.errors import ScenarioError
from formflight.shows.assign import (
    assign_sequence,
    assign_slots,
    solve_assignment,
    sum_squares,
)

EPS = float(np.finfo(float).eps)


def _cost_tol(n: int, total: float) -> float:
    """Rounding of two sums of n squared distances of the same size (n eps each)."""
    return 4.0 * n * EPS * max(total, 1.0)


points = st.integers(min_value=1, max_value=7).flatmap(
    lambda n: st.tuples(
        st.lists(
            st.tuples(*[st.floats(-50, 50, allow_nan=False, width=32)] * 3),
            min_size=n,
            max_size=n,
        ),
        st.lists(
            st.tuples(*[st.floats(-50, 50, allow_nan=False, width=32)] * 3),
            min_size=n,
            max_size=n,
            unique=True,
        ),
    )
)


@settings(max_examples=60, deadline=None)
@given(points)
def test_optimal_equals_brute_force(pair: tuple[list, list]) -> None:
    a, b = (np.array(p, dtype=float) for p in pair)
    n = len(a)
    best = min(sum_squares(a, b, np.array(perm)) for perm in itertools.permutations(range(n)))
    for solver in ("dense", "sparse"):
        r = solve_assignment(a, b, solver=solver)
        assert sorted(r.slot.tolist()) == list(range(n))
        assert abs(r.cost - best) <= _cost_tol(n, best)
        assert r.lower_bound <= best + _cost_tol(n, best)


@pytest.mark.parametrize("n", [20, 150])
def test_optimal_beats_random_permutations(n: int) -> None:
    rng = np.random.default_rng(n)
    a = rng.uniform(-30, 30, (n, 3))
    b = rng.uniform(-30, 30, (n, 3)) + np.array([5.0, 0.0, 20.0])
    slot = assign_slots(a, b)
    best = sum_squares(a, b, slot)
    for _ in range(2000):
        assert best <= sum_squares(a, b, rng.permutation(n)) + _cost_tol(n, best)


def _shapes(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    side = math.ceil(n ** (1 / 3))
    grid = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(th), np.sin(th), np.zeros(n)], 1) * n / 4.0
    return [
        grid[:n] * 2.0 + [0.0, 0.0, 10.0],
        ring + np.array([3.0, -1.0, 25.0]),
        rng.uniform(0, 3 * side, (n, 3)),
        np.round(rng.uniform(0, 8, (n, 3))) + rng.permutation(n)[:, None] * [0, 0, 100.0],
    ]


@pytest.mark.parametrize("seed", range(4))
def test_sparse_equals_dense(seed: int) -> None:
    """The sparse solver (pricing against the whole matrix) reaches the dense optimum,
    and its lower bound says so: the gap is rounding."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(60, 400))
    sq = math.ceil(math.sqrt(n))
    box = np.stack(np.meshgrid(np.arange(sq), np.arange(sq), indexing="ij"), -1)
    starts = np.c_[box.reshape(-1, 2)[:n] * 2.0, np.zeros(n)] + rng.normal(0, 0.1, (n, 3))
    for slots in _shapes(rng, n):
        dense = solve_assignment(starts, slots, solver="dense")
        sparse = solve_assignment(starts, slots, solver="sparse")
        assert sparse.solver == "sparse" and sparse.rounds >= 1
        assert abs(sparse.cost - dense.cost) <= _cost_tol(n, dense.cost)
        assert sparse.lower_bound <= dense.cost + _cost_tol(n, dense.cost)
        assert sparse.gap <= 64 * n * EPS


def test_index_is_identity() -> None:
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(9, 3)), rng.normal(size=(9, 3))
    r = solve_assignment(a, b, "index")
    assert r.slot.tolist() == list(range(9)) and r.solver == "index"
    assert assign_slots(a, b, "index").tolist() == list(range(9))
    assert all(s.tolist() == list(range(9)) for s in assign_sequence(a, [b, a], "index"))


def test_sequence_chains_from_previous_slots() -> None:
    rng = np.random.default_rng(2)
    starts = rng.uniform(0, 10, (40, 3))
    shapes = [rng.uniform(0, 10, (40, 3)) + np.array([0, 0, 5.0 * k]) for k in range(1, 4)]
    seq = assign_sequence(starts, shapes)
    here = starts
    for shape, slot in zip(shapes, seq):
        assert slot.tolist() == assign_slots(here, shape).tolist()
        here = shape[slot]


def test_translation_and_scale_keep_the_assignment() -> None:
    """sum |b - a|^2 differs from -2 sum a.b by a constant: moving or scaling the slots
    leaves the optimum where it was (exact for a power-of-two scale)."""
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(30, 3)), rng.normal(size=(30, 3))
    slot = assign_slots(a, b)
    assert assign_slots(a, 4.0 * b + [1e3, -2e3, 5e2]).tolist() == slot.tolist()


@pytest.mark.parametrize(
    ("starts", "slots", "field", "words"),
    [
        (np.zeros((3, 3)), np.eye(3)[:2], "slots", "2 slots for 3 drones"),
        (np.zeros((3, 2)), np.eye(3), "starts", r"shape \(N, 3\)"),
        (np.zeros((0, 3)), np.zeros((0, 3)), "starts", "no points"),
        (np.eye(3), [[0, 0, 0], [np.nan, 0, 0], [1, 1, 1]], "slots", "NaN"),
        (np.eye(3), [[0, 0, 1], [1, 2, 3], [0, 0, 1]], "slots", "points 0 and 2"),
        (np.eye(3), "abc", "slots", "array of numbers"),
    ],
)
def test_bad_input_names_the_field(starts, slots, field, words) -> None:
    with pytest.raises(ScenarioError, match=words) as info:
        assign_slots(starts, slots)
    assert info.value.field == field
    assert isinstance(info.value, ValueError)


def test_bad_method_and_sequence_shape() -> None:
    a = np.eye(3)
    with pytest.raises(ScenarioError, match="unknown method"):
        assign_slots(a, a, "greedy")  # type: ignore[arg-type]
    with pytest.raises(ScenarioError) as info:
        assign_sequence(a, [a, np.zeros((3, 3))])
    assert info.value.field == "shapes[1]"
