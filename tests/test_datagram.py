"""The UDP transport on loopback (``runtime.datagram``): real sockets, real node processes.

What it must keep of the Zenoh transport: a node hears only the keys it subscribed, and a
swarm flown over it is the run its logs replay (bit for bit) and, without a late message,
the engine's flight; datagrams from a stranger (garbage, unknown keys, forged messages) are
counted and never reach a trajectory."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from formflight.engines.sampled import simulate_sampled
from formflight.runtime.datagram import DatagramTransport, routes_for
from formflight.runtime.flight import run_swarm
from formflight.runtime.inputs import free_ports
from formflight.runtime.messages import Codec, drone_message
from formflight.runtime.options import SwarmOptions, swarm_settings
from formflight.runtime.report import SwarmRun, compare_positions, replay_dataset
from formflight.runtime.spec import node_keys, subscribers
from formflight.runtime.transport import drone_key, state_key
from formflight.scenario.model import paper_scenario


def _pair() -> tuple[DatagramTransport, DatagramTransport]:
    pa, pb = free_ports(2, udp=True)
    a = DatagramTransport(pa, {"k/1": [pb], "k/2": [pb], "k/none": []})
    b = DatagramTransport(pb, {})
    return a, b


def test_a_subscriber_gets_its_keys_only_and_waits_on_its_socket() -> None:
    a, b = _pair()
    got: list[tuple[str, bytes]] = []
    try:
        b.subscribe("k/1", lambda k, d: got.append((k, d)))
        assert not b.wait(0.01)  # nothing sent: the wait times out
        a.publish("k/1", b"one")
        a.publish("k/2", b"two")  # sent, but b did not subscribe to it
        a.publish("k/none", b"three")  # no subscriber: not sent at all
        assert b.wait(1.0)
        deadline = time.monotonic() + 2.0
        while b.foreign < 1 and time.monotonic() < deadline:
            b.pump()
            b.wait(0.05)
        assert got == [("k/1", b"one")]
        assert b.foreign == 1
        assert a.matched("k/1") and not a.matched("k/none") and a.peers() == 1
    finally:
        a.close()
        b.close()
    a.publish("k/1", b"after close")  # a closed transport sends nothing, quietly
    assert b.pump() == 0


def test_datagrams_that_are_no_message_of_a_key_are_counted_and_dropped() -> None:
    a, b = _pair()
    got: list[bytes] = []
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        b.subscribe("k/1", lambda k, d: got.append(d))
        for junk in (b"", b"\xff", b"\x03k/", b"\x03k/9xyz", os.urandom(300)):
            raw.sendto(junk, ("127.0.0.1", b.port))
        a.publish("k/1", b"real")
        deadline = time.monotonic() + 2.0
        while not got and time.monotonic() < deadline:
            b.wait(0.05)
            b.pump()
        assert got == [b"real"]
        assert b.foreign >= 4  # the random one may name no key either
    finally:
        raw.close()
        a.close()
        b.close()


def test_routes_send_each_key_to_its_subscribers_only() -> None:
    sc = paper_scenario(1)
    subs = subscribers(sc, "s")
    names = ["leader", "plant", *[f"drone-{i}" for i in range(1, 6)]]
    ports = {n: 1000 + k for k, n in enumerate(names)}
    for name in names:
        role, _, idx = name.partition("-")
        pubs = node_keys(sc, "s", role, int(idx) if idx else None)[1]
        routes = routes_for(subs, ports, pubs)
        for key, to in routes.items():
            for other in names:  # exactly those that subscribe to the key
                r, _, i = other.partition("-")
                wants = key in node_keys(sc, "s", r, int(i) if i else None)[0]
                assert (ports[other] in to) == wants, (name, key, other)
    assert routes_for(subs, ports, [state_key("s", 3)]) == {state_key("s", 3): [ports["drone-3"]]}


def _stranger(tmp: Path, stop: threading.Event, sent: list[int]) -> None:
    """Datagrams at drone 5's port once the run spec is written: garbage, and well-formed
    messages of its in-neighbour drone 3 under the right key, their tag made with another
    swarm key (forged)."""
    sc = paper_scenario(1)
    while not (specs := list(tmp.glob("formflight-swarm-*/spec.json"))) and not stop.is_set():
        time.sleep(0.02)
    if stop.is_set():
        return
    time.sleep(0.1)  # written whole
    spec = json.loads(specs[0].read_text())
    port = spec["ports"]["drone-5"]
    forger = Codec(os.urandom(32), spec["session"], sc.n_drones, sc.phi)
    head = drone_key(spec["swarm"], 3).encode()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        k = 0
        while not stop.is_set():
            msg = drone_message(3, k, np.full(sc.phi, 1e3), np.full(3, 1e3), time.time())
            for data in (os.urandom(80), bytes([len(head)]) + head + forger.encode(msg)):
                with contextlib.suppress(OSError):
                    s.sendto(data, ("127.0.0.1", port))
                    sent[0] += 1
            k += 1
            time.sleep(0.005)
    finally:
        s.close()


def test_a_swarm_over_udp_is_its_replay_and_the_engine_and_ignores_strangers(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sc = swarm_settings(paper_scenario(1), 2.0, 50.0)
    opts = SwarmOptions(progress=False, fork_server=True, keep_logs=True, transport="udp")
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    stop = threading.Event()
    sent = [0]
    stranger = threading.Thread(target=_stranger, args=(tmp_path, stop, sent))
    stranger.start()
    try:
        run = run_swarm(sc, os.urandom(32), "test", opts)
    finally:
        stop.set()
        stranger.join()
    assert isinstance(run, SwarmRun) and run.run_dir is not None
    assert run.transport == "udp"
    assert run.failures == []
    shutil.rmtree(run.run_dir)
    assert sent[0] > 100  # the stranger was there through the flight
    assert run.rejected.get("drone-5.0", {}).get("tag", 0) > 0, run.rejected  # forged: refused
    rep = replay_dataset(sc, run)
    assert float(np.nanmax(compare_positions(run.dataset, rep))) == 0.0
    if sum(int(r.deadline_misses) for r in run.links) == 0:
        assert float(np.nanmax(compare_positions(run.dataset, simulate_sampled(sc)))) == 0.0
