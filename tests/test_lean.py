"""The lean drone period (``runtime.lean``, compiled) against the Python node
(``DroneNode.state`` + ``DroneNode.tick``): two copies of one drone on loopback, fed the
same datagrams tick by tick -- its neighbours', the leader's and its states, with messages
missing, late, replayed, forged, from strangers and on foreign keys -- must log the same
tick records (but the wall-clock fields), send the same messages (but the stamps), accept
the same receipts and refuse the same messages with the same words."""

from __future__ import annotations

import hmac
import socket
import time

import numpy as np
import pytest

from formflight.kernels import wire
from formflight.runtime.datagram import DatagramTransport
from formflight.runtime.lean import LeanDrone, lean_reason
from formflight.runtime.loops import StopFlag
from formflight.runtime.messages import (
    Codec,
    Kind,
    Message,
    drone_message,
    leader_message,
    state_message,
)
from formflight.runtime.netlayer import in_neighbours
from formflight.runtime.nodes import DroneNode
from formflight.runtime.options import swarm_settings
from formflight.runtime.records import (
    RECEIPT_DTYPE,
    FileSink,
    read_records,
    scenario_drone_dtype,
)
from formflight.runtime.transport import control_key, drone_key, leader_key, state_key
from formflight.scenario.model import paper_scenario

pytestmark = pytest.mark.skipif(wire.load() is not None, reason="no shared libcrypto here")

KEY = bytes(range(7, 39))
SESSION = 0x8000_0000_0000_0011
SWARM = "lean"
RATE = 50.0
#: Wall-clock fields of a tick record (they differ between two processes' ticks).
CLOCKS = ("wall", "late", "busy")


def _port() -> tuple[socket.socket, int]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s, s.getsockname()[1]


def _node(sc, index, tmp, name, out_port, epoch, events):  # type: ignore[no-untyped-def]
    probe, port = _port()
    probe.close()
    routes = {control_key(SWARM, index): [out_port], drone_key(SWARM, index): [out_port]}
    tr = DatagramTransport(port, routes)
    dtype = scenario_drone_dtype(sc, index)
    node = DroneNode(
        sc, index, Codec(KEY, SESSION, sc.n_drones, sc.phi), tr, SWARM, stale_after=20,
        tick_clock=lambda: (time.time() - epoch[0]) * RATE,
        ticks=FileSink(tmp / f"{name}.ticks", dtype),
        receipts=FileSink(tmp / f"{name}.recv", RECEIPT_DTYPE),
    )  # fmt: skip
    node.on_stale = lambda k, src, was, now: events.append((k, tuple(src), was, now))
    node.prepare()
    return node, port


def _sent(sock: socket.socket, codec: Codec) -> list[tuple[int, int, int, tuple[float, ...]]]:
    out = []
    while True:
        try:
            data = sock.recv(65536)
        except BlockingIOError:
            return out
        m = codec.decode(data[1 + data[0] :])
        out.append((int(m.kind), m.sender, m.seq, tuple(m.values.tolist())))


def test_the_lean_period_is_the_python_nodes(tmp_path) -> None:  # type: ignore[no-untyped-def]
    sc = swarm_settings(paper_scenario(1), 4.0, RATE)
    index = 2  # a drone with in-neighbours that does not hear the leader
    nbs = in_neighbours(sc, index)
    assert nbs
    codec = Codec(KEY, SESSION, sc.n_drones, sc.phi)
    sink_a, out_a = _port()
    sink_b, out_b = _port()
    epoch = [0.0]  # set once both are built (the lean period compiles on a cold cache)
    ev_a: list = []
    ev_b: list = []
    py, port_a = _node(sc, index, tmp_path, "py", out_a, epoch, ev_a)
    lean_node, port_b = _node(sc, index, tmp_path, "lean", out_b, epoch, ev_b)
    assert lean_reason(lean_node) is None
    lean = LeanDrone(lean_node)
    lean.bind()
    epoch[0] = time.time() + 0.05
    lean.start(epoch[0])
    feed, _ = _port()
    rng = np.random.default_rng(5)
    dt = 1.0 / RATE
    sent_before: dict[int, bytes] = {}
    stop = StopFlag()

    def send(key: str, data: bytes) -> None:
        head = bytes([len(key)]) + key.encode()
        for port in (port_a, port_b):
            feed.sendto(head + data, ("127.0.0.1", port))

    silent = set(range(40, 70))  # neighbour nbs[0] silent: stale, then heard again
    ticks = [k for k in range(120) if k != 55]  # tick 55 skipped: a period of 2 dt
    for k in ticks:
        while time.time() < epoch[0] + (k + 0.3) * dt:
            time.sleep(0.0005)
        p0 = np.array([np.cos(0.1 * k), np.sin(0.1 * k), 0.2])
        lead = leader_message(k, np.full(sc.phi, 0.3), p0, time.time())
        for j in nbs:
            if j == nbs[0] and k in silent:
                continue
            alpha = 0.3 * (1 - np.exp(-0.05 * k)) * np.ones(sc.phi)
            msg = drone_message(j, k, alpha, p0 + sc.formation[j - 1] + 0.01 * rng.normal(size=3))
            data = codec.encode(msg)
            sent_before.setdefault(k, data)
            send(drone_key(SWARM, j), data)
        send(leader_key(SWARM), codec.encode(lead))  # a key the drone does not hear
        if k % 17 != 3:  # now and then no state for the tick: an older one is used
            x = rng.normal(size=6)
            send(state_key(SWARM, index), codec.encode(state_message(index, k, x[:3], x[3:])))
        if k % 9 == 4 and k - 2 in sent_before:  # a replay
            send(drone_key(SWARM, nbs[0]), sent_before[k - 2])
        if k % 11 == 5:  # a forged tag, then a stranger's message on a neighbour's key
            bad = bytearray(codec.encode(drone_message(nbs[0], k, np.zeros(sc.phi), p0)))
            bad[-1] ^= 1
            send(drone_key(SWARM, nbs[0]), bytes(bad))
            other = Message(
                Kind.DRONE,
                1 + index % sc.n_drones,
                1 + index % sc.n_drones,
                k,
                np.zeros(sc.phi + 3),
            )
            if other.sender not in nbs:
                send(drone_key(SWARM, nbs[0]), codec.encode(other))
        if k % 13 == 6:  # far ahead, from another session, resigned garbage
            send(
                drone_key(SWARM, nbs[-1]),
                codec.encode(drone_message(nbs[-1], k + 40, np.zeros(sc.phi), p0)),
            )
            send(
                drone_key(SWARM, nbs[-1]), Codec(KEY, SESSION + 1, sc.n_drones, sc.phi).encode(lead)
            )
            body = b"FFLY\x01\x03" + bytes(30) + bytes(48)
            send(state_key(SWARM, index), body + hmac.digest(KEY, body, "sha256"))
        time.sleep(0.002)  # the datagrams are in both sockets
        deadline = time.time() + 0.003
        state = py.state(k, deadline=deadline)
        now = time.time()
        py.tick(k, state, wall=now, late=0.0)
        assert lean.tick(k, time.time(), time.time() + 0.003, stop) == (state is not None)
    lean.drain_receipts()
    py.flush_receipts()
    for s in (py.ticks, py.receipts, lean_node.ticks, lean_node.receipts):
        s.close()

    dtype = scenario_drone_dtype(sc, index)
    a = read_records(tmp_path / "py.ticks", dtype)
    b = read_records(tmp_path / "lean.ticks", dtype)
    assert len(a) == len(b) == len(ticks)
    for name in dtype.names or ():
        if name not in CLOCKS:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert a["refreshed"].sum() > 2 and (a["elapsed"] == 2).sum() == 1
    assert (a["state_seq"] < a["tick"]).sum() >= 5
    assert a["stale"][:, 0].any() and not a["stale"][-1, 0]
    ra = read_records(tmp_path / "py.recv", RECEIPT_DTYPE)
    rb = read_records(tmp_path / "lean.recv", RECEIPT_DTYPE)
    for name in ("kind", "sender", "subject", "seq", "stamp"):
        np.testing.assert_array_equal(ra[name], rb[name], err_msg=name)
    assert _sent(sink_a, codec) == _sent(sink_b, codec)
    assert ev_a == ev_b and len(ev_a) == 2
    ga, gb = py.gate, lean_node.gate
    assert ga.rejected == gb.rejected
    assert {"replay", "tag", "future", "session", "count"} <= set(ga.rejected)
    assert ga.rejected_from == gb.rejected_from

    def words(gate):  # type: ignore[no-untyped-def]  # the receiver's clock differs: its tick
        return [(r.reason, r.detail.split(" at tick ")[0], r.sender) for r in gate.recent]

    assert words(ga) == words(gb)
    assert py.transport.foreign == lean_node.transport.foreign > 0


@pytest.mark.parametrize(
    ("change", "why"),
    [
        (lambda sc: sc.with_settings(riccati="reference"), "riccati"),
        (lambda sc: sc.with_safety(radius=1.0, filter="barrier"), "safety filter"),
    ],
)
def test_what_flies_the_python_loop(tmp_path, change, why) -> None:  # type: ignore[no-untyped-def]
    """A drone the compiled period does not cover says why (and flies the Python loop)."""
    sc = swarm_settings(paper_scenario(1), 1.0, RATE)
    sink, out = _port()
    node, _ = _node(change(sc), 2, tmp_path, "x", out, [0.0], [])
    assert why in (lean_reason(node) or "")
    node.transport.close()
    sink.close()
