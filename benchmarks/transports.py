"""What moving a drone's messages costs it, transport by transport, side by side.

    python benchmarks/transports.py [--duration 8] [--rate 100]

A drone-shaped process A and a feeder B on loopback: every period B sends A three
messages of 120 bytes (two in-neighbours' and the state, the last one the drone waits
for) and A, once it has its state, sends two (its control and its own key) back. Only the
transport runs: no codec, no law, no logs. Printed: A's CPU time (every thread of the
process, ``getrusage``) per period, for

* ``zenoh``: the Zenoh peers of ``runtime.transport`` (tcp on loopback, scouting, gossip and
  shared memory off), the two neighbour keys pulled (a ``RingChannel``), the state on a
  callback (what a node process does);
* ``zmq``: ZeroMQ PUB/SUB over tcp on loopback (``pyzmq``, if installed: it is not a
  dependency of formflight), the state waited for with ``poll``;
* ``udp``: one UDP socket a process (``runtime.datagram``: what a node process does), the
  state waited for with ``poll`` on it;
* ``c``: the udp loop written in C (``udp_floor.c``, compiled here with ``cc`` if there is
  one): what waking, three datagrams in and two out cost this machine without Python, the
  floor under every row above.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from _machine import header, load  # noqa: E402

MSG = bytes(120)
IN_KEYS = ("b/0", "b/1", "b/state")
OUT_KEYS = ("a/0", "a/1")


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _feed(args: argparse.Namespace, send: Callable[[], None], drain: Callable[[], None]) -> None:
    time.sleep(1.0)
    t0, k = time.time(), 0
    while time.time() - t0 < args.duration + 3.0:
        k += 1
        left = t0 + k / args.rate - time.time()
        if left > 0:
            time.sleep(left)
        send()
        drain()


def _measure(args: argparse.Namespace, tick: Callable[[], None]) -> dict[str, float]:
    """Run ``tick`` (wait for the state, send two) for ``--duration`` s: CPU us a period."""
    time.sleep(1.5)
    c0, t0, n = _cpu(), time.time(), 0
    while time.time() - t0 < args.duration:
        tick()
        n += 1
    return {"us": (_cpu() - c0) / n * 1e6, "periods": n}


def _zenoh(args: argparse.Namespace) -> dict[str, float] | None:
    import zenoh

    cfg = zenoh.Config()
    me, other = (args.port_a, args.port_b) if args.role == "A" else (args.port_b, args.port_a)
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{me}"]))
    dial = [f"tcp/127.0.0.1:{other}"] if args.role == "A" else []
    cfg.insert_json5("connect/endpoints", json.dumps(dial))
    for k in ("scouting/multicast/enabled", "scouting/gossip/enabled"):
        cfg.insert_json5(k, "false")
    cfg.insert_json5("transport/shared_memory/enabled", "false")
    s = zenoh.open(cfg)
    if args.role == "B":
        pubs = [s.declare_publisher(k, express=True) for k in IN_KEYS]
        subs = [s.declare_subscriber(k, zenoh.handlers.RingChannel(64)) for k in OUT_KEYS]

        def drain_b() -> None:
            for sub in subs:
                while sub.try_recv() is not None:
                    pass

        _feed(args, lambda: [p.put(MSG) for p in pubs] and None, drain_b)
        return None
    pulled = [s.declare_subscriber(k, zenoh.handlers.RingChannel(64)) for k in IN_KEYS[:2]]
    cond = threading.Condition()
    got = [0]

    def on_state(sample: Any) -> None:
        sample.payload.to_bytes()
        with cond:
            got[0] += 1
            cond.notify_all()

    keep = s.declare_subscriber(IN_KEYS[2], on_state)
    pubs = [s.declare_publisher(k, express=True) for k in OUT_KEYS]
    seen = [0]

    def tick() -> None:
        with cond:
            while got[0] == seen[0]:
                cond.wait(0.02)
            seen[0] = got[0]
        for sub in pulled:
            while (x := sub.try_recv()) is not None:
                x.payload.to_bytes()
        for p in pubs:
            p.put(MSG)

    out = _measure(args, tick)
    keep.undeclare()
    s.close()
    return out


def _zmq(args: argparse.Namespace) -> dict[str, float] | None:
    import zmq

    ctx = zmq.Context(io_threads=1)
    me, other = (args.port_a, args.port_b) if args.role == "A" else (args.port_b, args.port_a)
    pub = ctx.socket(zmq.PUB)
    pub.bind(f"tcp://127.0.0.1:{me}")
    sub = ctx.socket(zmq.SUB)
    sub.connect(f"tcp://127.0.0.1:{other}")
    sub.setsockopt(zmq.SUBSCRIBE, b"")

    def drain(until_state: bool) -> None:
        while True:
            if until_state and not sub.poll(20):
                continue
            while True:
                try:
                    key, _ = sub.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    break
                if key == b"b/state":
                    until_state = False
            if not until_state:
                return

    if args.role == "B":
        keys = [k.encode() for k in IN_KEYS]
        _feed(args, lambda: [pub.send_multipart([k, MSG]) for k in keys] and None,
              lambda: drain(False))  # fmt: skip
        return None

    def tick() -> None:
        drain(True)
        for k in OUT_KEYS:
            pub.send_multipart([k.encode(), MSG])

    return _measure(args, tick)


def _udp(args: argparse.Namespace) -> dict[str, float] | None:
    from formflight.runtime.datagram import DatagramTransport

    me, other = (args.port_a, args.port_b) if args.role == "A" else (args.port_b, args.port_a)
    mine = OUT_KEYS if args.role == "A" else IN_KEYS
    tr = DatagramTransport(me, {k: [other] for k in mine})
    state = [0]
    for k in IN_KEYS if args.role == "A" else OUT_KEYS:
        tr.subscribe(k, lambda key, d: state.__setitem__(0, state[0] + (key == "b/state")))
    if args.role == "B":
        _feed(args, lambda: [tr.publish(k, MSG) for k in IN_KEYS] and None, tr.pump)
        return None
    seen = [0]

    def tick() -> None:
        tr.pump()
        while state[0] == seen[0]:
            tr.wait(0.02)
            tr.pump()
        seen[0] = state[0]
        for k in OUT_KEYS:
            tr.publish(k, MSG)

    return _measure(args, tick)


SIDES = {"zenoh": _zenoh, "zmq": _zmq, "udp": _udp}
#: the rows, in order: the Python sides, then the C floor
KINDS = (*SIDES, "c")


def _c_program(folder: str) -> str | None:
    """``udp_floor.c`` compiled into ``folder``; None (said) without a C compiler."""
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        print("# c: no C compiler (cc, gcc, clang) here, skipped", flush=True)
        return None
    exe = os.path.join(folder, "udp_floor")
    done = subprocess.run([cc, "-O2", "-o", exe, str(HERE / "udp_floor.c")], capture_output=True)
    if done.returncode != 0:
        print(f"# c: {cc} failed: {done.stderr.decode()[-300:]}", flush=True)
        return None
    return exe


def _ports(udp: bool) -> tuple[int, int]:
    from formflight.runtime.inputs import free_ports

    a, b = free_ports(2, udp)
    return a, b


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--transports", nargs="+", default=list(KINDS), choices=KINDS)
    ap.add_argument("--role", choices=["A", "B"], default=None, help=argparse.SUPPRESS)
    ap.add_argument("--kind", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--port-a", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--port-b", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role is not None:
        out = SIDES[args.kind](args)
        if out is not None:
            print(json.dumps(out), flush=True)
        return
    print(header(args.duration, args.rate), flush=True)
    rows = []
    scratch = tempfile.TemporaryDirectory(prefix="formflight-transports-")
    for kind in args.transports:
        if kind == "zmq":
            try:
                import zmq  # noqa: F401
            except ImportError:
                print("# zmq: pyzmq is not installed (pip install pyzmq), skipped", flush=True)
                continue
        pa, pb = _ports(kind in ("udp", "c"))
        if kind == "c":
            exe = _c_program(scratch.name)
            if exe is None:
                continue
            both = [str(pa), str(pb), str(args.duration), str(args.rate)]
            sides = {role: [exe, role, *both] for role in ("A", "B")}
        else:
            common = [sys.executable, __file__, "--kind", kind, "--port-a", str(pa)]
            common += ["--port-b", str(pb), "--duration", str(args.duration)]
            common += ["--rate", str(args.rate)]
            sides = {role: [*common, "--role", role] for role in ("A", "B")}
        feeder = subprocess.Popen(sides["B"])
        try:
            done = subprocess.run(sides["A"], capture_output=True, text=True, timeout=120)
        finally:
            feeder.wait(timeout=30)
        if done.returncode != 0:
            print(f"# {kind}: failed: {done.stderr[-500:]}", flush=True)
            continue
        r = json.loads(done.stdout.strip().splitlines()[-1])
        rows.append((kind, r))
        print(f"| {kind} | {r['us']:.1f} | {int(r['periods'])} |", flush=True)
    print("\n| transport | us CPU a period (3 in, 2 out) | periods |\n|---|---:|---:|")
    for kind, r in rows:
        print(f"| {kind} | {r['us']:.1f} | {int(r['periods'])} |")
    base = dict(rows).get("udp")
    if base:
        for kind, r in rows:
            if kind != "udp":
                print(f"# {kind} / udp: {r['us'] / base['us']:.2f}x")
    scratch.cleanup()
    print(f"# load after {load()}")


if __name__ == "__main__":
    main()
