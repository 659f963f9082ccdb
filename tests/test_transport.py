"""Transports (in-process and Zenoh on loopback) and rogue publishers on the swarm's keys."""

import os
import socket
import threading
import time
from collections import Counter

import numpy as np
import pytest

from formflight.runtime import free_ports, run_lockstep
from formflight.runtime.agent import DroneAgent, Inbox
from formflight.runtime.messages import (
    Codec,
    Gate,
    Kind,
    drone_message,
    leader_message,
    state_message,
)
from formflight.runtime.transport import (
    InProcessBus,
    ZenohTransport,
    control_key,
    drone_key,
    leader_key,
    state_key,
    zenoh_config,
    zenoh_credentials,
)
from formflight.scenario.model import paper_scenario

KEY = b"swarm key for the transport tests"
SESSION = 0xC0FFEE


def wait_until(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_in_process_bus_delivers_exact_keys_synchronously():
    bus = InProcessBus()
    a, b, c = bus.endpoint(), bus.endpoint(), bus.endpoint()
    got = []
    b.subscribe("formflight/s/drone/1", lambda k, d: got.append(("b", k, d)))
    c.subscribe("formflight/s/drone/2", lambda k, d: got.append(("c", k, d)))
    a.publish("formflight/s/drone/1", b"one")
    a.publish("formflight/s/drone/3", b"nobody")
    assert got == [("b", "formflight/s/drone/1", b"one")]
    b.close()
    a.publish("formflight/s/drone/1", b"after close")
    a.publish("formflight/s/drone/2", b"two")
    assert got[-1] == ("c", "formflight/s/drone/2", b"two") and len(got) == 2


def test_zenoh_config_is_loopback_only():
    cfg = str(zenoh_config(7447, [7448]))
    assert '"mode":"peer"' in cfg.replace(" ", "")
    assert "tcp/127.0.0.1:7447" in cfg and "tcp/127.0.0.1:7448" in cfg
    assert "0.0.0.0" not in cfg and "[::]" not in cfg


@pytest.fixture
def zenoh_sessions():
    opened = []

    def make(listen, connect=(), credentials=None, max_sessions=None):
        t = ZenohTransport(listen, connect, credentials, max_sessions)
        opened.append(t)
        return t

    yield make
    for t in opened:
        t.close()


def test_zenoh_pair_on_loopback(zenoh_sessions):
    pa, pb = free_ports(2)
    a = zenoh_sessions(pa)
    b = zenoh_sessions(pb, [pa])  # b dials a: the only link
    got, other = [], []
    lock = threading.Lock()

    def on(k, d):
        with lock:
            got.append((k, d, time.perf_counter()))

    b.subscribe("formflight/t/drone/1", on)
    b.subscribe("formflight/t/drone/9", lambda k, d: other.append(d))
    assert a.wait_links(1, ["formflight/t/drone/1"], timeout=10)
    assert b.peers() == 1
    sent = []
    for i in range(50):
        sent.append(time.perf_counter())
        a.publish("formflight/t/drone/1", i.to_bytes(2, "little"))
        a.publish("formflight/t/drone/2", b"not subscribed")
        time.sleep(0.002)
    assert wait_until(lambda: len(got) == 50)
    assert [int.from_bytes(d, "little") for _, d, _ in got] == list(range(50))
    assert {k for k, _, _ in got} == {"formflight/t/drone/1"}
    assert other == []
    lat = np.array([g[2] for g in got]) - np.array(sent)
    assert np.median(lat) < 0.05  # loopback: well under a millisecond when the box is idle


def test_zenoh_rogue_publisher_changes_nothing(zenoh_sessions):
    """A stranger links to the victim and the legitimate publisher and publishes on the
    swarm's keys: forged, wrongly keyed, replayed, non-neighbour, other-run and garbage
    messages. The victim accepts exactly the legitimate stream; every rogue message is
    refused and counted."""
    sc = paper_scenario(1)
    codec = Codec(KEY, SESSION, 5, 4)
    swarm = "test"
    victim_agent = DroneAgent(sc, 3)  # hears drones 1 and 2
    gate = Gate(codec, victim_agent.sources())
    inbox = Inbox(gate, history=None)
    pl, pv, pr = free_ports(3)
    legit = zenoh_sessions(pl)
    victim = zenoh_sessions(pv, [pl])
    rogue = zenoh_sessions(pr, [pv, pl])
    for j in victim_agent.neighbours:
        victim.subscribe(drone_key(swarm, j), inbox.deliver)
    captured = []
    rogue.subscribe(drone_key(swarm, 1), lambda k, d: captured.append(d))
    assert legit.wait_links(2, [drone_key(swarm, 1), drone_key(swarm, 2)], timeout=15)
    assert rogue.wait_links(2, [drone_key(swarm, 1)], timeout=15)

    def send_legit(seqs):
        for s in seqs:
            for j in (1, 2):
                msg = drone_message(j, s, np.full(4, s * 0.01), np.array([j, s, 0.0]))
                legit.publish(drone_key(swarm, j), codec.encode(msg))
            time.sleep(0.001)

    send_legit(range(1, 11))
    # every genuine message has reached the victim before the rogue replays any of them
    assert wait_until(
        lambda: (
            len(captured) >= 5
            and gate.last.get((Kind.DRONE, 1, 1)) == 10
            and gate.last.get((Kind.DRONE, 2, 2)) == 10
        ),
        timeout=30,
    ), (
        len(captured),
        gate.last,
        dict(gate.rejected),
    )
    time.sleep(0.1)
    genuine = list(captured)  # before the rogue's own messages loop back to it
    forger = Codec(b"a key the rogue made up itself", SESSION, 5, 4)
    other_run = Codec(KEY, SESSION + 1, 5, 4)
    attack = Counter()

    def hit(key, data, why):
        rogue.publish(key, data)
        attack[why] += 1

    for s in range(11, 16):
        bogus = drone_message(1, s, np.full(4, 99.0), np.full(3, 1e6))
        hit(drone_key(swarm, 1), forger.encode(bogus), "tag")
        hit(drone_key(swarm, 1), codec.encode(bogus)[:-32], "length")  # tag stripped
        hit(drone_key(swarm, 2), other_run.encode(bogus), "session")
        stranger = drone_message(4, s, np.full(4, 5.0), np.full(3, 5.0))  # not a neighbour
        hit(drone_key(swarm, 1), codec.encode(stranger), "not-neighbour")
        lead = leader_message(s, np.zeros(4), np.zeros(3))  # drone 3 does not hear the leader
        hit(drone_key(swarm, 2), codec.encode(lead), "not-neighbour")
        hit(drone_key(swarm, 1), os.urandom(120), "rand")
    for old in genuine:  # replays of genuine traffic
        hit(drone_key(swarm, 1), old, "replay")
    hit(drone_key(swarm, 1), b"", "truncated")
    send_legit(range(11, 21))
    total_attack = sum(attack.values())
    assert wait_until(
        lambda: (
            gate.last.get((Kind.DRONE, 1, 1)) == 20
            and gate.last.get((Kind.DRONE, 2, 2)) == 20
            and sum(gate.rejected.values()) == total_attack
        ),
        timeout=30,  # a loaded 2-core machine
    ), (dict(gate.last), dict(gate.rejected), dict(attack))
    # exactly the legitimate stream, in order, with its values
    for j in (1, 2):
        ring = inbox._store[(Kind.DRONE, j, j)]
        assert sorted(ring) == list(range(1, 21))
        for s, m in ring.items():
            np.testing.assert_array_equal(m.alpha, np.full(4, s * 0.01))
            np.testing.assert_array_equal(m.position, [j, s, 0.0])
    rej = dict(gate.rejected)
    rand = rej.pop("magic", 0) + rej.pop("truncated", 0) + rej.pop("length", 0)
    rand += rej.pop("version", 0) + rej.pop("tag", 0)
    assert rej == {
        "session": attack["session"],
        "not-neighbour": attack["not-neighbour"],
        "replay": attack["replay"],
    }
    assert rand == attack["tag"] + attack["length"] + attack["rand"] + attack["truncated"]


def test_rogue_on_the_bus_leaves_the_swarm_trajectory_unchanged():
    """The whole swarm in lockstep with a rogue that captures everything on the bus and,
    before every tick, replays old traffic on every key, forges with its own key,
    re-publishes a non-neighbour's genuine messages on a neighbour's key and signs for a
    different run: the trajectory is bit for bit the clean one; every node counts."""
    sc = paper_scenario(2).with_settings(mode="sampled", rate_hz=50.0, sample_interval=0.02)
    n_ticks = 40
    swarm = "rogue-test"
    clean = run_lockstep(sc, n_ticks, key=KEY, session=SESSION, swarm=swarm)
    bus = InProcessBus()
    tapes: list[tuple[int, str, bytes]] = []
    tick = [0]
    tap = bus.endpoint()  # subscribed first to every key: sees every publication first
    keys = [leader_key(swarm)]
    keys += [f(swarm, i) for i in range(1, 6) for f in (drone_key, state_key, control_key)]
    for key in keys:
        tap.subscribe(key, lambda k, d: tapes.append((tick[0], k, d)))
    forger = Codec(b"the rogue's own key, 32 bytes.", SESSION, 5, 4)
    other_run = Codec(KEY, SESSION + 1, 5, 4)
    rogue = bus.endpoint()
    sent = Counter()

    def attack(k):
        tick[0] = k
        old = [(key, d) for t, key, d in list(tapes) if t == k - 2]
        for key, d in old:  # replay everything published two ticks ago
            rogue.publish(key, d)
            sent["replay"] += 1
        for j in range(1, 6):
            fake = drone_message(j, k + 1, np.full(4, 7.0), np.full(3, -50.0))
            rogue.publish(drone_key(swarm, j), forger.encode(fake))
            rogue.publish(drone_key(swarm, j), other_run.encode(fake))
            st = state_message(j, k, np.full(3, 1e3), np.zeros(3))
            rogue.publish(state_key(swarm, j), forger.encode(st))
            sent["tag"] += 2
            sent["session"] += 1
        for key, d in old:  # drone 4's genuine messages on drone 1's key
            if key == drone_key(swarm, 4):
                rogue.publish(drone_key(swarm, 1), d)
                sent["not-neighbour"] += 1
        rogue.publish(leader_key(swarm), forger.encode(leader_message(k, np.ones(4), np.ones(3))))
        rogue.publish(control_key(swarm, 3), b"\x00" * 92)
        sent["tag"] += 1
        sent["magic"] += 1

    dirty = run_lockstep(
        sc, n_ticks, key=KEY, session=SESSION, swarm=swarm, bus=bus, before_tick=attack
    )
    np.testing.assert_array_equal(dirty.x, clean.x)
    np.testing.assert_array_equal(dirty.u, clean.u)
    np.testing.assert_array_equal(dirty.alpha, clean.alpha)
    np.testing.assert_array_equal(dirty.phat, clean.phat)
    gates = [n.gate for n in dirty.drones.values()]
    assert dirty.plant is not None
    gates.append(dirty.plant.gate)
    total = Counter()
    for g in gates:
        total.update(g.rejected)
    assert all(sum(g.rejected.values()) > 0 for g in gates)
    assert total["replay"] > 0 and total["tag"] > 0 and total["session"] > 0
    assert total["not-neighbour"] > 0 and total["magic"] > 0
    assert sum(n.gate.rejected["replay"] for n in clean.drones.values()) == 0


CREDS = zenoh_credentials(KEY, SESSION)


def test_credentials_come_from_the_key_and_the_run():
    user, password = CREDS
    assert user == "formflight" and len(password) == 64 and KEY.hex() not in password
    assert zenoh_credentials(KEY, SESSION + 1) != CREDS
    assert zenoh_credentials(b"another swarm key, 32 bytes long", SESSION) != CREDS
    cfg = str(zenoh_config(7447, [], CREDS, "/proc/self/fd/3", max_sessions=5))
    for part in ('"accept_timeout":2000', '"max_sessions":5', '"max_message_size":65536'):
        assert part in cfg.replace(" ", "")


def test_unauthenticated_peers_are_refused_at_the_handshake(zenoh_sessions):
    """Peers without the swarm's credentials (none, or derived from another key) never get
    a session with a node; one with them does, even after the others tried."""
    pa, pb, pc, pd = free_ports(4)
    a = zenoh_sessions(pa, credentials=CREDS)
    stranger = zenoh_sessions(pc, [pa])
    wrong = zenoh_sessions(pd, [pa], credentials=zenoh_credentials(b"x" * 32, SESSION))
    time.sleep(1.0)  # both keep retrying meanwhile
    b = zenoh_sessions(pb, [pa], credentials=CREDS)
    assert wait_until(lambda: b.peers() == 1, timeout=20)
    time.sleep(0.5)
    assert a.peers() == 1 and stranger.peers() == 0 and wrong.peers() == 0


def test_idle_raw_connections_do_not_lock_a_node_out(zenoh_sessions):
    """A local process holds 300 idle TCP connections to a node's port (they never start a
    handshake): the node keeps delivering its existing link's messages, and a peer that
    dials it meanwhile still gets a session (Zenoh's defaults held it out ~10 s)."""
    pa, pb, pc = free_ports(3)
    a = zenoh_sessions(pa, credentials=CREDS)
    c = zenoh_sessions(pc, [pa], credentials=CREDS)
    got = []
    a.subscribe("formflight/t/drone/1", lambda k, d: got.append(d))
    assert c.wait_links(1, ["formflight/t/drone/1"], timeout=20)
    held = []
    try:
        for _ in range(300):
            s = socket.create_connection(("127.0.0.1", pa), timeout=5)
            held.append(s)
        b = zenoh_sessions(pb, [pa], credentials=CREDS)
        for i in range(100):
            c.publish("formflight/t/drone/1", i.to_bytes(2, "little"))
            time.sleep(0.005)
        assert wait_until(lambda: b.peers() == 1, timeout=30)
        assert wait_until(lambda: len(got) == 100, timeout=10), len(got)
    finally:
        for s in held:
            s.close()
