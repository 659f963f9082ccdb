"""A router killed mid-flight is named, on both sides, at the time it happened.

Two ``formflight router``s linked by ``--connect`` (two sites), launcher a (leader, plant,
drones 1-2) on router A, launcher b (drones 3-5) on router B; SIGKILL of router B a few
seconds into the flight. Launcher a reports that it lost the launcher on b, with b's
nodes and the flight time of b's last beat, and that b's logs never arrived (exit 1, the
results written); launcher b reports that it lost its router, keeps its nodes' logs in
the working folder and prints their statistics (exit 1), both well before the logs
timeout of a launcher that is merely slow.
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from formflight.runtime.linkwatch import LOST_AFTER, LOST_GRACE
from formflight.runtime.rendezvous import LOGS_TIMEOUT
from tests.test_swarm_hosts import (
    ENV,
    HOSTS,
    free_port,
    node_processes,
    scenario_file,
    start_router,
)

DURATION = 10.0  # s of flight
KILL_AT = 3.0  # s into the flight, roughly


@pytest.fixture(scope="module")
def cut_flight(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    tmp = tmp_path_factory.mktemp("cut")
    port, b_port = free_port(), free_port()
    f = scenario_file(tmp, port, HOSTS)
    out = tmp / "out"
    before = node_processes()
    a_router = start_router(port)
    b_router = start_router(b_port, port)
    b_tmp = tmp / "b-tmp"
    b_tmp.mkdir()
    common = ["--duration", f"{DURATION:g}", "--rate", "20", "--no-progress"]
    cmd = [sys.executable, "-m", "formflight", "swarm", str(f), *common]
    start = time.monotonic()
    try:
        a = subprocess.Popen(
            [*cmd, "--host", "a", "--out", str(out)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=ENV,
            cwd=tmp,
            start_new_session=True,
        )
        b = subprocess.Popen(
            [*cmd, "--host", "b", "--router", f"tcp/127.0.0.1:{b_port}"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**ENV, "TMPDIR": str(b_tmp)},
            cwd=tmp,
            start_new_session=True,
        )
        # the flight under way (launcher b's drones log ticks), then KILL_AT more
        deadline = time.monotonic() + 240
        while not _ticking(b_tmp):
            assert time.monotonic() < deadline and a.poll() is None and b.poll() is None
            time.sleep(0.1)
        time.sleep(KILL_AT)
        b_router.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        a_out, a_err = a.communicate(timeout=300)
        a_done = time.monotonic()
        b_out, b_err = b.communicate(timeout=120)
        b_done = time.monotonic()
    finally:
        for r in (a_router, b_router):
            if r.poll() is None:
                r.terminate()
            r.wait(10)
    return {
        "out": out,
        "tmp": tmp,
        "a": (a.returncode, a_out, a_err, a_done - killed),
        "b": (b.returncode, b_out, b_err, b_done - killed),
        "whole": b_done - start,
        "before": before,
    }


def _ticking(tmp: Path) -> bool:
    """Whether a drone of the launcher whose temporary folder is ``tmp`` logged a tick."""
    return any(p.stat().st_size > 0 for p in tmp.glob("formflight-swarm-*/drone-3.*.ticks"))


def _flight_time(text: str, pattern: str) -> float:
    m = re.search(pattern + r" at t = ([0-9.]+) s", text)
    assert m is not None, text[-3000:]
    return float(m.group(1))


def test_the_recorder_names_the_lost_launcher_and_when(cut_flight) -> None:  # type: ignore[no-untyped-def]
    rc, out, err, after = cut_flight["a"]
    text = out + err
    assert rc == 1, text[-3000:]
    t = _flight_time(text, r"lost the launcher on b \(3-5\)")
    assert 0.5 < t < DURATION - LOST_AFTER, t  # during the flight, not at its end
    assert "the logs of the launcher on b (3-5) never arrived: it was lost at" in text
    summary = (cut_flight["out"] / "summary.txt").read_text()
    assert "lost the launcher on b (3-5)" in summary
    # it did not sit out the whole logs timeout once b was known lost
    assert after < DURATION + LOST_GRACE + 30 < DURATION + LOGS_TIMEOUT, after


def test_the_cut_off_launcher_names_its_router_and_keeps_its_logs(cut_flight) -> None:  # type: ignore[no-untyped-def]
    rc, out, err, after = cut_flight["b"]
    text = out + err
    assert rc == 1, text[-3000:]
    t = _flight_time(text, r"this launcher lost its router \(tcp/127\.0\.0\.1:\d+\)")
    assert 0.5 < t < DURATION, t
    m = re.search(r"node logs are kept in (\S+)", text)
    assert m is not None, text[-3000:]
    kept = Path(m.group(1))
    assert kept.parent == cut_flight["tmp"] and kept.name.startswith("formflight-swarm-logs-b-")
    names = {p.name.split(".")[0] for p in kept.iterdir()}
    assert names == {"drone-3", "drone-4", "drone-5"}
    assert all(f"drone-{i} " in text for i in (3, 4, 5))  # the nodes' statistics
    assert after < DURATION + LOST_GRACE + 60, after


def test_no_node_outlives_the_cut(cut_flight) -> None:  # type: ignore[no-untyped-def]
    before = cut_flight["before"]
    end = time.monotonic() + 20.0
    while node_processes() - before and time.monotonic() < end:
        time.sleep(0.1)
    assert node_processes() - before == set()
