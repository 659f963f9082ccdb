"""Per-link message statistics of a distributed run from its logs: what each drone, the
leader and the plant sent and what each receiver accepted, lost, used late or refused
(:class:`~formflight.runtime.linkstats.LinkStats`), through the ``[network]`` model's own
decisions where the scenario has one."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ..scenario.model import Scenario
from .linkstats import (
    LinkStats,
    deadline_misses,
    link_stats,
)
from .messages import PLANT_ID, Kind
from .netlayer import GraphClock, Incoming, in_neighbours, union_adjacency
from .nodes import RECEIPT_BLOCK
from .readback import Logs
from .records import (
    RECEIPT_DTYPE,
    SENT_FIRST,
    SENT_NEXT,
)
from .spec import node_name


def _rejected(meta: dict[str, dict[str, Any]], node: str, sender: int) -> int:
    """Messages claiming ``sender`` that ``node`` refused, over all its incarnations."""
    total = 0
    for key, m in meta.items():
        if key.startswith(node + "."):
            total += sum(c for s, _, c in m.get("rejected_from", []) if s == sender)
    return total


def _receipts_window(logs: Logs, stem: str, first: int, last: int) -> tuple[int, int]:
    """The ticks whose messages an incarnation's receipts cover: all it ran, or for one
    killed outright (no metadata file: it never reached its end) only those before its
    last block of receipts (:data:`~.nodes.RECEIPT_BLOCK`), the rest unknown, not lost."""
    if logs.meta.get(stem):
        return first, last
    return first, min(last, (last // RECEIPT_BLOCK) * RECEIPT_BLOCK - 1)


def _drone_link(
    sc: Scenario, logs: Logs, i: int, kind: Kind, sender: int, sent: np.ndarray, label: str
) -> LinkStats:
    """The link ``sender -> drone i`` (graph, leader or state messages), from drone ``i``'s
    receipts and from the inputs its tick records say it used."""
    seqs, lats, windows = [], [], []
    misses = stale = 0
    for m, inc in enumerate(logs.timing.drones.get(i, [])):
        r = logs.recv.get(f"drone-{i}.{m}", np.zeros(0, RECEIPT_DTYPE))
        sel = (r["kind"] == int(kind)) & (r["sender"] == sender)
        seqs.append(r["seq"][sel])
        lats.append(r["arrival"][sel] - r["stamp"][sel])
        tk = inc.ticks["tick"]
        windows.append(_receipts_window(logs, f"drone-{i}.{m}", int(tk[0]), int(tk[-1])))
        if kind == Kind.DRONE:
            col = in_neighbours(sc, i).index(sender)
            used = inc.ticks["nb_seq"][:, col]
            stale += int(inc.ticks["stale"][:, col].sum())
        elif kind == Kind.LEADER:
            used = inc.ticks["leader_seq"]
            stale += int(inc.ticks["stale"][:, -1].sum())
        else:
            used = inc.ticks["state_seq" if kind == Kind.STATE else "sensed_seq"]
        if sc.network is None or kind in (Kind.STATE, Kind.SENSED):
            misses += deadline_misses(tk, used, sent)
    row = link_stats(
        label,
        kind,
        sc.phi,
        sent,
        np.concatenate(seqs) if seqs else np.zeros(0),
        np.concatenate(lats) if lats else np.zeros(0),
        windows,
        _rejected(logs.meta, node_name("drone", i), sender),
        misses,  # 0 on a modelled link: its misses are counted against the model below
        stale,
        sent_known=kind != Kind.DRONE or bool(logs.timing.drones.get(sender)),
    )
    if sc.network is not None and kind not in (Kind.STATE, Kind.SENSED):
        return _network_link(sc, logs, i, kind, sender, sent, seqs, windows, row)
    return row


def _network_link(
    sc: Scenario,
    logs: Logs,
    i: int,
    kind: Kind,
    sender: int,
    sent: np.ndarray,
    seqs: list[np.ndarray],
    windows: list[tuple[int, int]],
    row: LinkStats,
) -> LinkStats:
    """``row`` with the ``[network]`` model's columns: the link's decisions replayed for
    what its sender sent (exactly the receiver's, from ``(seed, link, slot)``), the inputs
    the receiver's records say it used, what really arrived."""
    T = logs.arrays["x"].shape[0]
    n_ticks = T - 1  # the engine's send slots and deliveries are at ticks 0 .. n_ticks - 1
    graphs = GraphClock(sc)
    src = (kind, sender, sender)
    link = Incoming(sc, src, sender, i, graphs)
    sent = np.unique(np.asarray(sent, dtype=np.int64))
    sent = sent[(sent < n_ticks) & np.array([link.carries(int(s)) for s in sent], dtype=bool)]
    dec = [link.decision(int(s)) for s in sent]
    lost = np.array([d[0] for d in dec], dtype=bool)
    due = sent + np.array([d[1] for d in dec], dtype=np.int64)
    got = np.unique(np.concatenate(seqs)) if seqs else np.zeros(0, dtype=np.int64)
    inside = np.zeros(sent.shape, dtype=bool)
    for lo, hi in windows:
        inside |= (sent >= lo) & (sent <= hi)
    ok = ~lost
    received = np.isin(sent, got)
    delivered = ok & received & (due <= n_ticks - 1)
    misses, used_all, ages = 0, [], []
    order = np.argsort(due[ok], kind="stable")
    due_ok = due[ok][order]
    newest = np.concatenate([[-1], np.maximum.accumulate(sent[ok][order])])  # by due tick
    for inc in logs.timing.drones.get(i, []):
        tk = inc.ticks["tick"]
        keep = tk < n_ticks
        col = in_neighbours(sc, i).index(sender) if kind == Kind.DRONE else None
        used = inc.ticks["nb_seq"][:, col] if col is not None else inc.ticks["leader_seq"]
        tk, used = tk[keep], used[keep]
        used_all.append(used)
        ideal = newest[np.searchsorted(due_ok, tk, side="right")]  # what the model delivered
        misses += int(np.count_nonzero(used < ideal))
        act = np.array([link.active(int(k)) for k in tk], dtype=bool) & (used >= 0)
        ages.append((tk - used)[act] / sc.simulation.rate_hz)
    used_set = np.unique(np.concatenate(used_all)) if used_all else np.zeros(0)
    age = np.concatenate(ages) if ages else np.zeros(0)
    return replace(
        row,
        lost=int(np.count_nonzero(ok & inside & ~received)),
        deadline_misses=misses,
        net_sent=int(sent.size),
        model_lost=int(np.count_nonzero(lost)),
        delayed=int(np.count_nonzero(ok & (due > sent))),
        delivered=int(np.count_nonzero(delivered)),
        late=int(np.count_nonzero(delivered & ~np.isin(sent, used_set))),
        age_mean_ms=float(age.mean() * 1e3) if age.size else float("nan"),
        age_max_ms=float(age.max() * 1e3) if age.size else float("nan"),
    )


def _control_link(sc: Scenario, logs: Logs, i: int, sent: np.ndarray) -> LinkStats:
    """The link ``drone i -> plant``, from the plant's receipts and the controls it applied."""
    T = logs.arrays["x"].shape[0]
    r = logs.recv["plant.0"]
    sel = (r["kind"] == int(Kind.CONTROL)) & (r["sender"] == i)
    misses = deadline_misses(np.arange(T), logs.arrays["applied"][:, i - 1], sent)
    return link_stats(
        f"{i}->plant",
        Kind.CONTROL,
        sc.phi,
        sent,
        r["seq"][sel],
        r["arrival"][sel] - r["stamp"][sel],
        [(0, T - 1)],
        _rejected(logs.meta, "plant", i),
        misses,
        0,
        sent_known=bool(logs.timing.drones.get(i)),
    )


def compute_links(sc: Scenario, logs: Logs) -> tuple[list[LinkStats], dict[int, int]]:
    """Per-link statistics (graph links, leader links, on-board plant links), and the
    number of graph messages each drone sent."""
    n = sc.n_drones
    T = logs.arrays["x"].shape[0]
    sent_control: dict[int, np.ndarray] = {}  # drone i's control for tick k has seq k ...
    sent_drone: dict[int, np.ndarray] = {}  # ... its estimates k + 1 (those it sent)
    for i in range(1, n + 1):
        incs = logs.timing.drones.get(i, [])
        ticks = [inc.ticks["tick"] for inc in incs]
        sent_control[i] = np.concatenate(ticks) if ticks else np.zeros(0, dtype=np.int64)
        est = [inc.ticks["tick"][(inc.ticks["sent"] & SENT_NEXT) > 0] + 1 for inc in incs]
        est += [inc.ticks["tick"][(inc.ticks["sent"] & SENT_FIRST) > 0] * 0 for inc in incs]
        sent_drone[i] = np.sort(np.concatenate(est)) if est else np.zeros(0, dtype=np.int64)
    lead_sent = logs.leader["seq"][logs.leader["sent"]]
    A = union_adjacency(sc)
    rows: list[LinkStats] = []
    for i in range(1, n + 1):
        if A[i, 0]:
            rows.append(_drone_link(sc, logs, i, Kind.LEADER, 0, lead_sent, f"leader->{i}"))
        for j in in_neighbours(sc, i):
            rows.append(_drone_link(sc, logs, i, Kind.DRONE, j, sent_drone[j], f"{j}->{i}"))
    for i in range(1, n + 1):
        rows.append(_drone_link(sc, logs, i, Kind.STATE, PLANT_ID, np.arange(T), f"plant->{i}"))
    if sc.safety.filter is not None:  # what each drone senses (numbers: per sensed drone)
        for i in range(1, n + 1):
            rows.append(
                _drone_link(sc, logs, i, Kind.SENSED, PLANT_ID, np.arange(T), f"plant->{i}")
            )
    rows += [_control_link(sc, logs, i, sent_control[i]) for i in range(1, n + 1)]
    return rows, {i: int(sent_drone[i].size) for i in range(1, n + 1)}


# ---------------------------------------------------------------------------------------
# The run and its summary
