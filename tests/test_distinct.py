"""``gains.parts.distinct``: the drones alike of a batch, by a hash of their rows checked
exactly, against ``np.unique(axis=0)``'s grouping (the reference it replaced)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from formflight.gains.parts import distinct

# few values, so that rows repeat; -0.0 beside 0.0, NaN and infinities among them
VALUES = st.sampled_from([0.0, -0.0, 1.0, -2.0, 0.5, 1e-300, np.inf, -np.inf, np.nan, 3.0])


def _classes(which: np.ndarray) -> set[frozenset[int]]:
    """The partition of the rows that ``which`` (M,) says."""
    return {frozenset(np.flatnonzero(which == k).tolist()) for k in np.unique(which)}


@settings(max_examples=60, deadline=None)
@given(arrays(float, st.tuples(st.integers(0, 40), st.integers(0, 5)), elements=VALUES))
def test_distinct_groups_rows_as_np_unique_does(keys: np.ndarray) -> None:
    first, which = distinct(keys)
    assert which.shape == (keys.shape[0],)
    if keys.shape[0] == 0:
        assert first.size == 0
        return
    # the representatives: each row's first occurrence, in order; every row equal to its own
    assert np.all(np.diff(first) > 0)
    assert np.array_equal(which[first], np.arange(first.size))
    for k, i in enumerate(first):
        assert i == np.flatnonzero(which == k)[0]
    rows = keys.reshape(keys.shape[0], -1)
    same = (rows == rows[first[which]]) | (np.isnan(rows) & np.isnan(rows[first[which]]))
    assert same.all()
    if not np.isnan(keys).any():  # np.unique keeps each row holding a NaN apart
        _, ref = np.unique(rows, axis=0, return_inverse=True)
        assert _classes(which) == _classes(ref.reshape(-1))


def test_a_collision_of_the_hash_falls_back_to_the_exact_grouping() -> None:
    # two rows whose weighted sums of 64-bit words agree modulo 2**64: words (a, b) and
    # (a + w2, b - w1) with w1, w2 the two columns' odd multipliers
    golden = np.uint64(0x9E3779B97F4A7C15)
    a = np.array([1.0, 2.0]).view(np.uint64)
    b = a.copy()
    with np.errstate(over="ignore"):
        w1, w2 = golden | np.uint64(1), (np.uint64(2) * golden) | np.uint64(1)
        b[0] = a[0] + w2
        b[1] = a[1] - w1
        assert (a * np.stack([w1, w2])).sum(dtype=np.uint64) == (b * np.stack([w1, w2])).sum(
            dtype=np.uint64
        )
    rows = np.stack([a, b]).view(float)
    assert np.isfinite(rows).all()
    first, which = distinct(rows)
    assert first.tolist() == [0, 1] and which.tolist() == [0, 1]
