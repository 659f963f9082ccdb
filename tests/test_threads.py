"""The sampled engine's per-drone work over threads (:mod:`formflight.engines.threads`):
the same numbers as one thread, bit for bit, with perfect and with lossy links."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from formflight.engines import simulate
from formflight.engines.sampled import SampledSwarm
from formflight.engines.threads import (
    PARALLEL_MIN_DRONES,
    THREADS_ENV,
    compute_threads,
    ranges,
    split,
    thread_count,
)
from formflight.scenario import parse_document, read_document

ROOT = Path(__file__).resolve().parents[1]


def test_ranges_cut_the_drones_into_disjoint_parts() -> None:
    assert ranges(PARALLEL_MIN_DRONES - 1, 4) == [(0, PARALLEL_MIN_DRONES - 1)]
    for n, t in ((512, 2), (1001, 3), (10_000, 16), (600, 1)):
        parts = ranges(n, t)
        assert len(parts) == t
        assert parts[0][0] == 0 and parts[-1][1] == n
        assert all(a[1] == b[0] for a, b in zip(parts, parts[1:]))
        sizes = [hi - lo for lo, hi in parts]
        assert max(sizes) - min(sizes) <= 1


def test_split_gives_each_thread_as_much_work() -> None:
    few = PARALLEL_MIN_DRONES // 8 - 1
    assert split(few, 4) == [(0, few)] and split(0, 2) == [(0, 0)]
    for count, t in ((64, 2), (1001, 3), (5000, 16)):
        parts = split(count, t)
        assert len(parts) == t and parts[0][0] == 0 and parts[-1][1] == count
        assert all(a[1] == b[0] for a, b in zip(parts, parts[1:]))
        sizes = [hi - lo for lo, hi in parts]
        assert max(sizes) - min(sizes) <= 1


def test_thread_count_follows_the_block_then_the_environment(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv(THREADS_ENV, "3")
    assert thread_count() == 3
    with compute_threads(1):
        assert thread_count() == 1
    assert thread_count() == 3
    monkeypatch.setenv(THREADS_ENV, "many")
    with pytest.raises(ValueError, match=THREADS_ENV):
        thread_count()
    with pytest.raises(ValueError, match=">= 1"), compute_threads(0):
        pass


def _swarm(n: int, network: bool) -> object:
    doc = read_document(ROOT / "examples" / "grid-50.toml")
    doc["drones"]["count"] = n
    doc["formation"]["columns"] = 25
    doc["drones"]["p_init"]["columns"] = 25
    doc["simulation"].update(mode="sampled", rate_hz=50.0, duration=2.0, sample_interval=0.1)
    if network:
        doc["network"] = {"loss": 0.2, "seed": 3, "delay": {"base": 0.02, "jitter": 0.02}}
    return parse_document(doc).scenario()


@pytest.mark.parametrize("network", [False, True])
def test_two_threads_give_the_numbers_of_one(network: bool) -> None:
    sc = _swarm(PARALLEL_MIN_DRONES + 88, network)
    with compute_threads(1):
        one = simulate(sc)
    with compute_threads(2):
        two = simulate(sc)
    for name in ("p", "v", "e", "u", "alpha", "p_hat"):
        np.testing.assert_array_equal(one[name].values, two[name].values, err_msg=name)
    assert one.attrs["gain_refreshes"] == two.attrs["gain_refreshes"]
    with compute_threads(2):  # the run above was indeed cut in two
        assert len(SampledSwarm(sc)._ticks.parts) == 2  # type: ignore[attr-defined]
    moved = np.abs(one["p"].values[-1] - one["p"].values[0]).min()
    assert np.isfinite(one["p"].values).all() and moved > 0  # every drone flew
