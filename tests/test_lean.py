"""The lean drone period (``runtime.lean``, compiled) against the Python node
(``DroneNode.state`` + ``DroneNode.tick``): two copies of one drone on loopback, fed the
same datagrams tick by tick -- its neighbours', the leader's and its states, with messages
missing, late, replayed, forged, from strangers and on foreign keys -- must log the same
tick records (but the wall-clock fields), send the same messages (but the stamps), accept
the same receipts and refuse the same messages with the same words."""

from __future__ import annotations

import hmac
import signal
import socket
import threading
import time

import numpy as np
import pytest

from formflight.kernels import wire
from formflight.runtime.datagram import DatagramTransport
from formflight.runtime.lean import CHUNK, LeanDrone, lean_reason
from formflight.runtime.loops import StopFlag
from formflight.runtime.messages import (
    Codec,
    Kind,
    Message,
    drone_message,
    leader_message,
    state_message,
)
from formflight.runtime.netlayer import hears_leader, in_neighbours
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


class Feed:
    """The datagrams drone ``index`` hears at tick ``k``: its in-neighbours' and (if it
    hears it) the leader's messages of seq ``k``, its state; with ``forge``, now and then
    replays, forged tags, strangers, far-future numbers, another session's messages and
    garbage signed with the key."""

    def __init__(self, sc, index: int, seed: int) -> None:  # type: ignore[no-untyped-def]
        self.sc, self.index = sc, index
        self.codec = Codec(KEY, SESSION, sc.n_drones, sc.phi)
        self.rng = np.random.default_rng(seed)
        self.sources = [(drone_key(SWARM, j), j) for j in in_neighbours(sc, index)]
        if hears_leader(sc, index):
            self.sources.append((leader_key(SWARM), 0))
        self.first: dict[int, bytes] = {}

    def message(self, who: int, k: int, p0: np.ndarray) -> bytes:
        sc, codec = self.sc, self.codec
        if who == 0:
            return codec.encode(leader_message(k, np.full(sc.phi, 0.3), p0, time.time()))
        alpha = 0.3 * (1 - np.exp(-0.05 * k)) * np.ones(sc.phi)
        near = p0 + sc.formation[who - 1] + 0.01 * self.rng.normal(size=3)
        return codec.encode(drone_message(who, k, alpha, near, time.time()))

    def datagrams(self, k: int, silent: set[int], forge: bool) -> list[tuple[str, bytes]]:
        sc, codec, index = self.sc, self.codec, self.index
        p0 = np.array([np.cos(0.1 * k), np.sin(0.1 * k), 0.2])
        out = []
        for n, (key, who) in enumerate(self.sources):
            if n == 0 and k in silent:
                continue
            data = self.message(who, k, p0)
            if n == 0:
                self.first[k] = data
            out.append((key, data))
        if not hears_leader(sc, index):  # a key the drone does not hear
            out.append((leader_key(SWARM), codec.encode(leader_message(k, np.zeros(sc.phi), p0))))
        if k % 17 != 3:  # now and then no state for the tick: an older one is used
            x = self.rng.normal(size=6)
            out.append(
                (state_key(SWARM, index), codec.encode(state_message(index, k, x[:3], x[3:])))
            )
        if not forge:
            return out
        key, who = self.sources[0]
        ctl = codec.encode(Message(Kind.CONTROL, index, index, k, np.zeros(3)))
        out.append((control_key(SWARM, index), ctl))  # a key no drone hears
        if k % 9 == 4 and k - 2 in self.first:  # a replay
            out.append((key, self.first[k - 2]))
        if k % 11 == 5:  # a forged tag, then a stranger's message on a source's key
            bad = bytearray(self.message(who, k, p0))
            bad[-1] ^= 1
            out.append((key, bytes(bad)))
            stranger = 1 + index % sc.n_drones
            if stranger not in in_neighbours(sc, index):
                other = Message(Kind.DRONE, stranger, stranger, k, np.zeros(sc.phi + 3))
                out.append((key, codec.encode(other)))
        if k % 13 == 6:  # far ahead, from another session, garbage signed with the key
            out.append((key, self.message(who, k + 40, p0)))
            lead = leader_message(k, np.zeros(sc.phi), p0)
            out.append((key, Codec(KEY, SESSION + 1, sc.n_drones, sc.phi).encode(lead)))
            body = b"FFLY\x01\x03" + bytes(30) + bytes(48)
            out.append((state_key(SWARM, index), body + hmac.digest(KEY, body, "sha256")))
        return out


def _send(sock: socket.socket, ports: list[int], grams: list[tuple[str, bytes]]) -> None:
    for key, data in grams:
        head = bytes([len(key)]) + key.encode()
        for port in ports:
            sock.sendto(head + data, ("127.0.0.1", port))


def _same_records(dtype: np.dtype, a: np.ndarray, b: np.ndarray) -> None:
    for name in dtype.names or ():
        if name not in CLOCKS:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.mark.parametrize("index", [1, 2])  # drone 1 hears the leader, drone 2 two drones
def test_the_lean_period_is_the_python_nodes(tmp_path, index) -> None:  # type: ignore[no-untyped-def]
    sc = swarm_settings(paper_scenario(1), 4.0, RATE)
    feed = Feed(sc, index, seed=5)
    assert feed.sources
    codec = feed.codec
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
    sock, _ = _port()
    dt = 1.0 / RATE
    stop = StopFlag()
    silent = set(range(40, 70))  # the first source silent: stale, then heard again
    ticks = [k for k in range(120) if k != 55]  # tick 55 skipped: a period of 2 dt
    for k in ticks:
        while time.time() < epoch[0] + (k + 0.3) * dt:
            time.sleep(0.0005)
        _send(sock, [port_a, port_b], feed.datagrams(k, silent, forge=True))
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
    _same_records(dtype, a, b)
    assert a["refreshed"].sum() > 2 and (a["elapsed"] == 2).sum() == 1
    assert (a["state_seq"] < a["tick"]).sum() >= 5
    assert a["stale"][:, 0].any() and not a["stale"][-1, 0]
    if index == 1:
        assert (a["leader_seq"] == a["tick"]).sum() > 60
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


def test_the_compiled_schedule_is_the_python_loops(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """``LeanDrone.fly`` (the compiled ``run``: its phase, waits, skipped ticks, chunks)
    against the wall clock, fed by a thread at the plant's phase, with a signal every 23 ms
    (its handler runs, the interrupted tick is done): until the first tick at which an input
    came late (what a loaded machine may cause; none on an idle one), its records and link
    events are those of the Python node fed the same datagrams in time, tick by tick."""
    sc = swarm_settings(paper_scenario(1), 2.0, RATE)
    index, n_ticks = 3, 90
    feed = Feed(sc, index, seed=9)
    silent = set(range(20, 45))  # stale after 20 ticks of silence: twice in mid-chunk
    _sink, out = _port()
    ev_lean: list = []
    ev_py: list = []
    epoch = [0.0]
    lean_node, port = _node(sc, index, tmp_path, "lean", out, epoch, ev_lean)
    lean = LeanDrone(lean_node)
    lean.bind()
    grams = {}
    sock, _ = _port()
    epoch[0] = time.time() + 0.2
    dt = 1.0 / RATE

    def feeder() -> None:
        for k in range(n_ticks + 1):
            while time.time() < epoch[0] + (k + 0.1) * dt:
                time.sleep(0.0005)
            grams[k] = feed.datagrams(k, silent, forge=False)
            _send(sock, [port], grams[k])

    caught = []
    old = signal.signal(signal.SIGALRM, lambda *a: caught.append(1))
    signal.setitimer(signal.ITIMER_REAL, 0.023, 0.023)
    thread = threading.Thread(target=feeder)
    thread.start()
    try:
        lean.fly(epoch[0], n_ticks, 0, StopFlag())
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0, 0)
        signal.signal(signal.SIGALRM, old)
        thread.join()
    assert len(caught) > 20
    lean_node.ticks.close()
    dtype = scenario_drone_dtype(sc, index)
    b = read_records(tmp_path / "lean.ticks", dtype)
    assert b["tick"][-1] == n_ticks

    py, port_py = _node(sc, index, tmp_path, "py", out, epoch, ev_py)
    epoch[0] = time.time() + 0.05
    for k in range(n_ticks + 1):
        while time.time() < epoch[0] + (k + 0.3) * dt:
            time.sleep(0.0005)
        _send(sock, [port_py], grams[k])
        time.sleep(0.002)
        state = py.state(k, deadline=time.time() + 0.003)
        py.tick(k, state, wall=time.time())
    py.ticks.close()
    a = read_records(tmp_path / "py.ticks", dtype)
    # a tick of the flight whose inputs were not all the tick's own (a late datagram)
    heard = np.ones(b.size, dtype=bool)
    for n, (_, who) in enumerate(feed.sources):
        got = b["leader_seq"] if who == 0 else b["nb_seq"][:, n]
        heard &= (
            (got == b["tick"]) | np.isin(b["tick"], list(silent)) if n == 0 else got == b["tick"]
        )
    want_state = ~np.isin(b["tick"], [k for k in range(n_ticks + 1) if k % 17 == 3])
    heard &= (b["state_seq"] == b["tick"]) | ~want_state
    heard &= b["elapsed"] == 1
    first_late = int(np.argmin(heard)) if not heard.all() else b.size
    assert first_late > 0
    b = b[:first_late]
    _same_records(dtype, a[: b.size], b)
    upto = int(b["tick"][-1])
    assert [e for e in ev_lean if e[0] <= upto] == [e for e in ev_py if e[0] <= upto]
    if first_late == a.size:
        assert len(ev_lean) == 2


def test_a_stop_from_another_thread_ends_the_flight(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The stop flag set while the compiled schedule flies (the launcher gone: the
    lifeline thread) ends it within a chunk of ticks."""
    sc = swarm_settings(paper_scenario(1), 4.0, RATE)
    _sink, out = _port()
    node, _ = _node(sc, 2, tmp_path, "lean", out, [0.0], [])
    lean = LeanDrone(node)
    lean.bind()
    stop = StopFlag()
    threading.Timer(0.3, stop.set, args=("launcher gone",)).start()
    t = time.time()
    lean.fly(t, round(4.0 * RATE), 0, stop)
    took = time.time() - t
    assert 0.3 <= took < 0.3 + CHUNK / RATE + 0.5, took
    assert not stop.cells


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
