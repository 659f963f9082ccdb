"""The ``[network]`` model in the distributed runtime: a fault-injecting layer per drone.

The same model as the sampled engine (:class:`engines.links.NetworkLayer`), applied where
the messages are: the sender's rules at the sender (:class:`SendRules`: send slots,
dropouts of the node, the event trigger), the links' decisions at the receiver
(:class:`Incoming`, one per in-link ``j -> i`` and ``leader -> i``). The receiver takes
every authentic message the gate accepted, asks the link's :class:`network.LinkChannel`
(seeded by ``(seed, j, i)``, stable ids) for the decision of the message's slot ``m = seq /
ratio``: lost, or due at tick ``seq + delay_ticks`` (the first tick at or after ``t_seq +
delay``, tick arithmetic, never the wall clock); at each of its ticks it takes what is due,
newest by timestamp wins (an older one is *late*, never used), and uses the message held.
A message the transport delivered after the tick it was due at is taken at the receiver's
next tick (``missed``). A link carries only messages sent while it is in the active graph
and not in a dropout of that one link (a sender broadcasts to all its out-links at once, so
the receiver discards what such a dropout silences: ``silenced``); a drone's weights and
degree follow the graph over time (:func:`engines.links.network_graphs`).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np
import scipy.sparse

from ..engines.links import dropped, network_graphs, trigger_fires, union_of
from ..network import LinkBank, LinkChannel
from ..scenario.model import Scenario
from .messages import Message, Source


def union_sparse(scenario: Scenario) -> scipy.sparse.csr_array:
    """(N+1, N+1) sparse, nonzero at ``[i, j]`` when ``j -> i`` is an edge of any graph the
    run may use (the scenario's own, and with switching every switching graph)."""
    if scenario.network is not None and scenario.network.switching is not None:
        return union_of(network_graphs(scenario)[0])
    return scenario.graph.sparse


def union_adjacency(scenario: Scenario) -> np.ndarray:
    """:func:`union_sparse` as a dense (N+1, N+1) bool array: for the swarm's launcher and
    report, whose swarms are tens of processes on a host."""
    return np.asarray(union_sparse(scenario).toarray() != 0)


def _row(scenario: Scenario, drone: int) -> np.ndarray:
    return np.asarray(union_sparse(scenario)[[drone], :].toarray()).ravel()


def in_neighbours(scenario: Scenario, drone: int) -> list[int]:
    """Drones (1-based) that may send to ``drone`` over the run (ascending)."""
    return [int(j) for j in np.flatnonzero(_row(scenario, drone)[1:]) + 1]


def hears_leader(scenario: Scenario, drone: int) -> bool:
    """Whether ``drone`` may hear the leader over the run."""
    return bool(_row(scenario, drone)[0])


class GraphClock:
    """Which graph is active at each tick (-1: the scenario's own) and its rows."""

    def __init__(self, scenario: Scenario) -> None:
        self.adjs, switch = network_graphs(scenario)
        self._ticks = sorted(switch)
        self._graphs = [switch[t] for t in self._ticks]

    def at(self, k: int) -> int:
        """The graph index active at tick ``k``."""
        pos = bisect.bisect_right(self._ticks, k) - 1
        return -1 if pos < 0 else self._graphs[pos]

    def weight(self, g: int, receiver: int, sender: int) -> float:
        """``a_{receiver, sender}`` in graph ``g`` (positions, 0 the leader)."""
        return float(self.adjs[g + 1][receiver, sender])

    def degree(self, g: int, receiver: int) -> float:
        """``d_i`` in graph ``g`` (the engine's sum over the row, leader included)."""
        return float(self.adjs[g + 1][[receiver], :].sum())


class SendRules:
    """The sender's side of the model for node ``node`` (position 1-based, 0 the leader):
    which of its messages (by sequence number = the tick the values are for) leave it."""

    def __init__(self, scenario: Scenario, node: int) -> None:
        net = scenario.network
        assert net is not None
        s, n = scenario.simulation, scenario.n_drones
        pos = {int(d): k for k, d in enumerate(net.drone_ids(n))}
        self.ratio = scenario.send_ratio
        self.dt = 1.0 / s.rate_hz
        self.phi = scenario.phi
        self.row = -1 if node == 0 else node - 1  # the engine's dropout rows
        self.drops = [
            (-1 if d.node == 0 else pos[d.node], d.start * s.rate_hz, d.end * s.rate_hz)
            for d in net.dropouts
            if d.to is None  # a dropout of one link is its receiver's (Incoming)
        ]
        self.trigger = net.trigger if node != 0 else None
        self.last = np.full(self.phi + 3, np.nan)
        self.last_tick = -(10**12)

    def sends(self, seq: int, alpha: np.ndarray, phat: np.ndarray) -> bool:
        """Whether the message for ``t_seq`` with these values is sent (updates the trigger)."""
        if seq % self.ratio or dropped(self.drops, self.row, seq):
            return False
        msg = np.concatenate([alpha, phat])
        if self.trigger is not None:
            waited = np.array([(seq - self.last_tick) * self.dt])
            if not trigger_fires(self.trigger, msg[None], self.last[None], waited, self.phi)[0]:
                return False
        self.last, self.last_tick = msg, seq
        return True


@dataclass
class LinkCounts:
    """What one incoming link did at the receiver (one process lifetime)."""

    taken: int = 0  # authentic messages sent while the link was active
    model_lost: int = 0  # lost by the model
    delayed: int = 0  # held by the model for at least one tick
    delivered: int = 0  # arrived (at their tick or, missed, later)
    late: int = 0  # arrived but older than one held (never used)
    missed: int = 0  # the transport delivered it after the tick it was due at
    inactive: int = 0  # authentic but sent while the link was not in the active graph
    silenced: int = 0  # authentic but sent while a dropout of this one link silenced it


class Incoming:
    """One in-link ``sender -> receiver`` (positions, 0 the leader) at the receiver."""

    def __init__(
        self, scenario: Scenario, src: Source, sender: int, receiver: int, graphs: GraphClock
    ) -> None:
        net = scenario.network
        assert net is not None
        s = scenario.simulation
        ids = net.drone_ids(scenario.n_drones)
        j = 0 if sender == 0 else int(ids[sender - 1])
        i = int(ids[receiver - 1])
        loss, delay = net.link(j, i)
        self.ratio = scenario.send_ratio
        chan = LinkChannel(net.seed, j, i, loss, delay, self.ratio / s.rate_hz)
        self.bank = LinkBank([chan], s.rate_hz, block=256)
        self.src, self.sender, self.receiver, self.graphs = src, sender, receiver, graphs
        #: the dropouts of this one link, in ticks [start, end) (the sender still broadcasts)
        self.cuts = [
            (0, d.start * s.rate_hz, d.end * s.rate_hz)
            for d in net.dropouts
            if d.to == i and d.node == j
        ]
        self.seen = -1  # newest sequence number taken from the inbox
        self.pending: dict[int, tuple[int, Message]] = {}  # seq -> (due tick, message)
        self.held: Message | None = None
        self.counts = LinkCounts()

    def decision(self, seq: int) -> tuple[bool, int]:
        """``(lost, delay in ticks)`` of the message for ``t_seq`` (a send slot)."""
        lost, ticks = self.bank.slot(seq // self.ratio)
        return bool(lost[0]), int(ticks[0])

    def active(self, k: int) -> bool:
        """Whether the link is in the graph active at tick ``k``."""
        return self.graphs.weight(self.graphs.at(k), self.receiver, self.sender) > 0

    def carries(self, seq: int) -> bool:
        """Whether the link carries the message for ``t_seq``: active, and not silenced by a
        dropout of this link (the engine's ``sent`` on the link)."""
        return self.active(seq) and not dropped(self.cuts, 0, seq)

    def update(self, new: list[Message], k: int) -> Message | None:
        """Tick ``k``: take the messages accepted since the last tick, deliver what is due;
        the message used now (None: nothing heard yet)."""
        c = self.counts
        for m in new:
            self.seen = max(self.seen, m.seq)
            if m.seq % self.ratio or not self.active(m.seq):
                c.inactive += 1
                continue
            if self.cuts and dropped(self.cuts, 0, m.seq):
                c.silenced += 1  # the scenario's dropout of this link: never taken
                continue
            c.taken += 1
            lost, d = self.decision(m.seq)
            if lost:
                c.model_lost += 1
                continue
            c.delayed += d > 0
            due = m.seq + d
            if due < k:
                c.missed += 1  # it was due at an earlier tick of this receiver
            self.pending[m.seq] = (due, m)
        here = sorted(s for s, (due, _) in self.pending.items() if due <= k)
        if here:
            c.delivered += len(here)
            c.late += len(here) - 1  # superseded by a newer one due at the same tick
            newest = self.pending[here[-1]][1]
            if self.held is None or newest.seq > self.held.seq:
                self.held = newest
            else:
                c.late += 1
            for s in here:
                del self.pending[s]
        return self.held
