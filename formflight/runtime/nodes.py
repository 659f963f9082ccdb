"""The three kinds of node of the distributed swarm, each wired to a transport and a log.

* :class:`DroneNode` -- one :class:`~formflight.runtime.agent.DroneAgent` with its inbox;
  at tick ``k`` it reads its measured state ``x_i(t_k)`` (from the plant) and its inbox,
  sends ``u_i`` to the plant and ``(alpha_i, phat_i)`` for ``t_{k+1}`` to its
  out-neighbours. With the safety filter it filters ``u_i`` first, against the drones it
  senses (its sensed message from the plant: :mod:`~formflight.runtime.sensing`).
* :class:`LeaderNode` -- sends ``(alpha_0, p0(t_{k+1}))`` at tick ``k`` (``p0(t_0)`` before
  the start).
* :class:`PlantNode` -- the true dynamics of all drones
  (:class:`~formflight.runtime.agent.SwarmPlant`: the scenario's plant from
  :mod:`formflight.plants`, with its actuator limits or RotorPy vehicles; each tick it
  logs the commands clipped and the vehicle states). The plant is a process of its own,
  not part of each drone's process, because it stands for the physical drones: a crashed
  or killed controller leaves its drone in the air, the plant keeps integrating it
  (holding the last command for ``hold`` ticks, then zero command), and a restarted
  controller picks up the drone where it is. With the safety filter it also tells each
  drone what it senses (the world knows every true state).

Every input a node uses is chosen by sequence number, so when every message arrives in
time the run is exactly the sampled-data engine's; when one is late the newest older one
is used, and each node logs which one it used (:mod:`~formflight.runtime.records`). The
nodes do not keep time themselves: :mod:`~formflight.runtime.lockstep` ticks them in order
in one process, :mod:`~formflight.runtime.child` against the wall clock.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from ..scenario.model import Scenario
from .agent import DroneAgent, Inbox, LeaderAgent, SwarmPlant
from .messages import (
    PLANT_ID,
    Codec,
    Gate,
    Kind,
    Message,
    Rejection,
    Source,
    control_message,
    drone_message,
)
from .netlayer import SendRules
from .records import (
    LEADER_DTYPE,
    RECEIPT_DTYPE,
    SENT_FIRST,
    SENT_NEXT,
    MemorySink,
    Sink,
    scenario_drone_dtype,
    scenario_plant_dtype,
    write_receipts,
)
from .transport import Transport, control_key, drone_key, leader_key, sensed_key, state_key

if TYPE_CHECKING:  # imported when a filter is flown: it loads scipy's optimize and spatial
    from .sensing import DroneSafety, Sensing

#: Ticks of receipts written at once (0.5 s at 100 Hz).
RECEIPT_BLOCK = 50


class _Receiver:
    """What the drone and the plant nodes share: a gate, an inbox and a receipts log."""

    gate: Gate
    inbox: Inbox
    transport: Transport
    receipts: Sink

    def _listen(
        self,
        codec: Codec,
        sources: list[Source],
        floor: int,
        tick_clock: Callable[[], float | None] | None,
        max_age: int,
        log: Callable[[Rejection], None] | None,
        history: int | None,
        clock: Callable[[], float],
        receipts: Sink | None,
    ) -> None:
        """The gate (``max_age`` in ticks) and the inbox for ``sources``, the receipts log."""
        self.gate = Gate(codec, sources, floor, _tick_clock(tick_clock), max_age, log=log)
        # a pulled transport's samples are taken in by the node's own thread (its pump)
        pump = getattr(self.transport, "pump", None) if getattr(self.transport, "pull", 0) else None
        # a transport with no thread of its own is waited on (its socket) by this thread
        block = getattr(self.transport, "wait", None) if pump is not None else None
        self.inbox = Inbox(self.gate, history, clock, pump, block)
        self.receipts = receipts if receipts is not None else MemorySink(RECEIPT_DTYPE)

    def flush_receipts(self) -> None:
        """The messages accepted since the last flush, to the receipts log."""
        write_receipts(self.receipts, self.inbox.drain_receipts())

    def flush_block(self, k: int) -> None:
        """At every :data:`RECEIPT_BLOCK`-th tick ``k``, :meth:`flush_receipts` (one write
        of a block of receipts instead of two a tick; the node flushes the rest at its end,
        a killed one loses at most a block of them, used only for the link statistics)."""
        if k % RECEIPT_BLOCK == 0:
            self.flush_receipts()


class DroneNode(_Receiver):
    """A drone's controller wired to a transport: inbox, gate, agent, log."""

    def __init__(
        self,
        scenario: Scenario,
        index: int,
        codec: Codec,
        transport: Transport,
        swarm: str,
        *,
        stale_after: int,
        floor: int = 0,
        clock: Callable[[], float] = time.time,
        tick_clock: Callable[[], float | None] | None = None,
        history: int | None = 16,
        ticks: Sink | None = None,
        receipts: Sink | None = None,
        log: Callable[[Rejection], None] | None = None,
    ) -> None:
        self.scenario = scenario
        self.index = index
        self.codec = codec
        self.transport = transport
        self.swarm = swarm
        self.dt = 1.0 / scenario.simulation.rate_hz
        self.stale_after = stale_after
        self.floor = floor
        self.clock = clock
        self.agent = DroneAgent(scenario, index, stale_after)
        self.state_src = (Kind.STATE, PLANT_ID, index)
        self.sensed_src = (Kind.SENSED, PLANT_ID, index)
        #: the safety filter (``[safety] filter``), None without it
        self.safety = self._safety()
        sources = self.agent.sources() + ([self.sensed_src] if self.safety else [])
        self._listen(codec, sources, floor, tick_clock, stale_after, log, history, clock, receipts)
        self.dtype = scenario_drone_dtype(scenario, index)
        self._rec = np.zeros(1, self.dtype)
        self.ticks = ticks if ticks is not None else MemorySink(self.dtype)
        self.last_tick: int | None = None
        #: called as ``on_stale(k, sources, before, after)`` when a link falls silent or is
        #: heard again at tick ``k`` (``sources``: the in-neighbours' ids, then the leader's
        #: 0; ``before``/``after``: their stale flags); None: links not watched
        self.on_stale: Callable[[int, list[int], tuple[bool, ...], tuple[bool, ...]], None] | None
        self.on_stale = None
        self._sources = [*self.agent.neighbours, 0]
        self._stale = (False,) * len(self._sources)
        waking = {state_key(swarm, index), sensed_key(swarm, index)}
        for key in self.keys():  # the drone blocks on its state (and sensed) message
            transport.subscribe(key, self.inbox.deliver, wake=key in waking)

    def keys(self) -> list[str]:
        """The keys this drone subscribes to: in-neighbours, the leader if heard, its state."""
        keys = [drone_key(self.swarm, j) for j in self.agent.neighbours]
        if self.agent.hears_leader:
            keys.append(leader_key(self.swarm))
        keys.append(state_key(self.swarm, self.index))
        if self.safety is not None:
            keys.append(sensed_key(self.swarm, self.index))
        return keys

    def _safety(self) -> DroneSafety | None:
        if self.scenario.safety.filter is None:
            return None
        from .sensing import DroneSafety  # ~0.5 s of imports a process without a filter skips

        compiled = self.agent.solver.pick(lambda g: False, lambda g: True)
        return DroneSafety(self.scenario, self.index, compiled)

    def restart(self) -> None:
        """A fresh controller (a rebooted companion computer): state back to zero."""
        self.agent = DroneAgent(self.scenario, self.index, self.stale_after)
        self.safety = self._safety()
        self.last_tick = None

    def prepare(self) -> None:
        """Form the gains (and load the safety filter's kernels) now, so that the first
        tick is not slower than the others."""
        self.agent.prepare(self.dt)
        if self.safety is not None:
            self.safety.prepare()

    def state(self, k: int, deadline: float | None = None) -> Message | None:
        """The measured state for tick ``k`` (newest with ``seq <= k``); with ``deadline``
        (on the inbox clock), wait until then for the one of tick ``k`` itself."""
        if deadline is None:
            return self.inbox.latest(self.state_src, k)
        return self.inbox.wait_for(self.state_src, k, deadline)

    def sensed(self, k: int, deadline: float | None = None) -> Message | None:
        """What the drone senses at tick ``k`` (its sensed message ``seq = k``, None if
        it has not come); with ``deadline``, wait until then for it."""
        if deadline is not None:
            self.inbox.wait_for(self.sensed_src, k, deadline)
        return self.inbox.exact(self.sensed_src, k)

    def tick(
        self,
        k: int,
        state: Message | None,
        wall: float = 0.0,
        late: float = 0.0,
        force: dict[int, int] | None = None,
        sensed: Message | None = None,
    ) -> bool:
        """Tick ``k`` from measured ``state``; ``False`` (nothing sent) if there is none.
        ``sensed``: what the drone senses at ``k`` (with the safety filter; None: nothing
        came, and the drone brakes)."""
        if state is None:
            return False
        self.inbox.pull()
        self.flush_block(k)
        ag = self.agent
        view = ag.read(self.inbox, k, self.floor, force)
        alpha, phat = ag.alpha.copy(), ag.phat.copy()
        before = ag.refreshes
        model = ag.model
        elapsed = 1 if self.last_tick is None else k - self.last_tick
        self.last_tick = k
        step = elapsed * self.dt
        safety = self.safety
        shield = None
        if safety is not None:

            def shield(u: np.ndarray) -> tuple[np.ndarray, bool]:
                assert safety is not None and state is not None
                return safety.apply(k, state, sensed, u)

        u, msg = ag.step(k * self.dt, step, (state.position, state.velocity), view, shield)
        busy = self.clock() - wall if wall else 0.0
        flags = (*view.stale, view.leader_stale)
        if flags != self._stale:
            if self.on_stale is not None:
                self.on_stale(k, self._sources, self._stale, flags)
            self._stale = flags
        # with a [network] table the first tick also sends the message for t_0 (the
        # engine's first send slot: every drone's initial alpha = 0, phat = 0)
        first = None
        if ag.rules is not None and k == 0 and elapsed == 1 and ag.sends(0, alpha, phat):
            first = drone_message(self.index, 0, alpha, phat)
        sent = ag.sends(msg.seq, msg.alpha, msg.position)
        rec = self._rec  # every field is set below: one record array for every tick
        fields = (  # in the order of records.drone_dtype
            k,
            wall,
            late,
            busy,
            elapsed,
            state.seq,
            view.used,
            -1 if view.leader is None else view.leader.seq,
            flags,
            ag.refreshes != before or model is None,
            (SENT_NEXT if sent else 0) | (SENT_FIRST if first is not None else 0),
            alpha,
            phat,
            u,
            state.position,
            state.velocity,
        )
        if safety is None:
            rec[0] = fields  # one assignment: ~1.5 us, field by field ~9 us
        else:
            r = rec[0]
            for name, value in zip(self.dtype.names or (), fields, strict=False):
                r[name] = value
            safety.record(r)
        self.ticks.write(rec)  # log first: a tick that was logged may not have been sent
        now = self.clock()
        self.transport.publish(
            control_key(self.swarm, self.index),
            self.codec.encode(control_message(self.index, k, u, now)),
        )
        for out in (first, msg if sent else None):
            if out is not None:
                self.transport.publish(
                    drone_key(self.swarm, self.index),
                    self.codec.encode(dataclasses.replace(out, stamp=now)),
                )
        return True


class LeaderNode:
    """The virtual leader wired to a transport."""

    def __init__(
        self,
        scenario: Scenario,
        codec: Codec,
        transport: Transport,
        swarm: str,
        *,
        clock: Callable[[], float] = time.time,
        ticks: Sink | None = None,
    ) -> None:
        self.agent = LeaderAgent(scenario)
        self.codec = codec
        self.transport = transport
        self.key = leader_key(swarm)
        self.dt = 1.0 / scenario.simulation.rate_hz
        self.clock = clock
        self.ticks = ticks if ticks is not None else MemorySink(LEADER_DTYPE)
        self.rules = SendRules(scenario, 0) if scenario.network is not None else None

    def send(self, seq: int, wall: float = 0.0, late: float = 0.0) -> None:
        """Send the message for ``t_seq`` (unless the ``[network]`` send rate or a dropout
        keeps it back; the tick is logged either way)."""
        msg = self.agent.message(seq, self.dt)
        sent = self.rules is None or self.rules.sends(seq, msg.alpha, msg.position)
        self.ticks.write(np.array([(seq, wall, late, sent)], dtype=LEADER_DTYPE))
        if sent:
            self.transport.publish(
                self.key, self.codec.encode(dataclasses.replace(msg, stamp=self.clock()))
            )


class PlantNode(_Receiver):
    """The true dynamics of every drone, fed by the drones' control messages.

    ``hold``: ticks for which the last control of a silent drone is held before the
    command goes to zero.
    """

    def __init__(
        self,
        scenario: Scenario,
        codec: Codec,
        transport: Transport,
        swarm: str,
        *,
        hold: int,
        clock: Callable[[], float] = time.time,
        tick_clock: Callable[[], float | None] | None = None,
        history: int | None = 16,
        ticks: Sink | None = None,
        receipts: Sink | None = None,
        log: Callable[[Rejection], None] | None = None,
    ) -> None:
        self.n = scenario.n_drones
        self.dt = 1.0 / scenario.simulation.rate_hz
        self.model = SwarmPlant(scenario, self.dt)
        self.codec = codec
        self.transport = transport
        self.swarm = swarm
        self.hold = hold
        self.clock = clock
        sources: list[Source] = [(Kind.CONTROL, i, i) for i in range(1, self.n + 1)]
        self._listen(codec, sources, 0, tick_clock, max(hold, 4), log, history, clock, receipts)
        self.dtype = scenario_plant_dtype(scenario)
        self.ticks = ticks if ticks is not None else MemorySink(self.dtype)
        #: what each drone senses, for the safety filter (None without it)
        self.sensing: Sensing | None = None
        if scenario.safety.filter is not None:
            from .sensing import Sensing

            self.sensing = Sensing(scenario)
        for i in range(1, self.n + 1):
            transport.subscribe(control_key(swarm, i), self.inbox.deliver)
        self._state_keys = [state_key(swarm, i) for i in range(1, self.n + 1)]

    def publish_states(self, k: int) -> None:
        """Send every drone its state ``x_i(t_k)`` (and, with the safety filter, then what
        it senses at ``t_k``)."""
        now = self.clock()
        p, v = self.model.p, self.model.v
        x = np.concatenate([p, v], axis=1)  # (N, 6): one array, a read-only row a message
        x.setflags(write=False)
        publish, encode = self.transport.publish, self.codec.encode
        for i, key in enumerate(self._state_keys, start=1):
            publish(key, encode(Message(Kind.STATE, PLANT_ID, i, k, x[i - 1], now)))
        if self.sensing is not None:
            for i, msg in enumerate(self.sensing.messages(k, p, v, now), start=1):
                self.transport.publish(sensed_key(self.swarm, i), self.codec.encode(msg))

    def apply(
        self,
        k: int,
        wall: float = 0.0,
        late: float = 0.0,
        advance: bool = True,
        force: np.ndarray | None = None,
    ) -> None:
        """Apply the controls for tick ``k`` and (``advance``) integrate to ``t_{k+1}``."""
        self.inbox.pull()
        U = np.zeros((self.n, 3))
        applied = np.full(self.n, -1, dtype=np.int64)
        for i in range(1, self.n + 1):
            src = (Kind.CONTROL, i, i)
            if force is not None:
                m = None if force[i - 1] < 0 else self.inbox.exact(src, int(force[i - 1]))
            else:
                m = self.inbox.latest(src, k)
                if m is not None and k - m.seq > self.hold:
                    m = None  # silent too long: zero command
            if m is not None:
                U[i - 1], applied[i - 1] = m.u, m.seq
        rec = np.zeros(1, self.dtype)
        r = rec[0]
        r["tick"], r["wall"], r["late"] = k, wall, late
        r["x"], r["u"], r["applied"] = self.model.x, U, applied
        r["clipped"], r["saturation"] = self.model.clipped, self.model.saturation_fraction
        for name, value in self.model.sample().items():
            r[name] = value
        self.ticks.write(rec)
        self.flush_block(k)
        if advance:
            self.model.step(U)


def _tick_clock(
    f: Callable[[], float | None] | None,
) -> Callable[[], float] | None:
    """The gate's clock in ticks: ``f`` with "not started yet" (``None``) as NaN."""
    if f is None:
        return None

    def clock() -> float:
        v = f()
        return math.nan if v is None else v

    return clock
