"""The sampled engine's per-drone work over threads (:mod:`formflight.engines.threads`):
the same numbers as one thread, bit for bit, with perfect and with lossy links."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from formflight.engines import simulate, threads
from formflight.engines.sampled import SampledSwarm
from formflight.engines.threads import (
    CHUNK_DRONES,
    CHUNK_REFRESHES,
    CHUNKS_PER_THREAD,
    PARALLEL_MIN_DRONES,
    THREADS_ENV,
    compute_threads,
    over_ranges,
    over_tasks,
    ranges,
    split,
    thread_count,
)
from formflight.scenario import parse_document, read_document

ROOT = Path(__file__).resolve().parents[1]


def _assert_cut(parts: list[tuple[int, int]], n: int, count: int) -> None:
    assert len(parts) == count
    assert parts[0][0] == 0 and parts[-1][1] == n
    assert all(a[1] == b[0] for a, b in zip(parts, parts[1:]))
    sizes = [hi - lo for lo, hi in parts]
    assert max(sizes) - min(sizes) <= 1


def test_ranges_cut_the_drones_into_disjoint_parts() -> None:
    assert ranges(PARALLEL_MIN_DRONES - 1, 4) == [(0, PARALLEL_MIN_DRONES - 1)]
    assert ranges(10_000, 1) == [(0, 10_000)]
    for n, t in ((512, 2), (1001, 3), (10_000, 16), (600, 1)):
        _assert_cut(ranges(n, t), n, t)  # one range per thread
    # large swarms: several per thread, each of at least CHUNK_DRONES drones
    _assert_cut(ranges(4 * CHUNK_DRONES, 2), 4 * CHUNK_DRONES, 4)
    _assert_cut(ranges(100_000, 2), 100_000, 2 * CHUNKS_PER_THREAD)


def test_split_gives_each_thread_as_much_work() -> None:
    few = PARALLEL_MIN_DRONES // 8 - 1
    assert split(few, 4) == [(0, few)] and split(0, 2) == [(0, 0)]
    for count, t in ((64, 2), (1001, 16), (5000, 100)):
        _assert_cut(split(count, t), count, t)
    _assert_cut(split(6 * CHUNK_REFRESHES, 2), 6 * CHUNK_REFRESHES, 6)
    _assert_cut(split(5000, 2), 5000, 2 * CHUNKS_PER_THREAD)


def test_over_ranges_does_every_range_once_and_keeps_their_order() -> None:
    parts = [(k, k + 1) for k in range(40)]
    seen: list[int] = []

    def work(lo: int, hi: int) -> int:
        seen.append(lo)  # (list.append is atomic under the GIL)
        return 10 * lo

    assert over_ranges(work, parts, 3) == [10 * k for k in range(40)]
    assert sorted(seen) == list(range(40))
    assert over_ranges(work, parts[:1], 3) == [0]

    def fail(lo: int, hi: int) -> int:
        seen.append(lo)
        if lo == 7:
            raise ValueError("range 7")
        return lo

    seen.clear()
    with pytest.raises(ValueError, match="range 7"):
        over_ranges(fail, parts, 2)
    assert sorted(seen) == list(range(40))  # the other ranges were still done


def test_over_tasks_runs_different_works_in_one_phase_in_order() -> None:
    """Refresh-like tasks then consensus-like ones (the sampled tick's merged phase)."""
    seen: list[tuple[str, int]] = []

    def big(lo: int, hi: int) -> int:
        seen.append(("big", lo))
        return hi - lo

    def small(lo: int, hi: int) -> None:
        seen.append(("small", lo))

    tasks = [(big, 0, 5), (big, 5, 7)] + [(small, k, k + 1) for k in range(6)]
    assert over_tasks(tasks, 2) == [5, 2] + [None] * 6
    assert sorted(seen) == sorted([("big", 0), ("big", 5)] + [("small", k) for k in range(6)])
    assert over_tasks(tasks[:1], 2) == [5]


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
        g = parse_document(doc).graph  # a drone's link and a leader's link silent a while
        j, i = next((int(a), int(b)) for a, b in zip(g.src, g.dst) if a)
        lead = next(int(b) for a, b in zip(g.src, g.dst) if not a)
        doc["network"]["dropouts"] = [
            {"node": j, "to": i, "start": 0.3, "end": 1.2},
            {"node": 0, "to": lead, "start": 0.5, "end": 1.5},
        ]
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


@pytest.mark.parametrize("network", [False, True])
def test_ranges_taken_as_threads_finish_give_the_numbers_of_one(
    network: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Several ranges per thread (as for large swarms, here with small chunks), taken in
    whatever order three threads finish them."""
    monkeypatch.setattr(threads, "CHUNK_DRONES", 32)
    monkeypatch.setattr(threads, "CHUNK_REFRESHES", 4)
    sc = _swarm(PARALLEL_MIN_DRONES + 88, network)
    with compute_threads(1):
        one = simulate(sc)
    with compute_threads(3):
        three = simulate(sc)
        assert len(SampledSwarm(sc)._ticks.parts) == 3 * CHUNKS_PER_THREAD  # type: ignore[attr-defined]
    for name in ("p", "v", "e", "u", "alpha", "p_hat"):
        np.testing.assert_array_equal(one[name].values, three[name].values, err_msg=name)
    assert one.attrs["gain_refreshes"] == three.attrs["gain_refreshes"]
