"""A node's ticks against the wall clock: the phases at which the plant, the drones and
the leader act within each period, the stop flag a signal may set, and the three loops
(:func:`drone_loop`, :func:`leader_loop`, :func:`plant_loop`) a node process runs."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from .nodes import DroneNode, LeaderNode, PlantNode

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


class StopFlag:
    """A stop request that a signal handler may set: no lock is ever taken (a handler that
    takes a lock the interrupted main thread holds would deadlock it). ``reason``: the first
    cause given (a signal's name, or ``launcher gone``); ``signum`` the signal, if any."""

    def __init__(self) -> None:
        self._flag = False
        self.reason: str | None = None
        self.signum: int | None = None
        #: cells set to 1 with the flag (a compiled loop reads one each tick, any thread
        #: may set it: ``runtime.lean``)
        self.cells: list[Any] = []

    def set(self, reason: str | None = None, signum: int | None = None) -> None:
        if self.reason is None and reason is not None:
            self.reason, self.signum = reason, signum
        self._flag = True
        for cell in self.cells:
            cell[0] = 1

    def is_set(self) -> bool:
        return self._flag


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
        deadline = epoch + (k + STATE_WAIT) * dt
        state = node.state(k, deadline=deadline)
        # the safety filter: what it senses at t_k, sent by the plant after the states
        sensed = node.sensed(k, deadline) if node.safety is not None else None
        node.tick(k, state, wall=start, late=start - target, sensed=sensed)
        k += 1


def leader_loop(
    node: LeaderNode,
    epoch: float,
    n_ticks: int,
    stop: StopFlag,
    clock: Callable[[], float] = time.time,
) -> None:
    """Send ``p0(t_{k+1})`` at phase 0 of every period ``k = -1, 0, ...``."""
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
    """Apply the controls of tick ``k`` at phase :data:`PLANT_PHASE` of period ``k + 1``,
    integrate, send the states of ``t_{k+1}``."""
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
