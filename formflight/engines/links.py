"""The network model applied at message level in the sampled engine (``[network]``).

Every in-link of every drone (``j -> i`` and ``leader -> i``) carries messages stamped with
the sender's tick ``k`` (its ``alpha_j, p_hat_j`` at ``t_k``; the leader's ``alpha_0,
p_0(t_k)``), sent at the send slots (every ``controller rate / network.rate_hz`` ticks),
unless the sender is in a dropout (of the node, or of that one link) or its event trigger keeps
it silent. Each message is lost
or delayed as :class:`network.LinkBank` decides from ``(seed, link, slot)``; it arrives at
the first tick at or after ``t_k + delay``. A receiver keeps, per link, the newest message
by timestamp that has arrived (an older one arriving later is *late* and dropped), and at
each tick uses it held, or with ``hold = "extrapolate"`` its ``p_hat`` carried forward over
its age ``tau`` by the receiver's own exosystem estimate:
``p_hat_j + W (I - expm(-S(alpha_i) tau)) zeta_i`` (what the receiver's own estimate moved
in that time). With no loss, no delay and the default hold the values used are this tick's
values, bit for bit those of a run without the table.

All of it is per-tick numpy over the links, shared by both backends; the compiled backend
reads the result through :func:`kernels.swarm_held_innovations`.
"""

from __future__ import annotations

import json

import numpy as np
import scipy.sparse

from ..core.leader import companion
from ..core.zoh import expm_batched
from ..kernels import HeldInputs, Neighbours
from ..network import (
    LinkBank,
    LinkChannel,
    NetworkModel,
    Trigger,
    graph_sequence,
    message_bytes,
    switch_tick,
)
from ..scenario.model import Scenario


def network_graphs(scenario: Scenario) -> tuple[list[scipy.sparse.csr_array], dict[int, int]]:
    """Every graph a run may use as sparse ``(N+1, N+1)`` adjacencies over positions
    (``[i, j]``: the weight of ``j -> i``; index 0: the scenario's own graph, ``g + 1``:
    switching graph ``g``) and ``tick -> graph index`` (-1: the scenario's own) at the
    switching ticks."""
    net, s, n = scenario.network, scenario.simulation, scenario.n_drones
    assert net is not None
    pos = np.zeros(n + 1, dtype=np.int64)  # drone id -> position + 1 (0: the leader)
    pos[np.asarray(net.drone_ids(n), dtype=np.int64)] = np.arange(1, n + 1)
    adjs = [scenario.graph.sparse]
    seq: list[tuple[float, int]] = [(0.0, -1)]
    if net.switching is not None:
        for g in net.switching.graphs:
            e = np.asarray([(j, i, w) for j, i, w in g], dtype=float).reshape(-1, 3)
            src, dst = pos[e[:, 0].astype(np.int64)], pos[e[:, 1].astype(np.int64)]
            adjs.append(scipy.sparse.csr_array((e[:, 2], (dst, src)), shape=(n + 1, n + 1)))
        seq = graph_sequence(net.switching, s.duration)
    return adjs, {switch_tick(t, s.rate_hz): g for t, g in seq}


def union_of(adjs: list[scipy.sparse.csr_array]) -> scipy.sparse.csr_array:
    """(N+1, N+1) sparse: 1 where ``j -> i`` is an edge of any of ``adjs``."""
    total = adjs[0] != 0
    for a in adjs[1:]:
        total = total + (a != 0)
    return scipy.sparse.csr_array(total.astype(float))


def dropped(drops: list[tuple[int, float, float]], node: int, k: int) -> bool:
    """Whether ``node`` is in a dropout at tick ``k`` (``drops``: ``(node, start tick, end
    tick)``, node -1 the leader)."""
    return any(nd == node and a - 1e-9 <= k < b - 1e-9 for nd, a, b in drops)


#: Dropouts of single links: ``(link index (D,), start tick (D,), end tick (D,))``.
Cuts = tuple[np.ndarray, np.ndarray, np.ndarray]


def link_cuts(
    net: NetworkModel, sender: np.ndarray, receiver: np.ndarray, rate_hz: float
) -> Cuts | None:
    """The dropouts of one link (``to`` set) as indices into the links ``sender ->
    receiver`` (ids, 0 the leader; each named link is one of them, as the scenario
    checked), in ticks ``[start, end)`` as a node dropout's; None when there are none."""
    named = [d for d in net.dropouts if d.to is not None]
    if not named:
        return None
    index = {(int(j), int(i)): e for e, (j, i) in enumerate(zip(sender, receiver))}
    at = np.array([index[(d.node, d.to)] for d in named if d.to is not None], dtype=np.int64)
    start = np.array([d.start * rate_hz for d in named])
    end = np.array([d.end * rate_hz for d in named])
    return at, start, end


def cut_on(cuts: Cuts, k: int) -> np.ndarray:
    """The entries (link indices, or keys) of ``cuts`` whose dropout holds at tick ``k``
    (the rule of :func:`dropped`)."""
    at, start, end = cuts
    return at[(start - 1e-9 <= k) & (k < end - 1e-9)]


def trigger_fires(
    trig: Trigger, msg: np.ndarray, last: np.ndarray, waited: np.ndarray, phi: int
) -> np.ndarray:
    """(R,) bool: the event trigger lets rows ``msg`` (R, phi + 3) go, against the last
    messages sent ``last`` (NaN: never) and the time since them ``waited`` (R,) s."""
    moved_a = np.abs(msg[:, :phi] - last[:, :phi])
    moved_p = np.abs(msg[:, phi:] - last[:, phi:])
    due = waited >= trig.heartbeat - 1e-9
    return np.asarray(
        ~(moved_a.max(axis=1) <= trig.alpha) | ~(moved_p.max(axis=1) <= trig.p_hat) | due
    )


def extrapolated(
    p_hat: np.ndarray, alpha: np.ndarray, zeta: np.ndarray, tau: np.ndarray
) -> np.ndarray:
    """(s, 3) ``p_hat`` (s, 3) carried forward over ``tau`` (s,) s by the receivers' own
    exosystem estimates (``alpha`` (s, phi), ``zeta`` (s, phi, 3)):
    ``p_hat + W (I - expm(-S(alpha) tau)) zeta``."""
    S = companion(alpha)  # (s, phi, phi)
    row0 = expm_batched(-S * tau[:, None, None])[:, 0, :]  # e_1^T expm(-S tau)
    return p_hat + (zeta[:, 0, :] - np.einsum("sk,ska->sa", row0, zeta))


class NetworkLayer:
    """Per-link state of one sampled run: messages in flight, what each receiver holds,
    the statistics. Links: ``E`` drone-to-drone ones (CSR order: by receiver, then by the
    sender's id) followed by the leader's links, one per drone that ever hears it."""

    def __init__(self, scenario: Scenario) -> None:
        net = scenario.network
        assert net is not None
        self.net = net
        s = scenario.simulation
        n, phi = scenario.n_drones, scenario.phi
        self.n, self.phi = n, phi
        self.dt = 1.0 / s.rate_hz
        self.ratio = scenario.send_ratio
        self.W0, self.alpha0 = scenario.leader.W0, np.asarray(scenario.leader.alpha0, dtype=float)
        ids = net.drone_ids(n)
        self.ids = ids
        pos = {int(d): k for k, d in enumerate(ids)}
        # every graph the run may use, as (N+1, N+1) adjacencies over positions
        adjs, self.switch_ticks = network_graphs(scenario)
        self.adjs = adjs
        union = union_of(adjs)
        dst, src = union[1:, 1:].nonzero()
        order = np.lexsort((ids[src], dst))  # by receiver, then by the sender's id
        self.src, self.dst = src[order].astype(np.int64), dst[order].astype(np.int64)
        self.lead_dst = np.flatnonzero(union[1:, [0]].toarray().ravel())
        E, L = self.src.size, self.lead_dst.size
        self.E = E
        ptr = np.concatenate([[0], np.cumsum(np.bincount(self.dst, minlength=n))])
        self.graph = Neighbours(
            ptr.astype(np.int64),
            np.ascontiguousarray(self.src, dtype=np.int64),
            np.zeros(E),
            np.zeros(n),
        )
        self.degree = np.zeros(n)
        self._weights(-1)
        # the per-link channels: senders and receivers by id (0: the leader)
        sender = np.concatenate([ids[self.src], np.zeros(L, dtype=int)])
        receiver = np.concatenate([ids[self.dst], ids[self.lead_dst]])
        self.link_from = np.concatenate([self.src + 1, np.zeros(L, dtype=int)])
        self.link_to = np.concatenate([self.dst + 1, self.lead_dst + 1])
        period = self.ratio * self.dt
        chans = []
        for j, i in zip(sender, receiver):
            loss, delay = net.link(int(j), int(i))
            chans.append(LinkChannel(net.seed, int(j), int(i), loss, delay, period))
        self.bank = LinkBank(chans, s.rate_hz)
        bound = max([c.delay.bound for c in chans], default=0.0)
        self.H = int(np.ceil(bound * s.rate_hz - 1e-9)) + 1  # ring of arrival ticks
        m = E + L
        self.val = np.zeros((m, self.H, phi + 3))
        self.stamp = np.full((m, self.H), -1, dtype=np.int64)
        self.held = np.zeros((m, phi + 3))
        self.held_stamp = np.full(m, -1, dtype=np.int64)
        # dropouts by node position (-1: the leader), in ticks [start, end)
        self.drops = [
            (-1 if d.node == 0 else pos[d.node], d.start * s.rate_hz, d.end * s.rate_hz)
            for d in net.dropouts
            if d.to is None
        ]
        self.cuts = link_cuts(net, sender, receiver, s.rate_hz)
        self.last_sent = np.full((n + 1, phi + 3), np.nan)  # trigger: row n is the leader
        self.last_tick = np.full(n + 1, -(10**12), dtype=np.int64)
        # statistics
        self.sent = np.zeros(m, dtype=np.int64)
        self.delivered = np.zeros(m, dtype=np.int64)
        self.lost = np.zeros(m, dtype=np.int64)
        self.late = np.zeros(m, dtype=np.int64)
        self.age_sum = np.zeros(m)
        self.age_max = np.zeros(m)
        self.age_n = np.zeros(m, dtype=np.int64)
        self.broadcasts = np.zeros(n, dtype=np.int64)
        self.ticks = 0
        self.k = 0
        self._scatter: scipy.sparse.csr_array | None = None

    # -- the graph over time ----------------------------------------------------------------
    def _weights(self, g: int) -> None:
        """Make graph ``g`` (-1: the scenario's own) the active one, in place."""
        A = self.adjs[g + 1]
        self.graph.w[:] = A[self.dst + 1, self.src + 1]
        self.graph.lead_w[:] = A[1:, [0]].toarray().ravel()
        self.degree[:] = np.asarray(A[1:, :].sum(axis=1)).ravel()
        self._scatter = None

    @property
    def scatter(self) -> scipy.sparse.csr_array:
        """(N, E) weighted scatter of the drone links (the reference backend's sum)."""
        if self._scatter is None:
            e = self.E
            self._scatter = scipy.sparse.csr_array(
                (self.graph.w.copy(), (self.dst, np.arange(e))), shape=(self.n, e)
            )
        return self._scatter

    def _active(self) -> np.ndarray:
        """(E + L,) bool: the link is in the active graph."""
        return np.concatenate([self.graph.w > 0, self.graph.lead_w[self.lead_dst] > 0])

    # -- one tick -------------------------------------------------------------------------
    def _senders(self, k: int, msg: np.ndarray) -> np.ndarray:
        """(N + 1,) bool: who sends at tick ``k`` (a send slot); row N is the leader."""
        sends = np.ones(self.n + 1, dtype=bool)
        for node, a, b in self.drops:
            if a - 1e-9 <= k < b - 1e-9:
                sends[node] = False
        trig = self.net.trigger
        if trig is not None:  # NaN (never sent) fires
            waited = (k - self.last_tick[: self.n]) * self.dt
            n = self.n
            sends[:n] &= trigger_fires(trig, msg[:n], self.last_sent[:n], waited, self.phi)
        self.last_sent[sends] = msg[sends]
        self.last_tick[sends] = k
        return sends

    def update(self, k: int, alpha: np.ndarray, zeta: np.ndarray, p0: np.ndarray) -> bool:
        """Tick ``k``'s network: switch the graph, send, deliver. True when the graph (and
        so the drones' degrees) changed: their controller models must be re-formed."""
        self.k = k
        switched = False
        g = self.switch_ticks.get(k)
        if g is not None and k > 0:
            self._weights(g)
            switched = True
        elif g is not None:
            self._weights(g)
        if k % self.ratio == 0:
            msg = np.empty((self.n + 1, self.phi + 3))
            msg[: self.n, : self.phi] = alpha
            msg[: self.n, self.phi :] = zeta[:, 0]
            msg[self.n, : self.phi] = self.alpha0
            msg[self.n, self.phi :] = p0
            sends = self._senders(k, msg)
            self.broadcasts += sends[: self.n]
            rows = np.concatenate([self.src, np.full(self.lead_dst.size, self.n)])
            out = sends[rows] & self._active()
            if self.cuts is not None:
                out[cut_on(self.cuts, k)] = False
            lost, ticks = self.bank.slot(k // self.ratio)
            self.sent += out
            self.lost += out & lost
            go = np.flatnonzero(out & ~lost)
            slot = (k + ticks[go]) % self.H
            older = self.stamp[go, slot] >= 0  # an older one due at the same tick: superseded
            self.late[go] += older
            self.delivered[go] += older
            self.stamp[go, slot] = k
            self.val[go, slot] = msg[rows[go]]
        r = k % self.H
        here = np.flatnonzero(self.stamp[:, r] >= 0)
        if here.size:
            st = self.stamp[here, r]
            newer = st > self.held_stamp[here]
            self.delivered[here] += 1
            self.late[here[~newer]] += 1
            take = here[newer]
            self.held[take] = self.val[take, r]
            self.held_stamp[take] = st[newer]
            self.stamp[here, r] = -1
        heard = self.held_stamp >= 0
        age = np.where(heard, k - self.held_stamp, 0)
        use = heard & self._active()
        self.age_sum += np.where(use, age, 0) * self.dt
        self.age_max = np.maximum(self.age_max, np.where(use, age, 0) * self.dt)
        self.age_n += use
        self.ticks += 1
        return switched

    def held_inputs(self, alpha: np.ndarray, zeta: np.ndarray) -> HeldInputs:
        """What each receiver uses now: held, or extrapolated (``hold = "extrapolate"``)."""
        E, phi, n = self.E, self.phi, self.n
        used = self.held.copy()
        heard = self.held_stamp >= 0
        if self.net.hold == "extrapolate":
            age = self.k - self.held_stamp
            rx = np.concatenate([self.dst, self.lead_dst])
            stale = np.flatnonzero(heard & (age > 0))
            if stale.size:
                i = rx[stale]
                tau = age[stale] * self.dt
                used[stale, phi:] = extrapolated(used[stale, phi:], alpha[i], zeta[i], tau)
        lead_alpha = np.zeros((n, phi))
        lead_p = np.zeros((n, 3))
        lead_heard = np.zeros(n, dtype=bool)
        L = self.lead_dst
        lead_alpha[L] = used[E:, :phi]
        lead_p[L] = used[E:, phi:]
        lead_heard[L] = heard[E:]
        return HeldInputs(
            np.ascontiguousarray(used[:E, :phi]),
            np.ascontiguousarray(used[:E, phi:]),
            heard[:E].copy(),
            lead_alpha,
            lead_p,
            lead_heard,
        )

    def innovations(
        self, held: HeldInputs, alpha: np.ndarray, phat: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The reference backend's consensus terms from ``held``: the arithmetic of
        :meth:`core.graph.Graph.innovation` with the received values in place of the
        neighbours' (a link not heard yet contributes zero)."""
        ha = np.where(held.heard[:, None], held.alpha, alpha[self.dst])
        hp = np.where(held.heard[:, None], held.p_hat, phat[self.dst])
        la = np.where(held.lead_heard[:, None], held.lead_alpha, alpha)
        lp = np.where(held.lead_heard[:, None], held.lead_p, phat)
        lw = self.graph.lead_w[:, None]
        ia = self.scatter @ (ha - alpha[self.dst]) + lw * (la - alpha)
        ip = self.scatter @ (hp - phat[self.dst]) + lw * (lp - phat)
        return np.asarray(ia), np.asarray(ip)

    # -- what the network did ---------------------------------------------------------------
    def results(self, duration: float) -> tuple[dict[str, tuple], dict[str, object]]:
        """Dataset variables ``name -> (dims, values, attrs)`` and attributes."""
        mb = message_bytes(self.phi)
        rate = self.broadcasts / max(duration, 1e-300)
        inflight = self.sent - self.lost - self.delivered
        mean_age = np.where(self.age_n > 0, self.age_sum / np.maximum(self.age_n, 1), np.nan)
        var = {
            "link_from": (
                ("link",),
                self.link_from,
                {"long_name": "sender (0: the leader)", "units": "1"},
            ),
            "link_to": (("link",), self.link_to, {"long_name": "receiver", "units": "1"}),
            "link_sent": (
                ("link",),
                self.sent,
                {"long_name": "messages sent on the link", "units": "1"},
            ),
            "link_delivered": (
                ("link",),
                self.delivered,
                {"long_name": "messages that arrived", "units": "1"},
            ),
            "link_lost": (("link",), self.lost, {"long_name": "messages lost", "units": "1"}),
            "link_late": (
                ("link",),
                self.late,
                {"long_name": "arrived but older than one already held (never used)", "units": "1"},
            ),
            "link_in_flight": (
                ("link",),
                inflight,
                {"long_name": "still in flight at the end", "units": "1"},
            ),
            "link_age_mean": (
                ("link",),
                mean_age,
                {"long_name": "mean age of the data used", "units": "s"},
            ),
            "link_age_max": (
                ("link",),
                self.age_max,
                {"long_name": "largest age of the data used", "units": "s"},
            ),
            "messages_per_s": (
                ("drone",),
                rate,
                {"long_name": "messages each drone sent (broadcasts)", "units": "s-1"},
            ),
            "bytes_per_s": (
                ("drone",),
                rate * mb,
                {"long_name": "payload bytes each drone sent", "units": "byte s-1"},
            ),
        }
        sent = int(self.sent.sum())
        attrs: dict[str, object] = {
            "network": json.dumps(self.net.to_dict()),
            "network_message_bytes": mb,
            "network_messages_per_s_per_drone": float(rate.mean()) if rate.size else 0.0,
            "network_bytes_per_s_per_drone": float(rate.mean() * mb) if rate.size else 0.0,
            "network_sent": sent,
            "network_lost": int(self.lost.sum()),
            "network_late": int(self.late.sum()),
            "network_delivered_ratio": float(self.delivered.sum() / sent) if sent else 1.0,
        }
        return var, attrs
