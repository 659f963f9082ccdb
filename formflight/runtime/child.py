"""A node process of a distributed run: ``python -m formflight.runtime.child ROLE SPEC ...``.

Timing, with ``t_k = epoch + k dt`` on the common wall clock (``time.time``, shared by all
processes of one machine; drones would use a synchronised clock): at phase 0 of period
``k`` the leader sends ``p0(t_{k+1})``; at phase :data:`~.loops.PLANT_PHASE` the plant applies, for
every drone, the control for tick ``k - 1`` (if that one is late, the newest earlier one
not older than ``hold`` ticks, else a zero command), integrates to ``t_k`` exactly and
sends ``x_i(t_k)``. Drone ``i`` runs its tick ``k`` at phase :func:`~.loops.drone_phase` (waiting
up to phase :data:`~.loops.STATE_WAIT` for ``x_i(t_k)``); the drones' phases are staggered over
:data:`~.loops.DRONE_PHASES` only so that, sharing the cores of one machine, they do not all wake
at the same instant.

Protocol with the launcher (stdin/stdout pipes): the child prints ``READY <zenoh id>`` once
its links are up, reads ``START <epoch>``, runs, prints ``DONE``. With ``--standby`` (a pre-imported
interpreter kept for a restart, like a fork server) it first prints ``STANDBY`` and waits
for ``GO <floor>``. End of stdin (the launcher is gone) or SIGTERM/SIGINT stops it at the
next tick; the run folder of a launcher that died is its janitor's (:mod:`.janitor`).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import gc
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..blas import numerics, numerics_differ, single_threaded
from ..results.output import AtomicFile
from ..scenario.model import Scenario
from .lean import LeanDrone, lean_drone
from .loops import StopFlag, drone_loop, leader_loop, plant_loop
from .messages import Codec, Rejection
from .node_transport import NodeTransport, open_transport
from .nodes import DroneNode, LeaderNode, PlantNode
from .records import (
    LEADER_DTYPE,
    RECEIPT_DTYPE,
    FileSink,
    scenario_drone_dtype,
    scenario_plant_dtype,
)
from .spec import FORK_SERVER_ENV, SPAWNED_ENV, RunSpec, node_keys, node_name

#: Exit status of a node stopped before the end because its launcher went away.
EXIT_ORPHANED = 4

Node = DroneNode | LeaderNode | PlantNode


# ---------------------------------------------------------------------------------------
# The launcher link: its commands on stdin, our lines on stdout, dying with it


class Lifeline:
    """The launcher's commands on stdin, read by a daemon thread.

    ``START <epoch>`` sets :attr:`epoch`, ``GO <floor>`` sets :attr:`floor` (the first of
    each counts). End of stdin (the launcher closed the pipe or died) stops the node; if
    the main loop has not ended 5 s later, the process cleans up and exits by itself.
    """

    def __init__(self, spec: RunSpec, stop: StopFlag) -> None:
        self.spec = spec
        self.stop = stop
        self.epoch: float | None = None
        self.floor: int | None = None
        self.started = threading.Event()
        self.go = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in sys.stdin:
            if line.startswith("GO "):
                if self.floor is None:
                    self.floor = int(line.split()[1])
                self.go.set()
            elif line.startswith("START "):
                if self.epoch is None:
                    self.epoch = float(line.split()[1])
                self.started.set()
        self.stop.set("launcher gone")
        self.started.set()
        self.go.set()
        time.sleep(5.0)
        os._exit(EXIT_ORPHANED)  # the main loop did not stop by itself


# not ``__name__``: run as ``python -m``, this module is ``__main__``, outside the
# "formflight" logger that :func:`_log_to_stderr` gives a handler
log = logging.getLogger("formflight.runtime.child")


def _log_to_stderr() -> None:
    """A node's diagnostics (rejected messages, link set-up) as plain lines on its stderr,
    which the launcher keeps as the node's log file (this process is the application)."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    logger = logging.getLogger("formflight")
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)


def _say(line: str) -> None:
    """A line to the launcher; if it is gone, stdout goes to /dev/null (no error at exit)."""
    try:
        print(line, flush=True)
    except (BrokenPipeError, OSError, ValueError):
        with contextlib.suppress(OSError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())


def _parent_alive(spec: RunSpec) -> bool:
    """Whether this process's parent is still the launcher, or the launcher's fork server
    (:mod:`.forkserver`) that forked it."""
    return os.getppid() in (spec.launcher_pid, int(os.environ.get(FORK_SERVER_ENV, -1)))


def _die_with_parent(spec: RunSpec) -> None:
    """Ask the kernel for SIGTERM when the launcher dies (Linux); else rely on the pipe."""
    try:
        libc = ctypes.CDLL(None)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if not _parent_alive(spec):  # it died before we got here (its janitor has the folder)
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
            log.warning(
                "[%s] rejected #%d (%s) claimed sender %s: %s",
                self.name,
                c,
                rej.reason,
                rej.sender,
                rej.detail,
            )


# ---------------------------------------------------------------------------------------
# Building the node: its transport, codec, logs


@dataclass
class _Wiring:
    """What a node of this process is built from."""

    sc: Scenario
    spec: RunSpec
    codec: Codec
    transport: NodeTransport
    stem: str  # path of this incarnation's logs without the suffix
    tick_clock: Callable[[], float | None]
    log: _RejectionLog
    #: a drone's compiled period (:mod:`.lean`), None: the Python loop flies it
    lean: LeanDrone | None = None

    def sink(self, suffix: str, dtype: np.dtype) -> FileSink:
        return FileSink(Path(f"{self.stem}.{suffix}"), dtype)


def _leader(w: _Wiring) -> tuple[LeaderNode, list[FileSink]]:
    ticks = w.sink("ticks", LEADER_DTYPE)
    return LeaderNode(w.sc, w.codec, w.transport, w.spec.swarm, ticks=ticks), [ticks]


def _plant(w: _Wiring) -> tuple[PlantNode, list[FileSink]]:
    ticks = w.sink("ticks", scenario_plant_dtype(w.sc))
    recv = w.sink("recv", RECEIPT_DTYPE)
    node = PlantNode(
        w.sc,
        w.codec,
        w.transport,
        w.spec.swarm,
        hold=w.spec.hold,
        tick_clock=w.tick_clock,
        ticks=ticks,
        receipts=recv,
        log=w.log,
    )
    return node, [ticks, recv]


def _drone(w: _Wiring, index: int, floor: int) -> tuple[DroneNode, list[FileSink]]:
    ticks = w.sink("ticks", scenario_drone_dtype(w.sc, index))
    recv = w.sink("recv", RECEIPT_DTYPE)
    node = DroneNode(
        w.sc,
        index,
        w.codec,
        w.transport,
        w.spec.swarm,
        stale_after=w.spec.stale_after,
        floor=floor,
        tick_clock=w.tick_clock,
        ticks=ticks,
        receipts=recv,
        log=w.log,
    )
    node.on_stale = _say_links
    node.prepare()
    w.lean = lean_drone(node)
    return node, [ticks, recv]


def _say_links(
    k: int, sources: list[int], before: tuple[bool, ...], after: tuple[bool, ...]
) -> None:
    """``LINK <tick> <sender> <1: silent, 0: heard again>`` to the launcher, per change."""
    for src, was, now in zip(sources, before, after, strict=True):
        if was != now:
            _say(f"LINK {k} {src} {int(now)}")


# ---------------------------------------------------------------------------------------
# The entry point


def _arguments(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="formflight.runtime.child")
    ap.add_argument("role", choices=["drone", "leader", "plant"])
    ap.add_argument("spec", type=Path)
    ap.add_argument("--index", type=int, default=None)
    ap.add_argument("--incarnation", type=int, default=0)
    ap.add_argument("--floor", type=int, default=0)
    ap.add_argument("--standby", action="store_true")
    ap.add_argument("--key-fd", type=int, default=None)
    return ap.parse_args(argv)


def _stand_by(life: Lifeline, stop: StopFlag) -> int | None:
    """Wait, pre-imported, for ``GO <floor>``; the floor, or ``None`` if told to stop."""
    import zenoh  # noqa: F401  (imported now, so that a restart is quick)

    _say("STANDBY")
    while not life.go.wait(0.5):
        if stop.is_set():
            return None
    if stop.is_set():
        return None
    return life.floor


def _connect(
    transport: NodeTransport,
    name: str,
    n_links: int,
    matched: list[str],
    stop: StopFlag,
    timeout: float,
    startup: dict[str, float],
) -> None:
    """Wait (up to ``timeout`` s) until the links are up and the peers subscribed to
    ``matched``; log where the start-up went (``startup``: s per step, ``links`` added)."""
    opened = time.time()
    ok = transport.wait_links(n_links, matched, timeout=timeout, stop=stop.is_set)
    if not ok and not stop.is_set():
        log.warning("[%s] not every link is up; starting anyway", name)
    startup["links"] = time.time() - opened
    log.info(
        "[%s] pid %d: started %.2f s after spawn (interpreter, imports), session open in "
        "%.2f s, node built in %.2f s, links up %.2f s later (%d peers)",
        name,
        os.getpid(),
        startup["spawn"],
        startup["session"],
        startup["node"],
        startup["links"],
        transport.peers(),
    )


def _fly(
    node: Node,
    w: _Wiring,
    epoch: float,
    incarnation: int,
    stop: StopFlag,
    meta: dict[str, Any],
) -> None:
    """The node's loop from ``epoch``; a restarted drone rejoins two periods from now."""
    spec = w.spec
    if isinstance(node, DroneNode):
        first = 0
        if incarnation > 0:
            first = max(0, math.ceil((time.time() - epoch) / spec.dt) + 2)
        meta["first_tick"] = first
        meta["loop"] = "python" if w.lean is None else "lean"
        if w.lean is not None:
            w.lean.fly(epoch, spec.n_ticks, first, stop)
        else:
            drone_loop(node, epoch, spec.n_ticks, first, stop)
    elif isinstance(node, LeaderNode):
        leader_loop(node, epoch, spec.n_ticks, stop)
    else:
        plant_loop(node, epoch, spec.n_ticks, stop)


def _finish(
    node: Node, w: _Wiring, sinks: list[FileSink], stop: StopFlag, meta: dict[str, Any]
) -> None:
    """Last receipts, the metadata file (atomically), the logs and the transport closed."""
    if isinstance(node, DroneNode | PlantNode):
        time.sleep(min(0.2, 5 * w.spec.dt))  # let the last messages in, for the statistics
        node.flush_receipts()
        meta["rejected"] = dict(node.gate.rejected)
        meta["rejected_from"] = [[s, r, c] for (s, r), c in node.gate.rejected_from.items()]
    if isinstance(node, DroneNode):
        meta["refreshes"] = node.agent.refreshes
    meta["stopped"] = stop.is_set()
    with AtomicFile(f"{w.stem}.json") as tmp:
        tmp.write_text(json.dumps(meta))
    for s in sinks:
        s.close()
    w.transport.close()


def _run(
    args: argparse.Namespace, spec: RunSpec, key: bytes, life: Lifeline, stop: StopFlag, born: float
) -> bool:
    """Build the node, report ``READY``, fly from the launcher's epoch, write the metadata;
    whether the node flew to the end (not stopped on the way)."""
    sc = spec.scenario()
    name = node_name(args.role, args.index)
    startup = {"spawn": born - float(os.environ.get(SPAWNED_ENV, born))}
    t = time.time()
    transport, n_links = open_transport(spec, sc, args.role, args.index, key)
    startup["session"] = time.time() - t

    def tick_clock() -> float | None:
        epoch = life.epoch
        return None if epoch is None else (time.time() - epoch) / spec.dt

    w = _Wiring(
        sc,
        spec,
        Codec(key, spec.session, sc.n_drones, sc.phi),
        transport,
        f"{Path(spec.run_dir) / name}.{args.incarnation}",
        tick_clock,
        _RejectionLog(name),
    )
    node: Node
    sinks: list[FileSink]
    t = time.time()
    if args.role == "leader":
        node, sinks = _leader(w)
    elif args.role == "plant":
        node, sinks = _plant(w)
    else:
        node, sinks = _drone(w, args.index, args.floor)
    startup["node"] = time.time() - t
    meta: dict[str, Any] = {
        "role": args.role,
        "index": args.index,
        "incarnation": args.incarnation,
        "floor": args.floor,
        "pid": os.getpid(),
        "startup_s": startup,
    }
    matched = node_keys(sc, spec.swarm, args.role, args.index)[1]
    _connect(transport, name, n_links, matched, stop, spec.link_timeout, startup)
    # everything built so far (modules, numba's dispatchers, the node) lives to the end:
    # out of the collector's way, a full collection in the flight takes well under a
    # millisecond instead of ~40 ms (126,000 objects: four periods at 100 Hz)
    gc.collect()
    gc.freeze()
    _say(f"READY {transport.zid()}")
    while not life.started.wait(0.1) and not stop.is_set():
        pass
    completed = False
    try:
        if life.epoch is not None and not stop.is_set():
            _fly(node, w, life.epoch, args.incarnation, stop, meta)
            completed = not stop.is_set()
    finally:
        meta["completed"] = completed
        meta["stop_reason"] = stop.reason
        _finish(node, w, sinks, stop, meta)
    return completed


#: Nice value of the plant and the leader where the system allows raising priority.
WORLD_NICE = -5


def _ahead_of_the_drones() -> None:
    """The plant (the physical drones) and the leader (a reference trajectory) are not
    computers competing for a core in a real swarm: sharing one machine with the drone
    processes, they ask for a higher priority (``WORLD_NICE``), so that a scheduler short
    of CPU delays a drone's tick rather than the states every drone waits for. Where that
    is not allowed (not root, no ``CAP_SYS_NICE``) nothing changes."""
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, 0, WORLD_NICE)


def _read_key(fd: int | None) -> bytes | None:
    """The key (hex) from the pipe the launcher left open as ``fd``, which is then closed."""
    if fd is None:
        return None
    chunks = []
    try:
        while chunk := os.read(fd, 4096):
            chunks.append(chunk)
    except OSError:
        return None
    finally:
        with contextlib.suppress(OSError):
            os.close(fd)
    try:
        key = bytes.fromhex(b"".join(chunks).decode("ascii"))
    except ValueError:
        return None
    return key or None


def child_main(argv: Sequence[str] | None = None) -> int:
    """Entry point of a node process: ``python -m formflight.runtime.child ROLE SPEC [...]``.

    ``ROLE`` is ``drone`` (with ``--index``), ``leader`` or ``plant``; ``SPEC`` the run
    spec the launcher wrote; ``--key-fd N`` the inherited pipe with the swarm key. The exit
    status is 0 once the node has flown to the end (it then prints ``DONE``); a node
    stopped before the end prints ``STOPPED <cause>`` and exits with ``128 + signal`` (or
    :data:`EXIT_ORPHANED` when its launcher went away); 2 without a key.
    """
    born = time.time()
    _log_to_stderr()
    args = _arguments(argv)
    spec = RunSpec.load(args.spec)
    _die_with_parent(spec)
    stop = StopFlag()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set(signal.Signals(signum).name, signum)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    key = _read_key(args.key_fd)
    if key is None:
        log.error("no swarm key on the inherited pipe (--key-fd)")
        return 2
    differ = numerics_differ(numerics(), spec.numerics)
    if differ:
        log.error(
            "this node's numerics differ from its launcher's (%s): an environment variable "
            "that selects them did not reach it; it would not compute the launcher's numbers",
            "; ".join(differ),
        )
        return 2
    life = Lifeline(spec, stop)
    completed = False
    go = True
    if args.standby:
        floor = _stand_by(life, stop)
        go = floor is not None
        if floor is not None:
            args.floor = floor
            born = time.time()
            os.environ[SPAWNED_ENV] = repr(born)
    if go:
        if args.role != "drone":
            _ahead_of_the_drones()
        with single_threaded():
            completed = _run(args, spec, key, life, stop, born)
    if completed:
        _say("DONE")
        return 0
    _say(f"STOPPED {stop.reason or 'unknown'}")
    return EXIT_ORPHANED if stop.signum is None else 128 + stop.signum


if __name__ == "__main__":
    sys.exit(child_main())
