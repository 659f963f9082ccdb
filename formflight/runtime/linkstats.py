"""Per-link message statistics of a distributed run, and the communication budget per drone.

A *link* is one sender and one receiver of one kind of message: a graph edge ``j -> i``
(drone messages, ``phi + 3`` numbers), ``leader -> i``, and the on-board channels
``plant -> i`` (measured state) and ``i -> plant`` (control), which on a real drone would be
wires, not radio. For each link:

* ``sent``: messages the sender published; ``received``: those the receiver accepted;
* ``lost``: sent while the receiver was running (sequence numbers inside one of its
  lifetimes) and never accepted;
* ``rejected``: messages the receiver refused that claimed this sender;
* latency percentiles of arrival minus the sender's stamp (same machine clock);
* ``deadline misses``: ticks at which the message due (the one for ``t_k``) had been sent
  but had not arrived when the receiver needed it, so an older one was used;
* ``stale ticks``: receiver ticks with the sender flagged stale.

A count the logs cannot give is ``None`` (``-`` in the tables, empty in ``links.csv``),
never 0: what a sender sent when its logs never reached the recorder (a launcher lost
across machines), what a receiver accepted, lost, missed or found stale when its logs are
missing.

:func:`degraded` turns the counts into events: a link whose transport lost more than
:data:`LOSS_EVENT` of what it carried, or whose receiver used an older message than due at
more than :data:`MISS_EVENT` of its ticks, is named (a flooded or overloaded transport);
past :data:`LOSS_FAULT` lost the run fails.

With a ``[network]`` table, ``lost`` is what the transport lost (the model's losses are
``model_lost``), a deadline miss is a tick at which the receiver used an older message
than the model delivered by then (it had not really arrived), and the graph and leader
links have the model's columns (:func:`format_network`).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable
from dataclasses import asdict, astuple, dataclass

import numpy as np

from .. import tables
from .messages import Kind, full_information_count, payload_count, wire_size


@dataclass
class LinkStats:
    link: str
    kind: str
    numbers: int  # float64 values per message
    bytes: int  # bytes per message on the wire
    sent: int | None  # None: the sender's logs are missing
    received: int | None  # None (and lost, misses, stale): the receiver's logs are missing
    lost: int | None
    rejected: int
    lat_p50_ms: float
    lat_p90_ms: float
    lat_p99_ms: float
    lat_max_ms: float
    deadline_misses: int | None
    stale_ticks: int | None
    # the [network] model (graph and leader links of a run with a [network] table; empty
    # otherwise): messages sent on the link while it was active, lost by the model, delayed
    # by it, delivered (due by the last tick), late (delivered, never used: a newer one was
    # held), and the age of the data used at each tick the link was active and heard
    net_sent: int | None = None
    model_lost: int | None = None
    delayed: int | None = None
    delivered: int | None = None
    late: int | None = None
    age_mean_ms: float | None = None
    age_max_ms: float | None = None
    first_lost: int | None = None  # sequence number (tick) of the first message lost


def link_stats(
    link: str,
    kind: Kind,
    phi: int,
    sent: np.ndarray,
    received_seq: np.ndarray,
    latency: np.ndarray,
    windows: Iterable[tuple[int, int]],
    rejected: int = 0,
    deadline_misses: int = 0,
    stale_ticks: int = 0,
    sent_known: bool = True,
) -> LinkStats:
    """Statistics of one link from the sequence numbers sent and received.

    ``windows``: the receiver's lifetimes as inclusive ranges of sequence numbers (none:
    its logs are missing); ``sent_known``: whether the sender's logs say what it sent.
    """
    spans = list(windows)
    sent = np.unique(np.asarray(sent, dtype=np.int64))
    got = np.unique(np.asarray(received_seq, dtype=np.int64))
    inside = np.zeros(sent.shape, dtype=bool)
    for lo, hi in spans:
        inside |= (sent >= lo) & (sent <= hi)
    missing = sent[inside & ~np.isin(sent, got)]
    lat = np.asarray(latency, dtype=float) * 1e3
    if lat.size:
        p50, p90, p99 = (float(x) for x in np.percentile(lat, [50, 90, 99]))
        lmax = float(lat.max())
    else:
        p50 = p90 = p99 = lmax = float("nan")
    n = payload_count(kind, phi)
    heard = bool(spans)
    return LinkStats(
        link,
        kind.name.lower(),
        n,
        wire_size(n),
        int(sent.size) if sent_known else None,
        int(got.size) if heard else None,
        int(missing.size) if heard and sent_known else None,
        int(rejected),
        p50,
        p90,
        p99,
        lmax,
        int(deadline_misses) if heard and sent_known else None,
        int(stale_ticks) if heard else None,
        first_lost=int(missing[0]) if missing.size and heard and sent_known else None,
    )


#: Share of a link's messages its transport may lose before the link is named (an event).
LOSS_EVENT = 0.01
#: Share of a receiver's ticks that may use an older message than due before the link is
#: named (an event: late messages, a loaded machine or a flooded transport).
MISS_EVENT = 0.10
#: Share of a link's messages lost by its transport past which the run fails.
LOSS_FAULT = 0.10


def link_ends(link: str) -> tuple[str, str]:
    """The node names at the two ends of a link label (``"3->plant"``: drone-3, plant)."""
    ends = link.split("->")
    a, b = (e if e in ("leader", "plant") else f"drone-{e}" for e in ends)
    return a, b


def degraded(
    rows: list[LinkStats], ticks: int, dt: float, faulty: frozenset[str] | set[str] = frozenset()
) -> list[tuple[float, str, bool]]:
    """``(flight time s, what, fault)`` for each link past :data:`LOSS_EVENT` lost or
    :data:`MISS_EVENT` missed (``ticks`` per receiver, ``dt`` s a tick); a fault past
    :data:`LOSS_FAULT`. The time is that of the first lost message, or the end. Links of
    the ``faulty`` nodes (already named: stalled, stopped, killed) are left out: what they
    lost is explained."""
    out: list[tuple[float, str, bool]] = []
    for r in rows:
        if r.sent is None or r.lost is None or r.deadline_misses is None or not r.sent:
            continue
        if faulty.intersection(link_ends(r.link)):
            continue
        loss, miss = r.lost / r.sent, r.deadline_misses / max(ticks, 1)
        if loss <= LOSS_EVENT and miss <= MISS_EVENT:
            continue
        t = (r.first_lost if r.first_lost is not None else ticks - 1) * dt
        what = (
            f"link {r.link} ({r.kind}) degraded: its transport lost {r.lost} of {r.sent} "
            f"messages ({loss:.1%}) and {r.deadline_misses} ticks ({miss:.1%}) used an older "
            "message than due (a flooded transport or an overloaded machine)"
        )
        out.append((t, what, loss > LOSS_FAULT))
    return out


def deadline_misses(ticks: np.ndarray, used: np.ndarray, sent: np.ndarray) -> int:
    """Ticks ``k`` where the message for ``t_k`` had been sent but an older one was used."""
    ticks = np.asarray(ticks, dtype=np.int64)
    due_sent = np.isin(ticks, np.asarray(sent, dtype=np.int64))
    return int(np.count_nonzero(due_sent & (np.asarray(used) < ticks)))


def format_links(rows: list[LinkStats]) -> str:
    """The per-link statistics as a fixed-width table (latencies in ms)."""
    columns = [
        ("link", "<16"),
        ("kind", "<8"),
        ("nums", ">4d"),
        ("bytes", ">5d"),
        ("sent", ">6d"),
        ("recv", ">6d"),
        ("lost", ">5d"),
        ("rej", ">4d"),
        ("p50 ms", ">7.3f"),
        ("p90 ms", ">7.3f"),
        ("p99 ms", ">7.3f"),
        ("max ms", ">7.2f"),
        ("miss", ">5d"),
        ("stale", ">6d"),
    ]
    return tables.format_table(columns, [astuple(r)[: len(columns)] for r in rows])


def links_csv(rows: list[LinkStats]) -> str:
    buf = io.StringIO()
    if not rows:
        return ""
    w = csv.DictWriter(buf, fieldnames=list(asdict(rows[0])), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(asdict(r))
    return buf.getvalue()


@dataclass
class Budget:
    """Graph traffic one drone publishes, against a full-information adaptive observer."""

    drone: int
    out_degree: int
    msgs_per_s: float
    numbers: int
    bytes_per_s: float
    full_numbers: int
    full_bytes_per_s: float


def budgets(
    sent_counts: dict[int, int], out_degree: dict[int, int], phi: int, q: int, duration: float
) -> list[Budget]:
    """The :class:`Budget` of every drone from the graph messages it sent over ``duration`` s."""
    n, nf = payload_count(Kind.DRONE, phi), full_information_count(q)
    rows = []
    for i in sorted(sent_counts):
        rate = sent_counts[i] / duration if duration > 0 else float("nan")
        rows.append(
            Budget(i, out_degree[i], rate, n, rate * wire_size(n), nf, rate * wire_size(nf))
        )
    return rows


def format_budgets(rows: list[Budget]) -> str:
    """The communication budget per drone as a fixed-width table, with a note."""
    columns = [
        ("drone", ">5d"),
        ("out", ">3d"),
        ("msgs/s", ">7.1f"),
        ("numbers/msg", ">11d"),
        ("bytes/s", ">9.0f"),
        ("full-info numbers/msg", ">21d"),
        ("full-info bytes/s", ">17.0f"),
    ]
    return (
        tables.format_table(columns, [astuple(b) for b in rows])
        + "\n(bytes/s per published stream; each out-neighbour link carries it once. The "
        "full-information observer shares estimates of S0, W0 and the leader state.)"
    )


def format_network(rows: list[LinkStats]) -> str:
    """The ``[network]`` model's per-link statistics (graph and leader links)."""
    columns = [
        ("link", "<16"),
        ("sent", ">6d"),
        ("model lost", ">10d"),
        ("transport lost", ">14d"),
        ("delayed", ">7d"),
        ("delivered", ">9d"),
        ("late", ">5d"),
        ("miss", ">5d"),
        ("age mean ms", ">11.2f"),
        ("age max ms", ">10.2f"),
    ]
    data = [
        (
            r.link,
            r.net_sent,
            r.model_lost,
            r.lost,
            r.delayed,
            r.delivered,
            r.late,
            r.deadline_misses,
            r.age_mean_ms,
            r.age_max_ms,
        )
        for r in rows
        if r.net_sent is not None
    ]
    return tables.format_table(columns, data)
