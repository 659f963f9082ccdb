"""Lockstep (one process): the exact reference of a distributed run, and its replay.

:func:`run_lockstep` ticks every node in order over an in-process bus with real encoded
messages. With every message on time it is the sampled-data engine's run; with the
:class:`Timing` a wall-clock run recorded (which input every node used at every tick) it
replays that run bit for bit, which separates the effect of timing from everything else.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..scenario.model import Scenario
from .messages import Codec, Message
from .nodes import DroneNode, LeaderNode, PlantNode
from .records import MemorySink
from .transport import InProcessBus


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
    """Per-tick arrays of a lockstep run, and its nodes (for inspection)."""

    t: np.ndarray  # (T+1,)
    x: np.ndarray  # (T+1, N, 6) plant state at each tick
    u: np.ndarray  # (T+1, N, 3) applied by the plant on [t_k, t_{k+1})
    alpha: np.ndarray  # (T+1, N, phi) before each tick (nan: drone not running)
    phat: np.ndarray  # (T+1, N, 3)
    drones: dict[int, DroneNode] = field(default_factory=dict)
    plant: PlantNode | None = None
    #: the plant's records (``records.plant_dtype``: clipped flags, vehicle states, ...)
    plant_records: np.ndarray | None = None

    @property
    def p(self) -> np.ndarray:
        return self.x[..., :3]


#: tick -> drone -> (first tick of a restarted incarnation, the drone's record of the tick)
Schedule = dict[int, dict[int, tuple[bool, np.void]]]


def _schedule(timing: Timing) -> Schedule:
    """The recorded ticks of every drone, by tick."""
    schedule: Schedule = {}
    for i, incs in timing.drones.items():
        for m, inc in enumerate(incs):
            for j, rec in enumerate(inc.ticks):
                schedule.setdefault(int(rec["tick"]), {})[i] = (m > 0 and j == 0, rec)
    return schedule


def _recorded_inputs(
    node: DroneNode, restart: bool, rec: np.void
) -> tuple[Message | None, dict[int, int], Message | None]:
    """The state, the neighbour/leader sequence numbers and (safety filter) the sensed
    message a drone used at a recorded tick (restarting its controller first where the
    recorded drone restarted)."""
    if restart:
        node.restart()
    force = {j: int(s) for j, s in zip(node.agent.neighbours, rec["nb_seq"])}
    if node.agent.hears_leader:
        force[0] = int(rec["leader_seq"])
    sensed = None
    if node.safety is not None and int(rec["sensed_seq"]) >= 0:
        sensed = node.inbox.exact(node.sensed_src, int(rec["sensed_seq"]))
    return node.inbox.exact(node.state_src, int(rec["state_seq"])), force, sensed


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
    schedule = _schedule(timing) if timing is not None else {}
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
                sensed = node.sensed(k) if node.safety is not None else None
            else:
                entry = schedule.get(k, {}).get(i)
                if entry is None:
                    continue
                state, force, sensed = _recorded_inputs(node, *entry)
            alpha[k, i - 1], phat[k, i - 1] = node.agent.alpha, node.agent.phat
            node.tick(k, state, force=force, sensed=sensed)
        forced = None if timing is None else timing.plant_applied[k]
        plant.apply(k, advance=k < n_ticks, force=forced)
    assert isinstance(plant.ticks, MemorySink)
    recs = plant.ticks.array()
    x, u = recs["x"], recs["u"].copy()
    t = np.arange(T) / sc.simulation.rate_hz
    return LockstepResult(t, x, u, alpha, phat, drones, plant, recs)


def warm_up_nodes(scenario: Scenario) -> None:
    """Compile the kernels the node processes of ``scenario`` call (the drones' law, the
    plant), or load them from numba's cache, by one lockstep tick: the node processes
    started afterwards then load them from the cache. Without it, with a cold cache every
    drone process compiles them at once (~10 s of one core each: 25 drones on 2 cores
    were not up within the launcher's 90 s)."""
    run_lockstep(scenario, 1)
