"""Per-link statistics: counts from sequence numbers, unknown where the logs are missing,
and degraded links named (a flooded transport) with the time of the first loss."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.runtime.linkstats import (
    LOSS_EVENT,
    LOSS_FAULT,
    MISS_EVENT,
    degraded,
    format_links,
    link_stats,
    links_csv,
)
from formflight.runtime.messages import Kind


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 400),
    lost=st.sets(st.integers(0, 399), max_size=80),
    window=st.tuples(st.integers(0, 399), st.integers(0, 399)),
)
def test_lost_are_the_messages_sent_inside_a_lifetime_never_received(
    n: int, lost: set[int], window: tuple[int, int]
) -> None:
    lo, hi = min(window), max(window)
    sent = np.arange(n)
    got = np.array([k for k in range(n) if k not in lost], dtype=np.int64)
    row = link_stats("1->2", Kind.DRONE, 2, sent, got, np.zeros(got.size), [(lo, hi)])
    want = sorted(k for k in lost if k < n and lo <= k <= hi)
    assert row.sent == n and row.received == got.size and row.lost == len(want)
    assert row.first_lost == (want[0] if want else None)


def test_missing_logs_are_unknown_not_zero() -> None:
    sent = np.arange(100)
    no_receiver = link_stats("plant->3", Kind.STATE, 2, sent, np.zeros(0), np.zeros(0), [])
    assert no_receiver.sent == 100
    assert (no_receiver.received, no_receiver.lost, no_receiver.deadline_misses) == (None,) * 3
    assert no_receiver.stale_ticks is None
    no_sender = link_stats(
        "3->plant", Kind.CONTROL, 2, np.zeros(0), np.zeros(0), np.zeros(0), [(0, 99)],
        sent_known=False,
    )  # fmt: skip
    assert no_sender.sent is None and no_sender.lost is None and no_sender.received == 0
    table = format_links([no_receiver, no_sender])
    assert " - " in table and "None" not in table
    csv = links_csv([no_receiver])
    assert ",," in csv  # an empty cell, not 0
    assert degraded([no_receiver, no_sender], 100, 0.01) == []


def _row(sent: int, lost_from: int, lost: int, misses: int) -> object:
    got = np.array([k for k in range(sent) if not lost_from <= k < lost_from + lost])
    return link_stats(
        "5->plant", Kind.CONTROL, 2, np.arange(sent), got, np.zeros(got.size), [(0, sent - 1)],
        deadline_misses=misses,
    )  # fmt: skip


def test_degraded_links_are_named_with_the_time_of_their_first_loss() -> None:
    dt, ticks = 0.05, 300
    clean = _row(ticks, 0, 0, 0)
    assert degraded([clean], ticks, dt) == []
    few = _row(ticks, 100, int(ticks * LOSS_EVENT), int(ticks * MISS_EVENT))
    assert degraded([few], ticks, dt) == []  # at the bounds: not named
    flooded = _row(ticks, 120, 60, 70)  # 20 % lost from tick 120 on: the flood case
    [(t, what, fault)] = degraded([flooded], ticks, dt)
    assert t == 120 * dt and fault and "5->plant" in what and "20.0%" in what
    late = _row(ticks, 0, 0, 40)  # nothing lost, 13 % of ticks late: named, not a fault
    [(t, what, fault)] = degraded([late], ticks, dt)
    assert not fault and t == (ticks - 1) * dt and "13.3%" in what
    lossy = _row(ticks, 10, int(ticks * LOSS_FAULT) + 1, 0)
    assert degraded([lossy], ticks, dt)[0][2] is True
    # a node already named as faulty (stalled, killed) explains its links' losses
    assert degraded([flooded, lossy], ticks, dt, {"drone-5"}) == []
    assert len(degraded([flooded], ticks, dt, {"drone-4", "leader"})) == 1
