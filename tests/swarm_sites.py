"""A swarm across two sites on loopback, for the tests that cut it in flight.

Two ``formflight router``s linked by ``--connect``; launcher a (leader, plant, drones 1-2)
on router A writes the results, launcher b (drones 3-5) on router B; each launcher has its
own temporary folder (``TMPDIR``) and both work in one folder. :func:`fly_two_sites` starts
it all, waits until b's drones log ticks, runs the cut a few seconds later and collects
both launchers' exits.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tests.test_swarm_hosts import (
    ENV,
    HOSTS,
    free_port,
    node_processes,
    scenario_file,
    start_router,
)

DURATION = 8.0  # s of flight
KILL_AT = 3.0  # s after b's drones first tick, roughly


@dataclass
class Exit:
    """One launcher's end: status, stdout, stderr, seconds from the cut to its exit."""

    rc: int
    out: str
    err: str
    after: float

    @property
    def text(self) -> str:
        return self.out + self.err


@dataclass
class Sites:
    """The flight: its folders, the processes, and (after it) both exits."""

    tmp: Path
    out: Path
    a_tmp: Path
    b_tmp: Path
    routers: list[subprocess.Popen[str]] = field(default_factory=list)
    launchers: dict[str, subprocess.Popen[str]] = field(default_factory=dict)
    exits: dict[str, Exit] = field(default_factory=dict)
    before: set[int] = field(default_factory=set)
    b_router_port: int = 0

    def node_pid(self, site: str, role: str, index: int | None = None) -> int:
        """The pid of the node process ``role`` (drone ``index``) of launcher ``site``."""
        folder = str(self.a_tmp if site == "a" else self.b_tmp).encode()
        want = [b"formflight.runtime.child", role.encode()]
        if index is not None:
            want.append(b"--index\0" + str(index).encode() + b"\0")
        for pid in node_processes() - self.before:
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
            except OSError:
                continue
            if folder in cmd and all(w in cmd for w in want):
                return pid
        raise AssertionError(f"no {role} {index or ''} process of launcher {site}")


def _ticking(tmp: Path) -> bool:
    """Whether a drone of the launcher whose temporary folder is ``tmp`` logged a tick."""
    return any(p.stat().st_size > 0 for p in tmp.glob("formflight-swarm-*/drone-3.*.ticks"))


def fly_two_sites(tmp: Path, cut: Callable[[Sites], None]) -> Sites:
    """Fly the two-site swarm and ``cut`` it :data:`KILL_AT` s into the flight."""
    port, b_port = free_port(), free_port()
    f = scenario_file(tmp, port, HOSTS)
    s = Sites(tmp, tmp / "out", tmp / "a-tmp", tmp / "b-tmp", b_router_port=b_port)
    s.a_tmp.mkdir()
    s.b_tmp.mkdir()
    s.before = node_processes()
    s.routers = [start_router(port), start_router(b_port, port)]
    common = ["--duration", f"{DURATION:g}", "--rate", "20", "--no-progress"]
    common += ["--no-fork-server"]  # the node processes are found by their command line
    cmd = [sys.executable, "-m", "formflight", "swarm", str(f), *common]
    args = {
        "a": [*cmd, "--host", "a", "--out", str(s.out)],
        "b": [*cmd, "--host", "b", "--router", f"tcp/127.0.0.1:{b_port}"],
    }
    try:
        for site, argv in args.items():
            s.launchers[site] = subprocess.Popen(
                argv,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env={**ENV, "TMPDIR": str(s.a_tmp if site == "a" else s.b_tmp)},
                cwd=tmp,
                start_new_session=True,
            )
        deadline = time.monotonic() + 240
        while not _ticking(s.b_tmp):
            assert time.monotonic() < deadline, "the flight never started"
            assert all(p.poll() is None for p in s.launchers.values()), "a launcher ended"
            time.sleep(0.1)
        time.sleep(KILL_AT)
        cut(s)
        cut_at = time.monotonic()
        for site, proc in s.launchers.items():
            out, err = proc.communicate(timeout=300)
            s.exits[site] = Exit(proc.returncode, out, err, time.monotonic() - cut_at)
    finally:
        for p in [*s.launchers.values(), *s.routers]:
            if p.poll() is None:
                p.kill()
            p.wait(10)
    return s


def no_node_outlives(s: Sites, within: float = 20.0) -> set[int]:
    """The node processes of this flight still alive after ``within`` s (none, if well)."""
    end = time.monotonic() + within
    while node_processes() - s.before and time.monotonic() < end:
        time.sleep(0.1)
    return node_processes() - s.before


def merge(s: Sites, *kept: Path) -> subprocess.CompletedProcess[str]:
    """``formflight swarm-merge`` of the recorder's results with ``kept``."""
    return subprocess.run(
        [sys.executable, "-m", "formflight", "swarm-merge", str(s.out), *map(str, kept)],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=s.tmp,
        timeout=300,
    )
