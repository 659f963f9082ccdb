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
    sent: int
    received: int
    lost: int
    rejected: int
    lat_p50_ms: float
    lat_p90_ms: float
    lat_p99_ms: float
    lat_max_ms: float
    deadline_misses: int
    stale_ticks: int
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
) -> LinkStats:
    """Statistics of one link from the sequence numbers sent and received.

    ``windows``: the receiver's lifetimes as inclusive ranges of sequence numbers.
    """
    sent = np.unique(np.asarray(sent, dtype=np.int64))
    got = np.unique(np.asarray(received_seq, dtype=np.int64))
    inside = np.zeros(sent.shape, dtype=bool)
    for lo, hi in windows:
        inside |= (sent >= lo) & (sent <= hi)
    lost = int(np.count_nonzero(inside & ~np.isin(sent, got)))
    lat = np.asarray(latency, dtype=float) * 1e3
    if lat.size:
        p50, p90, p99 = (float(x) for x in np.percentile(lat, [50, 90, 99]))
        lmax = float(lat.max())
    else:
        p50 = p90 = p99 = lmax = float("nan")
    n = payload_count(kind, phi)
    return LinkStats(
        link,
        kind.name.lower(),
        n,
        wire_size(n),
        int(sent.size),
        int(got.size),
        lost,
        int(rejected),
        p50,
        p90,
        p99,
        lmax,
        int(deadline_misses),
        int(stale_ticks),
    )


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
