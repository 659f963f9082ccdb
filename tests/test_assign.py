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
from formflight.shows.capt import (
    CAPT_FACTOR,
    capt_condition,
    closest_approach,
    path_separation,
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


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(2, 90),
    st.sampled_from(["uniform", "ties", "flat", "shared starts"]),
    st.floats(-1e4, 1e4),
)
def test_sparse_equals_dense_on_random_clouds(seed: int, n: int, kind: str, shift: float) -> None:
    """Random clouds, with ties (integer coordinates), flat ones, drones sharing a start,
    far from the origin: the sparse sum is the dense one and its bound is below it."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 10, (n, 3))
    b = rng.uniform(0, 10, (n, 3))
    if kind == "ties":
        a, b = np.round(a), np.round(b) + np.arange(n)[:, None] * np.array([0, 0, 10.0])
    elif kind == "flat":
        a[:, 2] = 0.0
        b[:, 0] = 3.0
    elif kind == "shared starts":
        a[: n // 2] = a[0]
    b = b + shift
    dense = solve_assignment(a, b, solver="dense")
    sparse = solve_assignment(a, b, solver="sparse")
    tol = _cost_tol(n, dense.cost) + 8 * n * EPS * float(np.abs(b).max()) ** 2
    assert abs(sparse.cost - dense.cost) <= tol
    assert sparse.lower_bound <= dense.cost + tol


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


# --- CAPT -------------------------------------------------------------------------


def _separated(rng: np.random.Generator, n: int, spacing: float) -> np.ndarray:
    """n points (N, 3) m more than ``spacing`` apart: sites of a jittered cubic lattice
    of step h = 1.3 spacing, jitter below (h - spacing) / 2 a coordinate (two sites
    differ by h in some coordinate), in a random rotation and place."""
    h = 1.3 * spacing
    side = math.ceil((2 * n) ** (1 / 3)) + 1
    sites = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pick = sites[rng.choice(len(sites), n, replace=False)] * h
    jit = 0.49 * (h - spacing)
    pick = pick + rng.uniform(-jit, jit, pick.shape)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return pick @ q.T + rng.uniform(-20, 20, 3)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 60), st.floats(0.05, 2.0))
def test_capt_optimal_paths_keep_two_radii(seed: int, n: int, radius: float) -> None:
    """Turpin, Michael & Kumar's theorem on random well-separated instances."""
    rng = np.random.default_rng(seed)
    starts = _separated(rng, n, CAPT_FACTOR * radius)
    slots = _separated(rng, n, CAPT_FACTOR * radius)
    goals = slots[assign_slots(starts, slots)]
    cond = capt_condition(starts, goals, radius)
    assert cond.met, cond
    sep = path_separation(starts, goals, radius)
    assert sep.met and sep.min_separation > 2 * radius, sep


def test_capt_fails_for_crossing_paths() -> None:
    """Two drones swapping places head-on ('index') meet halfway; the optimal keeps them."""
    starts = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    slots = starts[::-1] + np.array([0, 0.0, 0.01])
    sep = path_separation(starts, slots[assign_slots(starts, slots, "index")], 1.0)
    assert not sep.met and sep.min_separation < 0.02 and sep.pair == (0, 1)
    assert abs(sep.s - 0.5) < 1e-9
    assert path_separation(starts, slots[assign_slots(starts, slots)], 1.0).met


def test_capt_condition_reports_worst_pairs() -> None:
    rng = np.random.default_rng(5)
    starts = rng.uniform(0, 50, (300, 3))
    goals = rng.uniform(0, 50, (300, 3))
    cond = capt_condition(starts, goals, 0.1)
    for pts, spacing, pair in (
        (starts, cond.start_spacing, cond.start_pair),
        (goals, cond.goal_spacing, cond.goal_pair),
    ):
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
        d[np.diag_indices(len(pts))] = np.inf
        assert spacing == pytest.approx(d.min(), rel=1e-12)
        assert np.linalg.norm(pts[pair[0]] - pts[pair[1]]) == pytest.approx(spacing, rel=1e-12)
    assert cond.met == (min(cond.start_spacing, cond.goal_spacing) > CAPT_FACTOR * 0.1)
    twin = capt_condition(np.r_[starts, starts[:1]], np.r_[goals, goals[:1] + 1], 0.1)
    assert twin.start_spacing == 0.0 and twin.start_pair == (0, 300) and not twin.met


@pytest.mark.parametrize("seed", range(5))
def test_closest_approach_matches_dense_sampling(seed: int) -> None:
    """The analytic closest approach of each pair against samples of s every 1/M: the
    samples are never closer, and at most |dd| / 2M farther (the nearest sample is
    within 1/2M of s*)."""
    rng = np.random.default_rng(seed)
    n, m = 12, 4000
    x = rng.uniform(-10, 10, (n, 3))
    d = rng.uniform(-20, 20, (n, 3))
    i, j = np.triu_indices(n, 1)
    dist, s = closest_approach(x, d, i, j)
    grid = np.linspace(0.0, 1.0, m + 1)
    p = x[None] + grid[:, None, None] * d[None]
    sampled = np.linalg.norm(p[:, j] - p[:, i], axis=-1).min(axis=0)
    step = np.linalg.norm(d[j] - d[i], axis=1) / (2 * m)
    scale = 1e-12 * (np.abs(x).max() + np.abs(d).max())
    assert np.all(sampled >= dist - scale)
    assert np.all(sampled <= dist + step + scale)
    assert np.all((s >= 0) & (s <= 1))
    sep = path_separation(x, x + d, 0.5)
    k = int(np.argmin(dist))
    assert sep.min_separation == pytest.approx(dist[k], rel=1e-12, abs=scale)


@pytest.mark.parametrize("seed", range(3))
def test_path_separation_equals_all_pairs(seed: int) -> None:
    """The sliced spatial index finds the pair every pair's closest approach finds."""
    rng = np.random.default_rng(seed)
    n = 1500
    x = rng.uniform(0, 60, (n, 3))
    g = rng.uniform(0, 60, (n, 3)) + np.array([0, 0, 30.0 * seed])
    i, j = np.triu_indices(n, 1)
    dist, s = closest_approach(x, g - x, i, j)
    k = int(np.argmin(dist))
    sep = path_separation(x, g, 0.01)
    assert sep.min_separation == pytest.approx(dist[k], rel=1e-12)
    assert sep.pair == (int(i[k]), int(j[k]))
    assert sep.s == pytest.approx(s[k], abs=1e-12)
    assert sep.pairs_checked < len(i)


def test_capt_bad_input() -> None:
    a = np.eye(3)
    with pytest.raises(ScenarioError) as info:
        path_separation(a, a, 0.0)
    assert info.value.field == "radius"
    with pytest.raises(ScenarioError) as info:
        capt_condition(a, a[:2], 1.0)
    assert info.value.field == "goals"
    one = path_separation(a[:1], a[:1], 1.0)
    assert one.met and one.min_separation == math.inf and one.pair == (-1, -1)
