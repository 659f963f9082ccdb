"""Running the nodes of the distributed swarm: per tick, in lockstep, or against the wall clock.

Three kinds of node, each one OS process under :mod:`launcher`:

* :class:`DroneNode` -- one :class:`agent.DroneAgent` with its inbox; at tick ``k`` it reads
  its measured state ``x_i(t_k)`` (from the plant) and its inbox, sends ``u_i`` to the plant
  and ``(alpha_i, phat_i)`` for ``t_{k+1}`` to its out-neighbours.
* :class:`LeaderNode` -- sends ``(alpha_0, p0(t_{k+1}))`` at tick ``k`` (``p0(t_0)`` before
  the start).
* :class:`PlantNode` -- the true dynamics of all drones (:class:`agent.PlantModel`). The
  plant is a process of its own, not part of each drone's process, because it stands for
  the physical drones: a crashed or killed controller leaves its drone in the air, the
  plant keeps integrating it (holding the last command for ``hold`` ticks, then zero
  command), and a restarted controller picks up the drone where it is.

Timing, with ``t_k = epoch + k dt`` on the common wall clock (``time.time``, shared by all
processes of one machine; drones would use a synchronised clock): at phase 0 of period
``k`` the leader sends ``p0(t_{k+1})``; at phase :data:`PLANT_PHASE` the plant applies, for
every drone, the control for tick ``k - 1`` (if that one is late, the newest earlier one
not older than ``hold`` ticks, else a zero command), integrates to ``t_k`` exactly and
sends ``x_i(t_k)``. Drone ``i`` runs
its tick ``k`` at phase :func:`drone_phase` (waiting up to phase :data:`STATE_WAIT` for
``x_i(t_k)``); the drones' phases are staggered over :data:`DRONE_PHASES` only so that,
sharing the cores of one machine, they do not all wake at the same instant. Every input
a node uses is chosen by sequence number, so when every message arrives in time the run is
exactly the sampled-data engine's; when one is late the newest older one is used, and each
node logs which one it used. :func:`run_lockstep` with those logs (``timing``) replays the
run in one process, bit for bit, which separates the effect of timing from everything else.

Every node appends one fixed-size binary record per tick to its log before it sends
anything (one ``write`` system call), and the messages it accepted tick by tick, so a
killed process loses nothing it did.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import json
import math
import os
import pickle
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..scenario.model import Scenario
from .agent import DroneAgent, Inbox, LeaderAgent, PlantModel
from .messages import (
    PLANT_ID,
    Codec,
    Gate,
    Kind,
    Message,
    Rejection,
    control_message,
    state_message,
)
from .transport import (
    InProcessBus,
    Transport,
    control_key,
    drone_key,
    leader_key,
    state_key,
)

#: Phase (fraction of a period) at which the plant applies the controls of the last tick.
PLANT_PHASE = 0.1
#: Range of phases over which the drones' ticks are spread.
DRONE_PHASES = (0.25, 0.55)
#: Latest phase until which a drone waits for its state message of the tick.
STATE_WAIT = 0.95


def drone_phase(index: int, n: int) -> float:
    """Phase of drone ``index`` (1-based) of ``n`` within each period."""
    lo, hi = DRONE_PHASES
    return lo + (hi - lo) * (index - 1) / max(1, n - 1)


#: Environment variable that carries the swarm key (hex) to the child processes.
KEY_ENV = "FORMFLIGHT_SWARM_KEY"

RECEIPT_DTYPE = np.dtype(
    [
        ("kind", "u1"),
        ("sender", "u2"),
        ("subject", "u2"),
        ("seq", "i8"),
        ("stamp", "f8"),
        ("arrival", "f8"),
    ]
)
LEADER_DTYPE = np.dtype([("seq", "i8"), ("wall", "f8"), ("late", "f8")])


def drone_dtype(n_neighbours: int, phi: int) -> np.dtype:
    """One drone tick: when, which inputs (by sequence number), and the values."""
    return np.dtype(
        [
            ("tick", "i8"),
            ("wall", "f8"),  # wall clock at the start of the tick
            ("late", "f8"),  # start minus scheduled start (s)
            ("busy", "f8"),  # time from start to the record (s)
            ("elapsed", "i8"),  # periods since this drone's previous tick (>1: ticks skipped)
            ("state_seq", "i8"),
            ("nb_seq", "i8", (n_neighbours,)),  # -1: never heard
            ("leader_seq", "i8"),  # -1: never heard or does not hear the leader
            ("stale", "?", (n_neighbours + 1,)),  # neighbours, then the leader
            ("refreshed", "?"),
            ("alpha", "f8", (phi,)),  # alpha_i(t_k), before the tick
            ("phat", "f8", (3,)),  # phat_i(t_k), before the tick
            ("u", "f8", (3,)),
            ("p", "f8", (3,)),
            ("v", "f8", (3,)),
        ]
    )


def plant_dtype(n: int) -> np.dtype:
    return np.dtype(
        [
            ("tick", "i8"),
            ("wall", "f8"),
            ("late", "f8"),
            ("x", "f8", (n, 6)),  # x_i(t_k)
            ("u", "f8", (n, 3)),  # applied on [t_k, t_{k+1})
            ("applied", "i8", (n,)),  # seq of the control applied; -1: none (zero command)
        ]
    )


class Sink(Protocol):
    def write(self, rec: np.ndarray) -> None: ...


class MemorySink:
    """Records kept in memory (lockstep runs)."""

    def __init__(self, dtype: np.dtype) -> None:
        self.dtype = dtype
        self.rows: list[np.ndarray] = []

    def write(self, rec: np.ndarray) -> None:
        self.rows.append(rec.copy())

    def array(self) -> np.ndarray:
        return np.concatenate(self.rows) if self.rows else np.zeros(0, self.dtype)


class FileSink:
    """Records appended to a file with one ``write`` system call each (survives SIGKILL)."""

    def __init__(self, path: Path, dtype: np.dtype) -> None:
        self.dtype = dtype
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)

    def write(self, rec: np.ndarray) -> None:
        os.write(self._fd, rec.tobytes())

    def close(self) -> None:
        os.close(self._fd)


def read_records(path: Path, dtype: np.dtype) -> np.ndarray:
    """The whole records in a :class:`FileSink` file (a torn last record is dropped)."""
    raw = path.read_bytes() if path.exists() else b""
    n = len(raw) // dtype.itemsize
    return np.frombuffer(raw[: n * dtype.itemsize], dtype=dtype).copy()


def _receipts(rows: list[tuple[int, int, int, int, float, float]]) -> np.ndarray:
    return np.array(rows, dtype=RECEIPT_DTYPE)


class DroneNode:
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
        self.gate = Gate(
            codec, self.agent.sources(), floor, _tick_clock(tick_clock), stale_after, 2.5, log
        )
        self.inbox = Inbox(self.gate, history, clock)
        self.dtype = drone_dtype(len(self.agent.neighbours), scenario.phi)
        self.ticks = ticks if ticks is not None else MemorySink(self.dtype)
        self.receipts = receipts if receipts is not None else MemorySink(RECEIPT_DTYPE)
        self.state_src = (Kind.STATE, PLANT_ID, index)
        self.last_tick: int | None = None
        for key in self.keys():
            transport.subscribe(key, self.inbox.deliver)

    def keys(self) -> list[str]:
        keys = [drone_key(self.swarm, j) for j in self.agent.neighbours]
        if self.agent.hears_leader:
            keys.append(leader_key(self.swarm))
        keys.append(state_key(self.swarm, self.index))
        return keys

    def restart(self) -> None:
        """A fresh controller (a rebooted companion computer): state back to zero."""
        self.agent = DroneAgent(self.scenario, self.index, self.stale_after)
        self.last_tick = None

    def prepare(self) -> None:
        """Form the gains now, so that the first tick is not slower than the others."""
        self.agent.prepare(self.dt)

    def state(self, k: int, deadline: float | None = None) -> Message | None:
        if deadline is None:
            return self.inbox.latest(self.state_src, k)
        return self.inbox.wait_for(self.state_src, k, deadline)

    def tick(
        self,
        k: int,
        state: Message | None,
        wall: float = 0.0,
        late: float = 0.0,
        force: dict[int, int] | None = None,
    ) -> bool:
        """Tick ``k`` from measured ``state``; ``False`` (nothing sent) if there is none."""
        if state is None:
            return False
        self.flush_receipts()  # what arrived in time for this tick is on disk before the tick
        ag = self.agent
        view = ag.read(self.inbox, k, self.floor, force)
        alpha, phat = ag.alpha.copy(), ag.phat.copy()
        before = ag.refreshes
        model = ag.model
        elapsed = 1 if self.last_tick is None else k - self.last_tick
        self.last_tick = k
        step = elapsed * self.dt
        u, msg = ag.step(k * self.dt, step, (state.position, state.velocity), view)
        rec = np.zeros(1, self.dtype)
        r = rec[0]
        r["tick"], r["wall"], r["late"] = k, wall, late
        r["busy"] = self.clock() - wall if wall else 0.0
        r["elapsed"] = elapsed
        r["state_seq"] = state.seq
        r["nb_seq"] = view.used
        r["leader_seq"] = -1 if view.leader is None else view.leader.seq
        r["stale"] = (*view.stale, view.leader_stale)
        r["refreshed"] = ag.refreshes != before or model is None
        r["alpha"], r["phat"], r["u"] = alpha, phat, u
        r["p"], r["v"] = state.position, state.velocity
        self.ticks.write(rec)  # log first: a tick that was logged may not have been sent
        now = self.clock()
        self.transport.publish(
            control_key(self.swarm, self.index),
            self.codec.encode(control_message(self.index, k, u, now)),
        )
        self.transport.publish(
            drone_key(self.swarm, self.index),
            self.codec.encode(dataclasses.replace(msg, stamp=now)),
        )
        self.flush_receipts()
        return True

    def flush_receipts(self) -> None:
        rows = self.inbox.drain_receipts()
        if rows:
            self.receipts.write(_receipts(rows))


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

    def send(self, seq: int, wall: float = 0.0, late: float = 0.0) -> None:
        """Send the message for ``t_seq``."""
        msg = self.agent.message(seq, self.dt)
        self.ticks.write(np.array([(seq, wall, late)], dtype=LEADER_DTYPE))
        self.transport.publish(
            self.key, self.codec.encode(dataclasses.replace(msg, stamp=self.clock()))
        )


class PlantNode:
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
        self.model = PlantModel(scenario, self.dt)
        self.codec = codec
        self.transport = transport
        self.swarm = swarm
        self.hold = hold
        self.clock = clock
        sources = [(Kind.CONTROL, i, i) for i in range(1, self.n + 1)]
        self.gate = Gate(codec, sources, 0, _tick_clock(tick_clock), max(hold, 4), 2.5, log)
        self.inbox = Inbox(self.gate, history, clock)
        self.dtype = plant_dtype(self.n)
        self.ticks = ticks if ticks is not None else MemorySink(self.dtype)
        self.receipts = receipts if receipts is not None else MemorySink(RECEIPT_DTYPE)
        for i in range(1, self.n + 1):
            transport.subscribe(control_key(swarm, i), self.inbox.deliver)

    def publish_states(self, k: int) -> None:
        now = self.clock()
        p, v = self.model.p, self.model.v
        for i in range(1, self.n + 1):
            self.transport.publish(
                state_key(self.swarm, i),
                self.codec.encode(state_message(i, k, p[i - 1], v[i - 1], now)),
            )

    def apply(
        self,
        k: int,
        wall: float = 0.0,
        late: float = 0.0,
        advance: bool = True,
        force: np.ndarray | None = None,
    ) -> None:
        """Apply the controls for tick ``k`` and (``advance``) integrate to ``t_{k+1}``."""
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
        self.ticks.write(rec)
        self.flush_receipts()
        if advance:
            self.model.step(U)

    def flush_receipts(self) -> None:
        rows = self.inbox.drain_receipts()
        if rows:
            self.receipts.write(_receipts(rows))


def _tick_clock(
    f: Callable[[], float | None] | None,
) -> Callable[[], float] | None:
    if f is None:
        return None

    def clock() -> float:
        v = f()
        return math.nan if v is None else v

    return clock


# ---------------------------------------------------------------------------------------
# Lockstep (one process): the exact reference of a distributed run, and its replay


@dataclass
class Incarnation:
    """One process lifetime of a drone in a recorded run: its tick records."""

    first_tick: int
    ticks: np.ndarray  # drone_dtype records


@dataclass
class Timing:
    """What a wall-clock run recorded about which inputs every node used."""

    drones: dict[int, list[Incarnation]]
    plant_applied: np.ndarray  # (n_ticks + 1, N) seq of the control applied; -1: zero


@dataclass
class LockstepResult:
    t: np.ndarray  # (T+1,)
    x: np.ndarray  # (T+1, N, 6) plant state at each tick
    u: np.ndarray  # (T+1, N, 3) applied by the plant on [t_k, t_{k+1})
    alpha: np.ndarray  # (T+1, N, phi) before each tick (nan: drone not running)
    phat: np.ndarray  # (T+1, N, 3)
    drones: dict[int, DroneNode] = field(default_factory=dict)
    plant: PlantNode | None = None

    @property
    def p(self) -> np.ndarray:
        return self.x[..., :3]


def run_lockstep(
    scenario: Scenario,
    n_ticks: int | None = None,
    *,
    key: bytes | None = None,
    session: int = 1,
    swarm: str = "lockstep",
    timing: Timing | None = None,
    bus: InProcessBus | None = None,
    before_tick: Callable[[int], None] | None = None,
    stale_after: int = 20,
    hold: int = 20,
) -> LockstepResult:
    """All nodes in one process, ticked in order over ``bus`` with real encoded messages.

    Without ``timing`` every message is on time: the run is the sampled-data engine's.
    With ``timing`` every node uses exactly the inputs the recorded run used (and drones
    run only the ticks they ran, restarting where they restarted). ``before_tick(k)``
    runs before tick ``k`` (a test can publish rogue messages on ``bus`` there).
    """
    sc = scenario
    n, phi = sc.n_drones, sc.phi
    if n_ticks is None:
        n_ticks = round(sc.simulation.duration * sc.simulation.rate_hz)
    codec = Codec(key or os.urandom(32), session, n, phi)
    bus = bus or InProcessBus()
    history = None if timing is not None else 16
    plant = PlantNode(sc, codec, bus.endpoint(), swarm, hold=hold, history=history)
    leader = LeaderNode(sc, codec, bus.endpoint(), swarm)
    drones = {
        i: DroneNode(sc, i, codec, bus.endpoint(), swarm, stale_after=stale_after, history=history)
        for i in range(1, n + 1)
    }
    schedule: dict[int, dict[int, tuple[bool, np.void]]] = {}
    if timing is not None:
        for i, incs in timing.drones.items():
            for m, inc in enumerate(incs):
                for j, rec in enumerate(inc.ticks):
                    schedule.setdefault(int(rec["tick"]), {})[i] = (m > 0 and j == 0, rec)
    T = n_ticks + 1
    alpha = np.full((T, n, phi), np.nan)
    phat = np.full((T, n, 3), np.nan)
    leader.send(0)
    for k in range(T):
        if before_tick is not None:
            before_tick(k)
        plant.publish_states(k)
        if k < n_ticks:
            leader.send(k + 1)
        for i, node in drones.items():
            if timing is None:
                state, force = node.state(k), None
            else:
                entry = schedule.get(k, {}).get(i)
                if entry is None:
                    continue
                restart, rec = entry
                if restart:
                    node.restart()
                force = {j: int(s) for j, s in zip(node.agent.neighbours, rec["nb_seq"])}
                if node.agent.hears_leader:
                    force[0] = int(rec["leader_seq"])
                state = node.inbox.exact(node.state_src, int(rec["state_seq"]))
            alpha[k, i - 1], phat[k, i - 1] = node.agent.alpha, node.agent.phat
            node.tick(k, state, force=force)
        forced = None if timing is None else timing.plant_applied[k]
        plant.apply(k, advance=k < n_ticks, force=forced)
    assert isinstance(plant.ticks, MemorySink)
    recs = plant.ticks.array()
    x, u = recs["x"], recs["u"].copy()
    t = np.arange(T) / sc.simulation.rate_hz
    return LockstepResult(t, x, u, alpha, phat, drones, plant)


# ---------------------------------------------------------------------------------------
# Wall clock: the spec shared by the launcher and its children, the loops, the entry point


@dataclass
class RunSpec:
    """Everything a child process needs, except the key (that comes by environment)."""

    session: int
    swarm: str
    n_ticks: int
    rate_hz: float
    ports: dict[str, int]  # "leader", "plant", "drone-<i>"
    run_dir: str
    scenario_file: str
    stale_after: int  # ticks
    hold: int  # ticks
    launcher_pid: int
    key_env: str = KEY_ENV

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(dataclasses.asdict(self), indent=1))

    @classmethod
    def load(cls, path: Path) -> RunSpec:
        return cls(**json.loads(Path(path).read_text()))

    def scenario(self) -> Scenario:
        with open(self.scenario_file, "rb") as fh:
            sc = pickle.load(fh)
        assert isinstance(sc, Scenario)
        return sc


def node_name(role: str, index: int | None = None) -> str:
    return f"drone-{index}" if role == "drone" else role


def connections(scenario: Scenario, role: str, index: int | None) -> tuple[list[str], list[str]]:
    """``(connect_to, accepted_from)``: node names this node dials, and those that dial it.

    A drone dials the nodes it hears (in-neighbours, the leader if it hears it) and the
    plant; the leader and the plant only listen.
    """
    g = scenario.graph
    n = scenario.n_drones
    if role == "leader":
        return [], [f"drone-{i}" for i in range(1, n + 1) if g.adjacency[i, 0] > 0]
    if role == "plant":
        return [], [f"drone-{i}" for i in range(1, n + 1)]
    assert index is not None
    dial = [f"drone-{j}" for j in g.in_neighbours(index)]
    if g.adjacency[index, 0] > 0:
        dial.append("leader")
    dial.append("plant")
    heard_by = [f"drone-{i}" for i in range(1, n + 1) if g.adjacency[i, index] > 0]
    return dial, heard_by


def _sleep_until(t: float, clock: Callable[[], float] = time.time) -> None:
    while True:
        left = t - clock()
        if left <= 0:
            return
        time.sleep(left)


def drone_loop(
    node: DroneNode,
    epoch: float,
    n_ticks: int,
    first: int,
    stop: StopFlag,
    clock: Callable[[], float] = time.time,
) -> None:
    """Tick ``first, first + 1, ...`` on schedule. A drone that has fallen a whole period
    behind (it lost the CPU) skips to the current tick rather than working through stale
    ones: its controller then advances over the longer interval (``elapsed`` in the log)."""
    dt = node.dt
    phase = drone_phase(node.index, node.scenario.n_drones)
    k = first
    while k <= n_ticks:
        if stop.is_set():
            return
        now = math.floor((clock() - epoch) / dt - phase)
        k = max(k, min(now, n_ticks))
        target = epoch + (k + phase) * dt
        _sleep_until(target, clock)
        start = clock()
        state = node.state(k, deadline=epoch + (k + STATE_WAIT) * dt)
        node.tick(k, state, wall=start, late=start - target)
        k += 1


def leader_loop(
    node: LeaderNode,
    epoch: float,
    n_ticks: int,
    stop: StopFlag,
    clock: Callable[[], float] = time.time,
) -> None:
    dt = node.dt
    for k in range(-1, n_ticks):
        if stop.is_set():
            return
        target = epoch + k * dt
        _sleep_until(target, clock)
        now = clock()
        node.send(k + 1, wall=now, late=now - target)


def plant_loop(
    node: PlantNode,
    epoch: float,
    n_ticks: int,
    stop: StopFlag,
    clock: Callable[[], float] = time.time,
) -> None:
    dt = node.dt
    _sleep_until(epoch + PLANT_PHASE * dt, clock)
    node.publish_states(0)
    for k in range(n_ticks + 1):
        if stop.is_set():
            return
        target = epoch + (k + 1 + PLANT_PHASE) * dt  # the controls of tick k are due
        _sleep_until(target, clock)
        now = clock()
        node.apply(k, wall=now, late=now - target, advance=k < n_ticks)
        if k < n_ticks:
            node.publish_states(k + 1)


class StopFlag:
    """A stop request that a signal handler may set: no lock is ever taken (a handler that
    takes a lock the interrupted main thread holds would deadlock it)."""

    def __init__(self) -> None:
        self._flag = False

    def set(self) -> None:
        self._flag = True

    def is_set(self) -> bool:
        return self._flag


def _die_with_parent(spec: RunSpec) -> None:
    """Ask the kernel for SIGTERM when the launcher dies (Linux); else rely on the pipe."""
    try:
        libc = ctypes.CDLL(None)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != spec.launcher_pid:  # it died before we got here
        _orphan_cleanup(spec)
        os._exit(3)


class _RejectionLog:
    """Every refused message to stderr, the first 20 per reason in full, then 1 in 100."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.count: dict[str, int] = {}

    def __call__(self, rej: Rejection) -> None:
        c = self.count.get(rej.reason, 0) + 1
        self.count[rej.reason] = c
        if c <= 20 or c % 100 == 0:
            print(
                f"[{self.name}] rejected #{c} ({rej.reason}) claimed sender "
                f"{rej.sender}: {rej.detail}",
                file=sys.stderr,
                flush=True,
            )


def child_main(argv: Sequence[str] | None = None) -> int:
    """Entry point of a node process: ``python -m formflight.runtime.nodes ROLE SPEC [...]``.

    Protocol with the launcher (stdin/stdout pipes): the child prints ``READY`` once its
    links are up, reads ``START <epoch>``, runs, prints ``DONE``. With ``--standby`` (a
    pre-imported interpreter kept for a restart, like a fork server) it first prints
    ``STANDBY`` and waits for ``GO <floor>``. End of stdin (the launcher is gone) or
    SIGTERM/SIGINT stops it at the next tick.
    """
    born = time.time()
    ap = argparse.ArgumentParser(prog="formflight.runtime.nodes")
    ap.add_argument("role", choices=["drone", "leader", "plant"])
    ap.add_argument("spec", type=Path)
    ap.add_argument("--index", type=int, default=None)
    ap.add_argument("--incarnation", type=int, default=0)
    ap.add_argument("--floor", type=int, default=0)
    ap.add_argument("--standby", action="store_true")
    args = ap.parse_args(argv)
    spec = RunSpec.load(args.spec)
    _die_with_parent(spec)
    stop = StopFlag()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    key_hex = os.environ.pop(spec.key_env, None)
    if not key_hex:
        print(f"no swarm key in ${spec.key_env}", file=sys.stderr)
        return 2
    key = bytes.fromhex(key_hex)
    epoch_box: list[float] = []
    floor_box: list[int] = []
    started = threading.Event()
    go = threading.Event()

    def lifeline() -> None:
        for line in sys.stdin:
            if line.startswith("GO "):
                floor_box.append(int(line.split()[1]))
                go.set()
            elif line.startswith("START "):
                epoch_box.append(float(line.split()[1]))
                started.set()
        stop.set()  # the launcher closed the pipe or died
        started.set()
        go.set()
        time.sleep(5.0)
        _orphan_cleanup(spec)
        os._exit(4)  # the main loop did not stop by itself

    threading.Thread(target=lifeline, daemon=True).start()
    if args.standby:
        import zenoh  # noqa: F401  (imported now, so that a restart is quick)

        _say("STANDBY")
        while not go.wait(0.5):
            if stop.is_set():
                return 0
        if stop.is_set() or not floor_box:
            return 0
        args.floor = floor_box[0]
        born = time.time()
        os.environ["FORMFLIGHT_SPAWNED"] = repr(born)

    sc = spec.scenario()
    name = node_name(args.role, args.index)
    dial, heard_by = connections(sc, args.role, args.index)
    from .transport import ZenohTransport

    transport = ZenohTransport(spec.ports[name], [spec.ports[d] for d in dial])
    codec = Codec(key, spec.session, sc.n_drones, sc.phi)
    run_dir = Path(spec.run_dir)
    stem = f"{run_dir / name}.{args.incarnation}"
    dt = spec.dt

    def tick_clock() -> float | None:
        return (time.time() - epoch_box[0]) / dt if epoch_box else None

    log = _RejectionLog(name)
    node: DroneNode | LeaderNode | PlantNode
    sinks: list[FileSink] = []
    matched: list[str] = []
    if args.role == "drone":
        assert args.index is not None
        tmp = DroneAgent(sc, args.index)
        ticks = FileSink(Path(f"{stem}.ticks"), drone_dtype(len(tmp.neighbours), sc.phi))
        recv = FileSink(Path(f"{stem}.recv"), RECEIPT_DTYPE)
        sinks += [ticks, recv]
        node = DroneNode(
            sc,
            args.index,
            codec,
            transport,
            spec.swarm,
            stale_after=spec.stale_after,
            floor=args.floor,
            tick_clock=tick_clock,
            ticks=ticks,
            receipts=recv,
            log=log,
        )
        node.prepare()
        matched.append(control_key(spec.swarm, args.index))
        if heard_by:
            matched.append(drone_key(spec.swarm, args.index))
    elif args.role == "leader":
        ticks = FileSink(Path(f"{stem}.ticks"), LEADER_DTYPE)
        sinks.append(ticks)
        node = LeaderNode(sc, codec, transport, spec.swarm, ticks=ticks)
        matched.append(leader_key(spec.swarm))
    else:
        ticks = FileSink(Path(f"{stem}.ticks"), plant_dtype(sc.n_drones))
        recv = FileSink(Path(f"{stem}.recv"), RECEIPT_DTYPE)
        sinks += [ticks, recv]
        node = PlantNode(
            sc,
            codec,
            transport,
            spec.swarm,
            hold=spec.hold,
            tick_clock=tick_clock,
            ticks=ticks,
            receipts=recv,
            log=log,
        )
        matched += [state_key(spec.swarm, i) for i in range(1, sc.n_drones + 1)]
    meta: dict[str, Any] = {
        "role": args.role,
        "index": args.index,
        "incarnation": args.incarnation,
        "floor": args.floor,
        "pid": os.getpid(),
    }
    opened = time.time()
    ok = transport.wait_links(len(dial) + len(heard_by), matched, timeout=20.0, stop=stop.is_set)
    if not ok and not stop.is_set():
        print(f"[{name}] not every link is up; starting anyway", file=sys.stderr, flush=True)
    spawned = float(os.environ.get("FORMFLIGHT_SPAWNED", born))
    print(
        f"[{name}] pid {os.getpid()}: started {born - spawned:.2f} s after spawn, session "
        f"open {opened - born:.2f} s later, links up {time.time() - opened:.2f} s later "
        f"({transport.peers()} peers)",
        file=sys.stderr,
        flush=True,
    )
    _say("READY")
    while not started.wait(0.1) and not stop.is_set():
        pass
    try:
        if epoch_box and not stop.is_set():
            epoch = epoch_box[0]
            n_ticks = spec.n_ticks
            if isinstance(node, DroneNode):
                first = 0
                if args.incarnation > 0:  # rejoin two periods from now
                    first = max(0, math.ceil((time.time() - epoch) / dt) + 2)
                meta["first_tick"] = first
                drone_loop(node, epoch, n_ticks, first, stop)
            elif isinstance(node, LeaderNode):
                leader_loop(node, epoch, n_ticks, stop)
            else:
                plant_loop(node, epoch, n_ticks, stop)
    finally:
        if isinstance(node, DroneNode | PlantNode):
            time.sleep(min(0.2, 5 * dt))  # let the last messages in, for the statistics
            node.flush_receipts()
        gate = getattr(node, "gate", None)
        if gate is not None:
            meta["rejected"] = dict(gate.rejected)
            meta["rejected_from"] = [[s, r, c] for (s, r), c in gate.rejected_from.items()]
        if isinstance(node, DroneNode):
            meta["refreshes"] = node.agent.refreshes
        meta["stopped"] = stop.is_set()
        tmp_meta = Path(f"{stem}.json.part")
        tmp_meta.write_text(json.dumps(meta))
        os.replace(tmp_meta, Path(f"{stem}.json"))
        for s in sinks:
            s.close()
        transport.close()
    _say("DONE")
    _orphan_cleanup(spec)
    return 0


def _say(line: str) -> None:
    """A line to the launcher; if it is gone, stdout goes to /dev/null (no error at exit)."""
    try:
        print(line, flush=True)
    except (BrokenPipeError, OSError, ValueError):
        with contextlib.suppress(OSError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())


def _orphan_cleanup(spec: RunSpec) -> None:
    """If the launcher died (this process was re-parented), remove the run folder: nobody
    will gather it, and a crashed launcher must not leave files behind."""
    if os.getppid() != spec.launcher_pid:
        import shutil

        shutil.rmtree(spec.run_dir, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(child_main())
