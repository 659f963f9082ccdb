"""What a filtered drone knows of its neighbours when a ``[network]`` table is set: their
states as the links delivered them.

Every drone broadcasts its position and velocity at every controller tick (a message kind
of its own: its links' random streams are seeded apart from the law's, by
:data:`STATE_TAG`); link ``j -> i`` loses or delays each one as the scenario's link model
says (``network.LinkChannel``, the same model and per-message decisions as the law's
messages; a dropout of the drone, or of the link ``j -> i`` alone, silences them too). Drone
``i`` holds, for each drone it may sense (the safety filter's candidates), the newest state
that has arrived and its stamp; the filter keeps away from where that neighbour can have
got to since (:mod:`formflight.safety.stale`).
"""

from __future__ import annotations

import numpy as np

from ..network import LinkBank, LinkChannel
from ..safety import BarrierParams
from ..safety.stale import stale_reach
from ..scenario.model import Scenario
from .links import cut_on, dropped

#: Mixed into the network's seed for the state messages' links.
STATE_TAG = 0x53544154  # "STAT"
#: Slots of link decisions drawn at a time.
BLOCK = 64


class StateLinks:
    """The state messages of one sampled run, for its safety filter."""

    def __init__(self, scenario: Scenario, prm: BarrierParams) -> None:
        net = scenario.network
        assert net is not None
        self.net, self.prm = net, prm
        n = scenario.n_drones
        self.n, self.rate = n, scenario.simulation.rate_hz
        self.ids = net.drone_ids(n)
        seq = np.random.SeedSequence([int(net.seed), STATE_TAG])
        self.seed = int(seq.generate_state(1, dtype=np.uint32)[0])
        bound = max([net.delay.bound, *(x[3].bound for x in net.links)])
        self.H = int(np.ceil(bound * self.rate - 1e-9)) + 2  # ring of ticks a message may wait
        pos = {int(d): k for k, d in enumerate(self.ids)}
        #: (position, first tick, end tick) of each drone's dropouts: it sends nothing then
        self.drops = [
            (pos[d.node], d.start * self.rate, d.end * self.rate)
            for d in net.dropouts
            if d.node != 0 and d.node in pos and d.to is None
        ]
        #: a dropout of one link ``j -> i`` silences its state messages too: (receiver * N +
        #: sender (D,), first tick (D,), end tick (D,)), None without one
        cut = [(d, d.to) for d in net.dropouts if d.to is not None and d.node != 0]
        self.cuts = (
            None
            if not cut
            else (
                np.array([pos[to] * n + pos[d.node] for d, to in cut], dtype=np.int64),
                np.array([d.start * self.rate for d, _ in cut]),
                np.array([d.end * self.rate for d, _ in cut]),
            )
        )
        self.history = np.full((self.H, n, 6), np.nan)  # every drone's state, by tick
        self._channels: dict[int, LinkChannel] = {}
        self._cand: tuple[np.ndarray, np.ndarray] | None = None
        self.key = np.zeros(0, dtype=np.int64)  # receiver * N + sender, in candidate order
        self.held = np.zeros((0, 6))
        self.stamp = np.zeros(0, dtype=np.int64)
        self.arrive = np.zeros((0, self.H), dtype=np.int64)
        self.bank = LinkBank([], self.rate, BLOCK)
        self.sent = 0
        self.lost = 0
        self.oldest = 0  # ticks: the oldest state a drone kept away from

    def _channel(self, key: int) -> LinkChannel:
        c = self._channels.get(key)
        if c is None:
            i, j = divmod(key, self.n)
            rx, tx = int(self.ids[i]), int(self.ids[j])
            loss, delay = self.net.link(tx, rx)
            c = LinkChannel(self.seed, tx, rx, loss, delay, 1.0 / self.rate)
            self._channels[key] = c
        return c

    def _follow(self, start: np.ndarray, nbr: np.ndarray) -> None:
        """Carry the held states over to a new candidate list."""
        recv = np.repeat(np.arange(self.n, dtype=np.int64), np.diff(start))
        key = recv * self.n + nbr
        held = np.full((key.size, 6), np.nan)
        stamp = np.full(key.size, -1, dtype=np.int64)
        arrive = np.full((key.size, self.H), -1, dtype=np.int64)
        if self.key.size:
            order = np.argsort(self.key)
            at = np.searchsorted(self.key[order], key)
            at = np.minimum(at, self.key.size - 1)
            old = order[at]
            kept = self.key[old] == key
            held[kept], stamp[kept], arrive[kept] = (
                self.held[old[kept]], self.stamp[old[kept]], self.arrive[old[kept]]
            )  # fmt: skip
        self.key, self.held, self.stamp, self.arrive = key, held, stamp, arrive
        self.bank = LinkBank([self._channel(int(k)) for k in key], self.rate, BLOCK)
        self._cand = (start, nbr)

    def update(
        self, k: int, p: np.ndarray, v: np.ndarray, start: np.ndarray, nbr: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tick ``k``: every drone sends its state ``p``, ``v`` (N, 3); the candidates
        ``(start, nbr)`` (the filter's) get what has arrived. ``(qp, qv, rho)`` aligned with
        them: the newest state received (NaN: none yet) and how far the neighbour's
        stopping segment can be from it by the next tick (m)."""
        col = k % self.H
        self.history[col, :, :3], self.history[col, :, 3:] = p, v
        if self._cand is None or self._cand[0] is not start or self._cand[1] is not nbr:
            self._follow(start, nbr)
        lost, wait = self.bank.slot(k)
        if self.drops:
            silent = np.zeros(self.n, dtype=bool)
            for node in {d[0] for d in self.drops}:
                silent[node] = dropped(self.drops, node, k)
            lost = lost | silent[self.key % self.n]
        if self.cuts is not None:
            on = cut_on(self.cuts, k)
            if on.size:
                lost = lost | np.isin(self.key, on)
        self.sent += lost.size
        self.lost += int(lost.sum())
        self.arrive[:, col] = np.where(lost, -1, k + wait)
        stamps = k - (k - np.arange(self.H)) % self.H  # the stamp each column holds
        here = (self.arrive >= 0) & (self.arrive <= k)
        newest = np.where(here, stamps, -1).max(axis=1, initial=-1)
        fresh = newest > self.stamp
        if fresh.any():
            sender = self.key[fresh] % self.n
            self.held[fresh] = self.history[newest[fresh] % self.H, sender]
            self.stamp[fresh] = newest[fresh]
        qp, qv = self.held[:, :3], self.held[:, 3:]
        age = np.where(self.stamp >= 0, k - self.stamp, 0)
        rho = stale_reach(age, np.nan_to_num(qv), self.prm)
        near = np.linalg.norm(qp - p[self.key // self.n], axis=1) <= self.prm.sensing
        if near.any():
            self.oldest = max(self.oldest, int(age[near].max()))
        return qp, qv, rho

    def attrs(self) -> dict[str, object]:
        """The run's figures of the state messages."""
        return {
            "filter_state_lost": self.lost / max(self.sent, 1),
            "filter_state_age_max_s": self.oldest / self.rate,
        }
