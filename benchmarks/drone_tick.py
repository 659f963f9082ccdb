"""Where a drone process's CPU goes, tick by tick: one real drone node against a feeder.

    python benchmarks/drone_tick.py [--n 25] [--drone I] [--duration 20] [--rate 100]

This process builds drone ``I`` of the benchmark swarm (``_swarms.random_sparse_swarm``,
``--n`` drones; default: the first drone with the most in-neighbours) exactly as a node
process does (:func:`formflight.runtime.child._drone`: a :class:`ZenohTransport` with the
swarm's credentials, the codec and gate, file logs) and flies it with the node process's
own loop (:func:`formflight.runtime.loops.drone_loop`) for ``--duration`` s. A feeder
process (this script with ``--feed``) stands for the rest of the swarm over Zenoh: every
period it sends the leader's and the in-neighbours' messages (``alpha_0`` and ``p_0``:
the consensus the swarm reaches) and, at the plant's phase, the drone's state, and it
subscribes to what the drone sends (so the drone's publishers have a remote subscriber).

Measured: the CPU time of every thread of this process over the flight
(``/proc/self/task/*/stat``: the main thread, Zenoh's threads by name, the others), and,
inside it, the CPU time (``time.thread_time``, on whichever thread runs it) of each part
of the drone's work, by wrapping the node's methods: the wait for the state and the inbox
read, the law (its gain refresh, the compiled tick), the logs, the message encoding, the
HMAC tags (both ways), the publication, and on Zenoh's threads the delivery (decode, gate,
inbox). All figures are us of CPU per tick (inclusive: a part contains the parts indented
under it); ``loop`` is the main thread's CPU outside the tick (the scheduler's sleeps and
wake-ups). The wrappers cost about 1 us per call; they are in the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from _machine import header, load  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")
ZENOH_THREADS = ("app-", "rx-", "tx-", "net-", "acc-")
SWARM = "bench"
SESSION = 7


def _threads() -> dict[str, float]:
    """CPU seconds of this process's threads: ``main``, ``zenoh`` (by name), ``other``."""
    out = {"main": 0.0, "zenoh": 0.0, "other": 0.0}
    me = os.getpid()
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as fh:
                stat = fh.read()
        except OSError:
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        rest = stat[stat.rindex(")") + 2 :].split()
        s = (int(rest[11]) + int(rest[12])) / TICK
        kind = "main" if int(tid) == me else "zenoh" if name.startswith(ZENOH_THREADS) else "other"
        out[kind] += s
    return out


def _rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class Parts:
    """CPU seconds (``time.thread_time``) and calls of each wrapped part."""

    def __init__(self) -> None:
        self.cpu: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self.on = False

    def wrap(self, obj: Any, attr: str, part: str) -> None:
        """Replace ``obj.attr`` by a timed call of it (on the instance)."""
        inner = getattr(obj, attr)
        clock = time.thread_time
        self.cpu.setdefault(part, 0.0)
        self.calls.setdefault(part, 0)

        def timed(*a: Any, **kw: Any) -> Any:
            if not self.on:
                return inner(*a, **kw)
            t = clock()
            try:
                return inner(*a, **kw)
            finally:
                self.cpu[part] += clock() - t
                self.calls[part] += 1

        if isinstance(obj, type):
            setattr(obj, attr, timed)
        else:
            object.__setattr__(obj, attr, timed)  # frozen dataclasses too


def _scenario(n: int, duration: float, rate: float) -> Any:
    from _swarms import random_sparse_swarm

    from formflight.runtime.options import swarm_settings

    return swarm_settings(random_sparse_swarm(n, seed=1), duration, rate)


def _pick(sc: Any) -> int:
    from formflight.runtime.netlayer import in_neighbours

    deg = [len(in_neighbours(sc, i)) for i in range(1, sc.n_drones + 1)]
    return 1 + int(np.argmax(deg))


def feed(args: argparse.Namespace) -> None:
    """The rest of the swarm: leader, in-neighbours and plant messages for drone ``I``."""
    from formflight.runtime.agent import LeaderAgent
    from formflight.runtime.loops import PLANT_PHASE, _sleep_until
    from formflight.runtime.messages import Codec, drone_message, state_message
    from formflight.runtime.netlayer import hears_leader, in_neighbours
    from formflight.runtime.transport import (
        ZenohTransport,
        control_key,
        drone_key,
        leader_key,
        state_key,
        zenoh_credentials,
    )

    key = bytes.fromhex(sys.stdin.readline().strip())
    sc = _scenario(args.n, args.duration, args.rate)
    i = args.drone
    codec = Codec(key, SESSION, sc.n_drones, sc.phi)
    tr: Any
    if args.transport == "udp":
        from formflight.runtime.datagram import DatagramTransport

        feeds = [leader_key(SWARM), state_key(SWARM, i)]
        feeds += [drone_key(SWARM, j) for j in in_neighbours(sc, i)]
        tr = DatagramTransport(args.port, {k: [args.drone_port] for k in feeds})
    else:
        tr = ZenohTransport(args.port, [], credentials=zenoh_credentials(key, SESSION))
    got = {"control": 0, "drone": 0}

    def count(kind: str) -> Callable[[str, bytes], None]:
        def cb(k: str, data: bytes) -> None:
            got[kind] += 1

        return cb

    tr.subscribe(control_key(SWARM, i), count("control"))
    tr.subscribe(drone_key(SWARM, i), count("drone"))
    leader = LeaderAgent(sc)
    nbs = in_neighbours(sc, i)
    hears = hears_leader(sc, i)
    print("READY", flush=True)
    epoch = float(sys.stdin.readline().split()[1])
    dt = 1.0 / args.rate
    n_ticks = round(args.duration * args.rate)
    form = np.asarray(sc.formation)
    pump = getattr(tr, "pump", None) if args.transport == "udp" else None
    for k in range(-1, n_ticks + 1):
        _sleep_until(epoch + k * dt)
        if pump is not None:
            pump()
        lead = leader.message(k + 1, dt)
        now = time.time()
        if hears:
            tr.publish(leader_key(SWARM), codec.encode(lead))
        for j in nbs:
            msg = drone_message(j, k + 1, lead.alpha, lead.position + form[j - 1], now)
            tr.publish(drone_key(SWARM, j), codec.encode(msg))
        if k < 0:
            continue
        _sleep_until(epoch + (k + PLANT_PHASE) * dt)
        p = leader.p0(k, dt) + form[i - 1]
        tr.publish(state_key(SWARM, i), codec.encode(state_message(i, k, p, np.zeros(3), now)))
    time.sleep(0.3)
    if pump is not None:
        pump()
    print(json.dumps(got), flush=True)
    tr.close()


def _ports(udp: bool) -> tuple[int, int]:
    import socket

    out = []
    socks = []
    for _ in range(2):
        s = socket.socket(type=socket.SOCK_DGRAM if udp else socket.SOCK_STREAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        out.append(s.getsockname()[1])
    for s in socks:
        s.close()
    return out[0], out[1]


def fly(args: argparse.Namespace) -> dict[str, Any]:
    """One drone node flown against the feeder; the per-tick CPU of its parts."""
    from formflight.blas import single_threaded
    from formflight.runtime.child import _drone, _RejectionLog, _Wiring
    from formflight.runtime.datagram import DatagramTransport
    from formflight.runtime.lean import lean_drone, lean_reason
    from formflight.runtime.loops import StopFlag, drone_loop
    from formflight.runtime.messages import Codec
    from formflight.runtime.spec import connections, node_keys
    from formflight.runtime.transport import ZenohTransport, zenoh_credentials

    sc = _scenario(args.n, args.duration, args.rate)
    i = args.drone
    key = os.urandom(32)
    lean = args.transport == "lean"
    udp = args.transport in ("udp", "lean")
    feed_port, own_port = _ports(udp)
    feeder = subprocess.Popen(
        [
            *(sys.executable, __file__, "--feed", "--port", str(feed_port)),
            *("--transport", "udp" if udp else "zenoh", "--drone-port", str(own_port)),
            *("--n", str(args.n), "--drone", str(i), "--duration", str(args.duration)),
            *("--rate", str(args.rate)),
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert feeder.stdin is not None and feeder.stdout is not None
    feeder.stdin.write(key.hex() + "\n")
    feeder.stdin.flush()
    assert feeder.stdout.readline().strip() == "READY"
    dial, heard_by = connections(sc, "drone", i)
    tmp = Path(tempfile.mkdtemp(prefix="drone_tick."))
    with single_threaded():
        t0 = time.thread_time()
        parts = Parts()
        tr: Any
        if udp:
            from formflight.runtime.transport import control_key, drone_key

            routes = {control_key(SWARM, i): [feed_port], drone_key(SWARM, i): [feed_port]}
            tr = DatagramTransport(own_port, routes)
        else:
            tr = ZenohTransport(
                own_port, [feed_port], credentials=zenoh_credentials(key, SESSION), pull=args.pull
            )
        session_s = time.thread_time() - t0
        epoch_holder: list[float] = []

        def tick_clock() -> float | None:
            return (time.time() - epoch_holder[0]) * args.rate if epoch_holder else None

        w = _Wiring(
            sc, _spec_stub(sc), Codec(key, SESSION, sc.n_drones, sc.phi), tr,
            str(tmp / f"drone{i}.0"), tick_clock, _RejectionLog(f"drone{i}"),
        )  # fmt: skip
        from formflight.runtime.agent import Inbox

        parts.wrap(Inbox, "deliver", "deliver")  # the classes: the node takes these as built
        parts.wrap(type(tr), "pump", "pump")
        t0 = time.thread_time()
        node, sinks = _drone(w, i, 0)
        node_s = time.thread_time() - t0
        matched = node_keys(sc, SWARM, "drone", i)[1]
        tr.wait_links(1, matched, timeout=10)
        ag = node.agent
        parts.wrap(node, "state", "state wait")
        parts.wrap(node, "tick", "tick")
        parts.wrap(ag, "read", "inbox read")
        parts.wrap(ag, "step", "law")
        parts.wrap(ag, "_refresh", "gain refresh")
        if getattr(ag, "_compiled", None) is not None:  # the allocation-free tick
            parts.wrap(ag._compiled, "tick", "compiled tick")
        else:
            parts.wrap(ag.solver, "drone_tick", "compiled tick")
        parts.wrap(node, "flush_receipts", "receipts log")
        parts.wrap(node.ticks, "write", "tick log")
        parts.wrap(node.codec, "encode", "encode")
        parts.wrap(node.codec, "_tag", "hmac")
        parts.wrap(tr, "publish", "put")
        parts.wrap(node.codec, "decode", "decode")
        parts.wrap(node.gate, "check", "gate")
        n_ticks = round(args.duration * args.rate)
        epoch = time.time() + 1.0
        epoch_holder.append(epoch)
        feeder.stdin.write(f"START {epoch!r}\n")
        feeder.stdin.flush()
        time.sleep(max(0.0, epoch - time.time() - 0.05))
        compiled = lean_drone(node) if lean else None
        if lean and compiled is None:
            raise SystemExit(f"drone {i} cannot fly the lean period: {lean_reason(node)}")
        if compiled is not None:
            parts.wrap(compiled, "_run", "compiled periods")
            parts.wrap(compiled, "_settle", "rare work (refresh, links, refusals)")
            parts.wrap(compiled, "drain_receipts", "receipts log")
        parts.on = True
        before = _threads()
        waits = resource.getrusage(resource.RUSAGE_SELF)
        if compiled is not None:  # one compiled call a period: the parts are inside it
            compiled.fly(epoch, n_ticks, 0, StopFlag())
        else:
            drone_loop(node, epoch, n_ticks, 0, StopFlag())
        after = _threads()
        waited = resource.getrusage(resource.RUSAGE_SELF)
        parts.on = False
        hot = {} if compiled is None else lean_parts(compiled, tmp)
    result = json.loads(feeder.stdout.readline())
    feeder.wait()
    for s in sinks:
        s.close()
    tr.close()
    from formflight.runtime.records import read_records, scenario_drone_dtype

    rec = read_records(tmp / f"drone{i}.0.ticks", scenario_drone_dtype(sc, i))
    late_states = int((rec["state_seq"] < rec["tick"]).sum())
    ticks = n_ticks + 1
    threads = {k: 1e6 * (after[k] - before[k]) / ticks for k in after}
    part_us = {k: 1e6 * v / ticks for k, v in parts.cpu.items()}
    return {
        "n": args.n,
        "drone": i,
        "neighbours": len(ag.neighbours),
        "hears_leader": ag.hears_leader,
        "ticks": ticks,
        "refreshes": ag.refreshes,
        "late_states": late_states,
        "received_by_feeder": result,
        "threads_us": threads,
        "parts_us": part_us,
        "calls": parts.calls,
        "session_s": session_s,
        "node_s": node_s,
        "rss_mib": _rss_mib(),
        "state_waits": _state_waits(compiled),
        "lean_parts": hot,
        "wakeups": (waited.ru_nvcsw - waits.ru_nvcsw) / (n_ticks + 1),
        "preempted": (waited.ru_nivcsw - waits.ru_nivcsw) / (n_ticks + 1),
        "dial": dial,
        "heard_by": heard_by,
    }


def lean_parts(compiled: Any, folder: Path, calls: int = 3000) -> dict[str, float]:
    """The compiled period's parts, each timed alone in a tight loop after the flight (us
    of CPU a call; hot caches, so less than in flight, where a process that wakes 100
    times a second finds them cold): the law, a message encoded and tagged, one checked
    and verified, the tick record written, three datagrams taken in through the gate."""
    import socket

    from formflight.kernels import bind, wire
    from formflight.kernels import lean as kl
    from formflight.kernels.drone import drone_step
    from formflight.runtime.messages import Codec, drone_message
    from formflight.runtime.transport import drone_key

    w, L = compiled.w, compiled.law
    law_args = (
        L.Phi,
        L.Gam,
        L.K,
        L.rows,
        L.graph,
        L.alpha0,
        L.p0,
        L.law,
        0.01,
        L.u,
        L.ia,
        L.ip,
        L.scratch,
    )
    law = bind(drone_step, *law_args)
    mac, session = int(w.conf[kl.MAC]), w.session[0]
    values = np.zeros(int(w.conf[kl.PHI]) + 3)
    encode = bind(wire.encode, w.out, mac, 1, 1, 1, session, 1, 0.0, values, w.f8)
    n = encode(w.out, mac, 1, 1, 1, session, 1, 0.0, values, w.f8)
    message = w.out[:n].copy()
    dec_args = (message, n, mac, session, 5, 4, w.mac, w.head, w.values, w.f8)
    decode = bind(wire.decode, *dec_args)
    pump = bind(kl.pump, w)
    fd = os.open(folder / "parts.ticks", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
    rec = bytes(w.rec)

    def timed(f: Callable[[], Any], count: int = calls) -> float:
        t = time.thread_time()
        for _ in range(count):
            f()
        return 1e6 * (time.thread_time() - t) / count

    out = {
        "the law (kernels.drone_step)": timed(lambda: law(*law_args)),
        "a message encoded and tagged": timed(
            lambda: encode(w.out, mac, 1, 1, 1, session, 1, 0.0, values, w.f8)
        ),
        "a message checked and verified": timed(lambda: decode(*dec_args)),
        "the tick record written (write)": timed(lambda: os.write(fd, rec)),
    }
    os.close(fd)
    # three datagrams of a key the drone hears, taken in (recv, checks, gate: refused as
    # replays after the first, the same work but the ring)
    key = drone_key(SWARM, int(w.src[0, 1])) if w.src[0, 0] == 1 else None
    if key is not None:
        codec = Codec(bytes(compiled.node.codec.key), compiled.node.codec.session, 25, 4)
        j = int(w.src[0, 1])
        head = bytes([len(key)]) + key.encode()
        data = head + codec.encode(drone_message(j, 10**9, np.zeros(4), np.zeros(3)))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        port = compiled.node.transport.port
        total = 0.0
        for _ in range(calls // 10):
            for _ in range(3):
                sock.sendto(data, ("127.0.0.1", port))
            time.sleep(0.0002)
            total += timed(lambda: pump(w), 1)
            w.counts[kl.REJECTIONS] = w.counts[kl.LOST] = 0
            w.lost_by[:] = 0
        sock.close()
        out["three datagrams taken in (recv, checks, gate)"] = total / (calls // 10)
    out["the socket drained when empty (recv)"] = timed(lambda: pump(w))
    return out


def _state_waits(compiled: Any) -> str:
    """How often the compiled period waited on its socket for the state (``ppoll``)."""
    if compiled is None:
        return ""
    from formflight.kernels.lean import WAITS

    return f", {int(compiled.w.counts[WAITS])} waits for the state"


def _spec_stub(sc: Any) -> Any:
    """What :class:`_Wiring` reads of a run spec when building a drone."""

    class Spec:
        swarm = SWARM
        stale_after = 20
        dt = 1.0 / sc.simulation.rate_hz

    return Spec()


#: The report's rows: (part, indent); a part contains those indented under it.
ROWS = [
    ("state wait", 1),
    ("pump", 2),
    ("tick", 1),
    ("receipts log", 2),
    ("inbox read", 2),
    ("law", 2),
    ("gain refresh", 3),
    ("compiled tick", 3),
    ("tick log", 2),
    ("encode", 2),
    ("put", 2),
    ("compiled periods", 1),
    ("rare work (refresh, links, refusals)", 1),
]
ZENOH_ROWS = [("deliver", 1), ("decode", 2), ("gate", 2)]


def _column(r: dict[str, Any]) -> list[float]:
    """One result's figures, in the order of :func:`report`'s rows."""
    th, pu = r["threads_us"], r["parts_us"]
    loop = th["main"] - pu["state wait"] - pu["tick"]
    loop -= pu.get("compiled periods", 0.0) + pu.get("rare work (refresh, links, refusals)", 0.0)
    col = [sum(th.values()), th["main"]]
    col += [pu.get(name, 0.0) for name, _ in ROWS]
    col += [loop, th["zenoh"]]
    col += [pu.get(name, 0.0) for name, _ in ZENOH_ROWS]
    return [*col, th["other"], pu.get("hmac", 0.0)]


def report(results: list[dict[str, Any]]) -> str:
    """One column of us of CPU per tick per transport flown, side by side."""
    labels = ["whole process (all threads)", "main thread"]
    labels += [f"{'&nbsp;' * 4 * ind}{name}" for name, ind in ROWS]
    labels += [f"{'&nbsp;' * 4}loop (sleeps, wake-ups)", "Zenoh's threads"]
    labels += [f"{'&nbsp;' * 4 * ind}{name}" for name, ind in ZENOH_ROWS]
    labels += ["other threads", "hmac (both ways, any thread)"]
    out = []
    for r in results:
        out += [
            f"# {r['transport']}: drone {r['drone']} of {r['n']}: {r['neighbours']} "
            f"in-neighbours, hears the leader: {r['hears_leader']}; {r['ticks']} ticks, "
            f"{r['refreshes']} gain refreshes, {r['late_states']} with an older state; the "
            f"feeder got {r['received_by_feeder']}; RSS {r['rss_mib']:.0f} MiB; transport "
            f"opened in {r['session_s'] * 1e3:.0f} ms CPU, node built in "
            f"{r['node_s'] * 1e3:.0f} ms CPU; per tick {r['wakeups']:.2f} waits (voluntary "
            f"context switches), {r['preempted']:.3f} preemptions{r['state_waits']}",
        ]
    cols = [_column(r) for r in results]
    out.append("| part, us CPU per tick | " + " | ".join(r["transport"] for r in results) + " |")
    out.append("|---|" + "---:|" * len(results))
    for i, label in enumerate(labels):
        out.append(f"| {label} | " + " | ".join(f"{c[i]:.1f}" for c in cols) + " |")
    for r in results:
        if r.get("lean_parts"):
            out.append(f"# {r['transport']}: the compiled period's parts alone, hot, us a call:")
            out += [f"#   {name}: {us:.1f}" for name, us in r["lean_parts"].items()]
    for r, c in zip(results[:-1], cols[:-1], strict=True):
        if cols[-1][0] > 0:
            out.append(
                f"# whole process, {r['transport']} / {results[-1]['transport']}: "
                f"{c[0] / cols[-1][0]:.2f}x"
            )
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=25)
    ap.add_argument("--drone", type=int, default=None)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--feed", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument(
        "--pull",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="pulled subscriptions (the node process's); --no-pull: zenoh-python callbacks",
    )
    ap.add_argument(
        "--transport",
        choices=["zenoh", "udp", "lean", "all"],
        default="all",
        help="the node's transport and loop: runtime.transport's Zenoh, runtime.datagram's "
        "UDP (both with the Python node's loop), lean: UDP with the compiled period "
        "(runtime.lean, a node process's default over UDP); all: one after the other",
    )
    ap.add_argument("--drone-port", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args()
    if args.feed:
        feed(args)
        return
    if args.drone is None:
        args.drone = _pick(_scenario(args.n, args.duration, args.rate))
    print(header(args.duration, args.rate), flush=True)
    results = []
    for tr in ["zenoh", "udp", "lean"] if args.transport == "all" else [args.transport]:
        r = fly(argparse.Namespace(**{**vars(args), "transport": tr}))
        r["transport"] = tr
        r["load_after"] = load()
        results.append(r)
    print(report(results))
    print(f"# load after {results[-1]['load_after']}")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
