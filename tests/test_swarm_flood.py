"""A connection flood on the swarm's own ports, for real: a flight of the paper's swarm
while threads keep opening TCP connections to every node's loopback port (a handshake
of garbage, then closed). What it does to the links depends on the machine; what the
swarm guarantees is that whatever its links lost or used late beyond the bounds of
:func:`~formflight.runtime.linkstats.degraded` is named in the summary, and that the run
fails (exit 1) exactly when some link lost more than ``LOSS_FAULT`` -- never "events:
none" over a degraded link."""

from __future__ import annotations

import csv
import json
import re
import socket
import subprocess
import sys
import threading
import time
from dataclasses import fields
from pathlib import Path
from typing import Any

from formflight.runtime.linkstats import LinkStats, degraded
from tests.test_swarm_hosts import ENV, ROOT

DURATION = 5.0  # s of flight
RATE = 50.0  # Hz
HELD = 500  # connections each flood thread keeps open


def _value(text: str, kind: Any) -> Any:
    if text == "":
        return None
    if "int" in str(kind):
        return int(text)
    if "float" in str(kind):
        return float(text)
    return text


def _links(path: Path) -> list[LinkStats]:
    types = {f.name: f.type for f in fields(LinkStats)}
    with path.open() as fh:
        return [
            LinkStats(**{k: _value(v, types[k]) for k, v in row.items()})
            for row in csv.DictReader(fh)
        ]


def _flood(port: int, stop: threading.Event, count: list[int]) -> None:
    """Keep :data:`HELD` connections open to ``port`` (each a handshake of garbage),
    opening a new one for each the node closes."""
    held: list[socket.socket] = []
    try:
        while not stop.is_set():
            while len(held) < HELD and not stop.is_set():
                try:
                    s = socket.create_connection(("127.0.0.1", port), timeout=0.2)
                    s.sendall(b"\x16\x03\x01" + bytes(61))
                    s.setblocking(False)
                    held.append(s)
                    count[0] += 1
                except OSError:
                    break
            for s in list(held):
                try:
                    if s.recv(4096) == b"":
                        raise OSError("closed")
                except BlockingIOError:
                    continue
                except OSError:
                    s.close()
                    held.remove(s)
            time.sleep(0.01)
    finally:
        for s in held:
            s.close()


def test_a_flooded_transport_is_named_and_past_its_bound_fails_the_run(tmp_path: Path) -> None:
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "formflight", "swarm", str(ROOT / "examples" / "paper.toml")]
    cmd += ["--duration", f"{DURATION:g}", "--rate", f"{RATE:g}", "--no-progress"]
    cmd += ["--transport", "zenoh"]  # a flood of TCP connections at Zenoh's listening port
    proc = subprocess.Popen(
        [*cmd, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**ENV, "TMPDIR": str(tmp)},
    )
    stop = threading.Event()
    count = [0]
    threads: list[threading.Thread] = []
    try:
        deadline = time.monotonic() + 120
        while not (specs := list(tmp.glob("formflight-swarm-*/spec.json"))):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.05)
        time.sleep(0.2)  # written whole
        plant = json.loads(specs[0].read_text())["ports"]["plant"]
        threads = [threading.Thread(target=_flood, args=(plant, stop, count)) for _ in range(4)]
        for t in threads:
            t.start()
        so, se = proc.communicate(timeout=300)
    finally:
        stop.set()
        for t in threads:
            t.join()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    print(
        "FLOOD",
        count[0],
        proc.returncode,
        [w[:90] for _, w, _ in degraded(_links(out / "links.csv"), 251, 0.02)],
    )
    assert count[0] > 200, count  # the flood was real: connections accepted and dropped
    rows = _links(out / "links.csv")
    summary = (out / "summary.txt").read_text()
    # nodes the load stalled or stopped are named as such, and their links with them
    faults = [ln.split("FAULT: ", 1)[1] for ln in summary.splitlines() if "FAULT: " in ln]
    stalled = {
        m
        for f in faults
        if not f.startswith("link ")
        for m in re.findall(r"\b(?:leader|plant|drone-\d+)\b", f)
    }
    named = degraded(rows, round(DURATION * RATE) + 1, 1.0 / RATE, stalled)
    for _, what, _ in named:
        assert what in summary, (what, summary[-2000:])
    if named:
        assert "events: none" not in summary
    # exit 1 when a link lost past the bound; otherwise only for a fault the summary names
    # (a node stalled by the load, say), and 0, 3 or 4 as for any flight
    faulty = any(fault for _, _, fault in named)
    said = (proc.returncode, so[-1500:], se[-1500:])
    if faulty:
        assert proc.returncode == 1, said
    elif proc.returncode == 1:
        assert "FAULT: " in summary, said
    else:
        assert proc.returncode in (0, 3, 4), said
