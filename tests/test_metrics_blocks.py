"""The summary's per-sample metrics block by block (``results.metrics.BLOCK``: small
temporaries for large swarms) and the paths figure's limits without the copies: the
numbers of the whole-array formulas, bit for bit, on random errors with zeros, NaN and
infinities among them."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.results import metrics, plotting


def _errors(t: int, n: int, seed: int, odd: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    e = rng.standard_normal((t, n, 3)) * 10.0 ** rng.integers(-3, 4, (t, n, 1))
    picks = rng.integers(0, e.size, odd)
    e.reshape(-1)[picks] = rng.choice([0.0, -0.0, np.nan, np.inf, -np.inf, 1e-310], odd)
    return e


def _swings(e: np.ndarray) -> np.ndarray:
    """The whole-array formula (the reference)."""
    flat = e.reshape(e.shape[0], -1)
    s = np.sign(flat)
    crossed = np.cumsum(np.abs(np.diff(s, axis=0)) > 1, axis=0) > 0
    after = np.where(crossed, np.abs(flat[1:]), 0.0)
    return np.asarray(after.max(axis=0, initial=0.0)).reshape(e.shape[1], e.shape[2])


@settings(max_examples=40, deadline=None)
@given(
    t=st.integers(1, 30),
    n=st.integers(1, 25),
    seed=st.integers(0, 2**16),
    odd=st.integers(0, 12),
    block=st.sampled_from([1, 7, 64, 1 << 16]),
)
def test_blocks_give_the_whole_array_numbers(t, n, seed, odd, block) -> None:  # type: ignore[no-untyped-def]
    e = _errors(t, n, seed, odd)
    ds = xr.Dataset({"e": (("time", "drone", "axis"), e)})
    with pytest.MonkeyPatch.context() as m:
        m.setattr(metrics, "BLOCK", block)
        norms = metrics.lengths(e)
        assert np.array_equal(norms, np.linalg.norm(e, axis=-1), equal_nan=True)
        en = metrics.error_norm(ds)
        assert np.array_equal(en, np.linalg.norm(e, axis=-1).max(axis=1), equal_nan=True)
        assert np.array_equal(metrics.swings(ds), _swings(e), equal_nan=True)


def _limits(p: np.ndarray, p0: np.ndarray) -> np.ndarray:
    """The paths figure's limits with every row checked (the reference)."""
    pts = np.concatenate([p.reshape(-1, 3), p0])
    pts = pts[np.isfinite(pts).all(axis=1)]
    lo, hi = (pts.min(axis=0), pts.max(axis=0)) if pts.size else (np.full(3, -1.0),) * 2
    hi = hi if pts.size else np.ones(3)
    pad = 0.04 * np.maximum(hi - lo, 1e-9) + 1e-9 * (hi == lo)
    return np.stack([lo - pad, hi + pad], axis=1)


@settings(max_examples=30, deadline=None)
@given(t=st.integers(1, 12), n=st.integers(1, 9), seed=st.integers(0, 2**16), odd=st.integers(0, 4))
def test_the_paths_limits_are_those_of_every_finite_row(t, n, seed, odd) -> None:  # type: ignore[no-untyped-def]
    p = _errors(t, n, seed, odd)
    p0 = _errors(t, 1, seed + 1, 0)[:, 0]
    ds = xr.Dataset({"p": (("time", "drone", "axis"), p), "p0": (("time", "axis"), p0)})
    assert np.array_equal(plotting._limits([ds]), _limits(p, p0))
