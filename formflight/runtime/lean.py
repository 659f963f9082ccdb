"""The lean drone process: a drone node's whole period compiled (:mod:`..kernels.lean`).

:func:`lean_reason` says whether a :class:`~.nodes.DroneNode` can fly so: over UDP
(:mod:`.datagram`), with the compiled gains backend, without the ``[network]`` model, the
safety filter, a show's moving slots or conditional integration (those stay in Python),
and with OpenSSL's ``libcrypto`` shared. :class:`LeanDrone` then runs what
:func:`.loops.drone_loop` and :meth:`.nodes.DroneNode.tick` do, one compiled call a period:
the same sleep to the drone's phase, wait for its state, message checks and gate, inbox
(newest ``seq <= k`` per source, 16 deep), law (:func:`kernels.drone.drone_step` on the
arrays of the agent's :class:`~.compiled_tick.CompiledTick`), tick record (the same bytes,
written before anything is sent) and messages (the same bytes but the stamps). The Python
side keeps what is rare: a gain refresh (:meth:`DroneAgent._refresh`, the engine's rule),
the refused messages' log and counts (the gate's words, :func:`.messages.gate_refusal`),
the links' silences (``on_stale``), the receipts log, signals and the stop flag.
``tests/test_lean.py`` flies the two side by side on loopback, tick by tick.
"""

from __future__ import annotations

import logging
import os
import socket
import time
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..kernels import lean as kl
from ..kernels import wire
from ..scenario.model import Scenario
from .datagram import DatagramTransport
from .loops import STATE_WAIT, StopFlag, drone_phase
from .messages import Codec, Kind, MessageError, gate_refusal
from .nodes import RECEIPT_BLOCK, DroneNode
from .records import RECEIPT_DTYPE, FileSink, scenario_drone_dtype
from .transport import control_key, drone_key

log = logging.getLogger(__name__)

#: Accepted messages held between drains of the receipts log.
RECEIPTS_HELD = 4096
#: Refused messages held within one period (beyond: counted, their words lost).
REFUSALS_HELD = 256
#: Messages kept per source (the Python inbox's ``history``).
HISTORY = 16
#: Ticks flown per compiled call at most (the stop flag is read between calls: 0.1 s
#: at 100 Hz; a signal interrupts the call at once).
CHUNK = 10


def lean_reason(node: DroneNode) -> str | None:
    """Why ``node`` cannot fly the lean period (None: it can)."""
    ag = node.agent
    why = scenario_reason(node.scenario)
    if why is not None:
        return why
    if not isinstance(node.transport, DatagramTransport):
        return "its transport is not UDP"
    if not isinstance(node.ticks, FileSink):
        return "its tick log is not a file"
    if ag._compiled is None:  # (scenario_reason's riccati: the agent's own solver)
        return 'riccati = "reference" (the law in numpy)'
    if ag.actuation is not None:
        return "conditional integration"
    if node.inbox.history != HISTORY:
        return f"an inbox {node.inbox.history} deep"
    if node.gate.clock is None:
        return "a gate without a clock"
    if node.clock is not time.time or node.inbox.clock is not time.time:
        return "a clock other than the wall clock"
    if node.last_tick is not None or node.gate.last or node.inbox.receipts:
        return "a node that has heard or ticked already"
    return wire.load()


def scenario_reason(sc: Scenario) -> str | None:
    """Why no drone of ``sc`` can fly the lean period, whatever its node (None: some may;
    :func:`lean_reason` decides per node)."""
    if sc.simulation.riccati != "fast":
        return 'riccati = "reference" (the law in numpy)'
    if sc.network is not None:
        return "the [network] model"
    if sc.safety.filter is not None:
        return "the safety filter"
    if sc.show is not None and sc.show.moving:
        return "a show's moving slots"
    return None


def _address(port: int) -> np.ndarray:
    """``struct sockaddr_in`` of ``127.0.0.1:port`` (16 bytes)."""
    a = np.zeros(16, np.uint8)
    a[0:2] = np.frombuffer(np.uint16(socket.AF_INET).tobytes(), np.uint8)
    a[2:4] = np.frombuffer(int(port).to_bytes(2, "big"), np.uint8)
    a[4:8] = np.frombuffer(socket.inet_aton("127.0.0.1"), np.uint8)
    return a


def _head(key: str) -> np.ndarray:
    """A datagram's head for ``key`` (``runtime.datagram``: its length, then the key)."""
    raw = key.encode("ascii")
    return np.frombuffer(bytes([len(raw)]) + raw, np.uint8).copy()


def _addresses(tr: DatagramTransport, key: str) -> np.ndarray:
    rows = [_address(port) for _, port in tr.addresses(key)]
    return np.array(rows, dtype=np.uint8).reshape(-1, 16)


class LeanDrone:
    """The compiled period of ``node`` (see :func:`lean_reason`), built once its agent
    is prepared (:meth:`DroneNode.prepare`); :meth:`fly` flies it from an epoch."""

    def __init__(self, node: DroneNode) -> None:
        why = lean_reason(node)
        if why is not None:
            raise ValueError(f"drone {node.index} cannot fly the compiled period: {why}")
        self.node = node
        ag, gate, tr = node.agent, node.gate, node.transport
        assert isinstance(tr, DatagramTransport) and isinstance(node.ticks, FileSink)
        ct = ag._compiled
        assert ct is not None and ag.model is not None
        ct.load(ag.alpha, ag.zeta, ag.z)  # the agent's state is now the compiled tick's rows
        ag.alpha, ag.zeta, ag.z = ct.alpha, ct.zeta, ct.z
        sc, phi = node.scenario, ag.phi
        nb = len(ag.neighbours)
        sources = ag.sources()
        subscribed = [k.encode("ascii") for k in node.keys()]
        keys = np.zeros((len(subscribed), 256), np.uint8)
        for i, k in enumerate(subscribed):
            keys[i, : len(k)] = np.frombuffer(k, np.uint8)
        dtype = node.dtype
        self._record = np.zeros(1, dtype)
        conf = np.zeros(14, np.int64)
        conf[kl.MAC] = wire.mac_new(np.frombuffer(node.codec.key, np.uint8).copy())
        if conf[kl.MAC] == 0:
            raise MemoryError("OpenSSL could not make an HMAC context")
        weakref.finalize(self, wire.mac_free, int(conf[kl.MAC]))
        conf[kl.FD], conf[kl.N_DRONES], conf[kl.PHI] = tr.sock.fileno(), sc.n_drones, phi
        conf[kl.INDEX], conf[kl.FLOOR], conf[kl.STALE_AFTER] = (
            node.index,
            gate.floor,
            ag.stale_after,
        )
        conf[kl.N_NEIGHBOURS], conf[kl.HEARS_LEADER] = nb, int(ag.hears_leader)
        conf[kl.LOG_FD] = node.ticks.fileno()
        timing = np.zeros(9)
        timing[kl.DT] = node.dt
        timing[kl.MAX_AGE], timing[kl.MAX_AHEAD] = gate.max_age, gate.max_ahead
        timing[kl.TOL], timing[kl.LEADER_WEIGHT] = ag.tol, ag.leader_weight
        width = max(phi + 3, 6)
        f8 = np.zeros(1)
        self.w = kl.Wire(
            np.array([node.codec.session], dtype=np.uint64),
            conf,
            timing,
            keys,
            np.array([len(k) for k in subscribed], dtype=np.int64),
            np.array([(int(k), s, j) for k, s, j in sources], dtype=np.int64),
            np.full(len(sources), -1, np.int64),
            np.full((len(sources), HISTORY), -1, np.int64),
            np.zeros((len(sources), HISTORY, width)),
            np.zeros(len(sources), np.int64),
            np.zeros((RECEIPTS_HELD, 4), np.int64),
            np.zeros((RECEIPTS_HELD, 2)),
            np.zeros((REFUSALS_HELD, kl.REJ_COLUMNS), np.int64),
            np.zeros((REFUSALS_HELD, 2)),
            np.zeros((REFUSALS_HELD, kl.RAW_KEPT), np.uint8),
            np.zeros(8, np.int64),
            np.zeros(len(wire.REASONS) + 1, np.int64),
            _addresses(tr, control_key(node.swarm, node.index)),
            _addresses(tr, drone_key(node.swarm, node.index)),
            _head(control_key(node.swarm, node.index)),
            _head(drone_key(node.swarm, node.index)),
            np.full(nb + 2, -1, np.int64),
            np.zeros(nb + 1, np.bool_),
            np.zeros(nb + 1, np.bool_),
            np.zeros(3),
            np.zeros((1, phi)),
            self._record.view(np.uint8),
            np.array([dtype.fields[f][1] for f in kl.RECORD_FIELDS], dtype=np.int64),  # type: ignore[index]
            np.zeros(1 << 16, np.uint8),
            np.zeros(256 + 68 + 8 * (phi + 3), np.uint8),
            np.zeros(32, np.uint8),
            np.zeros(6, np.int64),
            np.zeros(max(7 * 1000, phi + 3)),
            np.zeros(phi + 3),
            np.zeros(1, np.int64),
            f8,
            np.zeros(2, np.int64),
            np.zeros(2, np.int32),
        )
        self.law = kl.Law(
            ct.Phi, ct.Gam, ct.K, ct.rows, ct.graph, ct.alpha0, ct.p0, ct.law, ct.u, ct.ia,
            ct.ip, ct.scratch,
        )  # fmt: skip
        self._use(ag.model)
        self._period: Callable[..., int] = kl.period  # bound by :meth:`bind`
        self._run: Callable[..., int] = kl.run
        self.w.timing[kl.PHASE] = drone_phase(node.index, sc.n_drones)
        self.w.timing[kl.STATE_WAIT] = STATE_WAIT
        self.w.conf[kl.LAST_TICK] = -1

    def bind(self) -> None:
        """Load the compiled period and schedule for these arguments' types (from numba's
        cache), so that the first tick is not slower than the others."""
        from ..kernels import bind

        self._period = bind(kl.period, self.w, self.law, 0, 0, 1, 0.01, True, False)
        self._run = bind(kl.run, self.w, self.law, 0, 1)

    def _use(self, model: Any) -> None:
        """The gains of ``model`` into the law's arrays, its ``alpha`` for the moved test,
        the period it is discretised for."""
        ag = self.node.agent
        assert ag._compiled is not None and ag._dt is not None
        ag._compiled.use(model)
        self.w.model_alpha[0] = model.alpha
        self.w.timing[kl.MODEL_DT] = ag._dt

    def _interruptible(self, mode: int, k: int, elapsed: int) -> int:
        """Tick ``k``'s period from ``mode``, resumed after each signal (whose handler ran
        when the call returned): as ``time.sleep`` and ``poll`` resume in the Python loop,
        which reads its stop flag once the tick is done."""
        w, step = self.w, elapsed * self.node.dt
        while True:
            model_ok = step == w.timing[kl.MODEL_DT]
            flags = self._period(w, self.law, mode, k, elapsed, step, model_ok, False)
            if not flags & kl.INTERRUPTED:
                return flags
            mode = kl.FRESH if w.clock[kl.START] < 0 else kl.RESUME

    def _settle(self, flags: int, k: int, elapsed: int) -> int:
        """What the Python side does after tick ``k``'s period returned ``flags``: the gain
        refresh and the rest of the tick (``NEED_MODEL``), the links' silences, the refused
        messages, a full receipts buffer, a failed log."""
        node, ag, w = self.node, self.node.agent, self.w
        if flags & kl.REJECTED:
            self._refusals()
        if flags & kl.RECEIPTS_FULL:
            self.drain_receipts()
        if flags & kl.NO_STATE:
            return flags
        w.conf[kl.LAST_TICK] = k
        if flags & kl.NEED_MODEL:
            before, model = ag.refreshes, ag.model
            step = elapsed * node.dt
            ag._refresh(step)
            if ag.model is not model:
                self._use(ag.model)
            refreshed = ag.refreshes != before
            took = flags & kl.STALE_CHANGED
            flags = took | self._period(w, self.law, kl.ACT, k, elapsed, step, True, refreshed)
        if flags & kl.STALE_CHANGED:
            now = tuple(bool(b) for b in w.stale)
            if node.on_stale is not None:
                node.on_stale(k, node._sources, node._stale, now)
            node._stale = now
        if flags & kl.REJECTED:  # (refused while acting, after a refresh)
            self._refusals()
        if flags & kl.LOG_FAILED:
            raise OSError(int(w.counts[kl.LOG_ERRNO]), f"cannot write {node.ticks.path}")  # type: ignore[attr-defined]
        node.last_tick = k
        return flags

    def tick(self, k: int, target: float, deadline: float, stop: StopFlag) -> bool:
        """Tick ``k`` at ``target`` (wall clock, s), waiting for the state until
        ``deadline`` (the schedule is the caller's; a signal on the way does not cut it
        short, ``stop`` is the caller's to read after); False if there was no state at all
        (nothing done)."""
        w = self.w
        if k % RECEIPT_BLOCK == 0:
            self.drain_receipts()
        last = int(w.conf[kl.LAST_TICK])
        elapsed = 1 if last < 0 else k - last
        w.clock[kl.TARGET], w.clock[kl.DEADLINE] = target, deadline
        flags = self._interruptible(kl.FRESH, k, elapsed)
        return not self._settle(flags, k, elapsed) & kl.NO_STATE

    def drain_receipts(self) -> None:
        """The accepted messages since the last drain to the receipts log, and the
        transport's counts of foreign datagrams and failed sends."""
        w, node = self.w, self.node
        n = int(w.counts[kl.RECEIPTS])
        if n:
            rows = np.empty(n, RECEIPT_DTYPE)
            i, f = w.rcpt_i[:n], w.rcpt_f[:n]
            rows["kind"], rows["sender"], rows["subject"], rows["seq"] = i.T
            rows["stamp"], rows["arrival"] = f.T
            node.receipts.write(rows)
            w.counts[kl.RECEIPTS] = 0
        tr = node.transport
        assert isinstance(tr, DatagramTransport)
        tr.foreign += int(w.counts[kl.FOREIGN])
        tr.send_errors += int(w.counts[kl.SEND_ERRORS])
        w.counts[kl.FOREIGN] = w.counts[kl.SEND_ERRORS] = 0

    def _refusals(self) -> None:
        """The refused messages of this period counted and logged as the gate does."""
        w, gate = self.w, self.node.gate
        for q in range(int(w.counts[kl.REJECTIONS])):
            r = w.rej_i[q]
            reason = wire.REASONS[int(r[0]) - 1]
            sender = None if r[2] < 0 else int(r[2])
            n = int(r[6])
            exc = self._words(reason, bytes(w.rej_raw[q, : min(n, kl.RAW_KEPT)]), n, r, w.rej_f[q])
            gate._refuse(exc, sender, float(w.rej_f[q, 0]))
        for code in np.flatnonzero(w.lost_by):  # beyond REFUSALS_HELD in one period
            reason, lost = wire.REASONS[int(code) - 1], int(w.lost_by[code])
            gate.rejected[reason] += lost
            gate.rejected_from[(None, reason)] += lost
        w.lost_by[:] = 0
        w.counts[kl.REJECTIONS] = w.counts[kl.LOST] = 0

    def _words(self, reason: str, raw: bytes, n: int, r: np.ndarray, f: np.ndarray) -> MessageError:
        """The refusal ``reason`` with the words the Python gate would give it."""
        codec = self.node.codec
        if n > len(raw):
            return MessageError(reason, f"a datagram of {n} bytes")
        try:
            msg = codec.decode(raw)
        except MessageError as exc:
            return exc if exc.reason == reason else MessageError(reason, exc.detail)
        src = (msg.kind, msg.sender, msg.subject)
        last = None if r[7] < 0 else int(r[7])
        refusal = gate_refusal(
            msg, src in self.node.gate.sources, last, int(r[8]), float(f[1]),
            float(self.w.timing[kl.MAX_AGE]), float(self.w.timing[kl.MAX_AHEAD]),
        )  # fmt: skip
        if refusal is None or refusal.reason != reason:
            return MessageError(reason, f"{Kind(msg.kind).name} message from {msg.sender}")
        return refusal

    def start(self, epoch: float) -> None:
        """The run's ``t_0`` (wall clock, s): the gate's clock counts ticks from it."""
        self.w.timing[kl.EPOCH] = epoch

    def fly(self, epoch: float, n_ticks: int, first: int, stop: StopFlag) -> None:
        """:func:`.loops.drone_loop`'s schedule from ``epoch`` (compiled:
        :func:`kernels.lean.run`, up to :data:`CHUNK` ticks a call, each reading ``stop``'s
        cell): tick ``first, first + 1, ...``; a drone a whole period behind skips to the
        current tick. A signal's handler runs once the call returns: at once if it came in
        a sleep or a wait (nearly all of a period), else within :data:`CHUNK` ticks."""
        w, cf = self.w, self.w.conf
        self.start(epoch)
        cf[kl.NEXT] = first
        w.stop[0] = int(stop.is_set())
        stop.cells.append(w.stop)
        try:
            while cf[kl.NEXT] <= n_ticks and not stop.is_set():
                flags = self._run(w, self.law, n_ticks, CHUNK)
                k, elapsed = int(cf[kl.CURRENT]), int(cf[kl.ELAPSED])
                if flags & kl.INTERRUPTED:  # tick k, cut short: done as the Python loop
                    mode = kl.FRESH if w.clock[kl.START] < 0 else kl.RESUME
                    flags = self._interruptible(mode, k, elapsed)
                    cf[kl.NEXT] = k + 1
                elif flags & kl.NEED_MODEL:
                    cf[kl.NEXT] = k + 1
                self._settle(flags, k, elapsed)
                if int(cf[kl.NEXT]) % RECEIPT_BLOCK < CHUNK:
                    self.drain_receipts()
        finally:
            stop.cells.remove(w.stop)
            self.drain_receipts()
            if w.counts[kl.REJECTIONS] or w.counts[kl.LOST]:
                self._refusals()


def warm_lean(sc: Scenario) -> None:
    """Load a drone's lean period of ``sc`` (numba's cache; compiled, said in a line, when
    the cache is cold), if any drone can fly it, so that the node processes started or
    forked afterwards (:mod:`.forkserver`) find it: the compiled code depends on the
    arrays' types only, the same for every drone of every swarm."""
    from ..engines.compile import cache_is_cold, compile_seconds, say

    if scenario_reason(sc) is not None or wire.load() is not None:
        return
    act = sc.actuation
    free = np.ones(sc.n_drones, dtype=bool)  # conditional integration is a drone's own limit
    if act.anti_windup == "conditional" and act.u_max is not None and sc.vehicle is None:
        free = ~np.isfinite(np.asarray(act.u_max, dtype=float))
    if not free.any():
        return
    index = 1 + int(np.argmax(free))
    if cache_is_cold(["lean"]):
        say(
            f"compiling the drone processes' period once (about {compile_seconds(['lean'])} s "
            "on 2 cores); later runs load it from the cache"
        )
    tr = DatagramTransport(0, {})
    sinks = [FileSink(Path(os.devnull), scenario_drone_dtype(sc, index)) for _ in range(2)]
    try:
        codec = Codec(bytes(16), 0, sc.n_drones, sc.phi)
        node = DroneNode(
            sc, index, codec, tr, "warm", stale_after=1, ticks=sinks[0], receipts=sinks[1],
            tick_clock=lambda: 0.0,
        )  # fmt: skip
        node.prepare()
        lean_drone(node)
    finally:
        tr.close()
        for s in sinks:
            s.close()


def lean_drone(node: DroneNode) -> LeanDrone | None:
    """``node``'s lean period, loaded and ready to fly, or None (logged at debug level)
    when it cannot have one (:func:`lean_reason`)."""
    why = lean_reason(node)
    if why is not None:
        log.debug("drone %d flies the Python loop: %s", node.index, why)
        return None
    lean = LeanDrone(node)
    lean.bind()
    return lean
