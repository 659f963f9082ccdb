"""Faults nobody asked for are reported: real processes, real signals, real Zenoh.

One short flight at 50 Hz in which, from outside the launcher, the leader is stopped
(SIGSTOP) for 3 s, drone 3 for 1.5 s, drone 4 gets SIGTERM and drone 5 SIGKILL. Every one
of them must be an event of the report, the launcher must exit non-zero with a one-line
summary, and the dataset must hold what the stalled drone held (NaN only for the dead).
The assertions wait on conditions with generous timeouts and never on a tight timing.
"""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from formflight.results.output import load_dataset
from formflight.runtime.lockstep import Incarnation, Timing
from formflight.runtime.readback import hold_skipped, skipped_ticks
from formflight.runtime.records import drone_dtype

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def test_skipped_ticks_hold_the_drones_values():
    """Ticks a running drone jumped over are flagged and hold the value it had; ticks
    before, between and after its lifetimes stay NaN (down)."""
    dt = drone_dtype(1, 2)

    def recs(ticks):
        r = np.zeros(len(ticks), dt)
        r["tick"] = ticks
        r["alpha"] = np.array(ticks, dtype=float)[:, None] * [1.0, -1.0]
        return r

    timing = Timing(
        {1: [Incarnation(0, recs([0, 1, 4, 5])), Incarnation(8, recs([8, 9]))]},
        np.zeros((10, 1), dtype=np.int64),
    )
    skipped = skipped_ticks(timing, 10, 1)
    np.testing.assert_array_equal(np.flatnonzero(skipped[:, 0]), [2, 3])
    alpha = np.full((10, 1, 2), np.nan)
    for inc in timing.drones[1]:
        alpha[inc.ticks["tick"], 0] = inc.ticks["alpha"]
    held = hold_skipped(alpha, skipped)
    np.testing.assert_array_equal(held[2:4, 0], [[4.0, -4.0], [4.0, -4.0]])  # held till 4
    assert np.isnan(held[6:8, 0]).all()  # down between its two lifetimes
    np.testing.assert_array_equal(held[[0, 1, 4, 5, 8, 9]], alpha[[0, 1, 4, 5, 8, 9]])


def _node_pid(launcher: int, role: str, index: int | None = None) -> int | None:
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid != launcher or b"formflight.runtime.child" not in argv or b"--standby" in argv:
            continue
        i = argv.index(b"formflight.runtime.child")
        if argv[i + 1].decode() == role and (
            index is None or argv[argv.index(b"--index") + 1] == str(index).encode()
        ):
            return int(d.name)
    return None


def _wait(cond, timeout: float, step: float = 0.05):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(step)
    return None


@pytest.fixture(scope="module")
def faulty_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("faults")
    before = set(Path("/tmp").glob("formflight-swarm-*"))
    cmd = [sys.executable, "-m", "formflight", "swarm", "paper", "--duration", "9"]
    cmd += ["--no-fork-server"]  # the node processes are found as the launcher's children
    cmd += ["--rate", "50", "--no-progress", "--no-compare", "--replay", "--out", str(out)]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        # the flight has started once the plant logged its first ticks
        run_dir = _wait(
            lambda: next(
                (
                    d
                    for d in set(Path("/tmp").glob("formflight-swarm-*")) - before
                    if (d / "plant.0.ticks").exists() and (d / "plant.0.ticks").stat().st_size
                ),
                None,
            ),
            timeout=120,
        )
        assert run_dir is not None, "the swarm did not start"
        pids = {
            name: _wait(lambda r=role, i=index: _node_pid(proc.pid, r, i), timeout=10)
            for name, role, index in (
                ("leader", "leader", None),
                ("drone-3", "drone", 3),
                ("drone-4", "drone", 4),
                ("drone-5", "drone", 5),
            )
        }
        assert all(pids.values()), pids
        time.sleep(0.5)
        os.kill(pids["leader"], signal.SIGSTOP)
        os.kill(pids["drone-3"], signal.SIGSTOP)
        time.sleep(1.5)
        os.kill(pids["drone-3"], signal.SIGCONT)
        time.sleep(1.5)
        os.kill(pids["leader"], signal.SIGCONT)
        time.sleep(0.5)
        os.kill(pids["drone-4"], signal.SIGTERM)
        os.kill(pids["drone-5"], signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, stdout, stderr, out


def test_every_fault_is_an_event_and_fails_the_run(faulty_run):
    rc, _, stderr, out = faulty_run
    assert rc == 1, stderr[-3000:]
    summary = (out / "summary.txt").read_text()
    events = summary[summary.index("events:") :]
    assert re.search(r"FAULT: leader stalled [0-9.]+ s", events)
    assert re.search(r"FAULT: drone-3 stalled [0-9.]+ s", events)
    assert "FAULT: drone-4 stopped before the end: stopped by SIGTERM (exit status 143)" in events
    assert "FAULT: drone-5 stopped before the end: killed by SIGKILL" in events
    stalls = [float(x) for x in re.findall(r"leader stalled ([0-9.]+) s", events)]
    assert stalls and 2.0 < stalls[0] < 5.0  # stopped 3 s: reported as such
    last = stderr.strip().splitlines()[-1]  # one line naming every fault
    assert last.startswith("error: 4 swarm fault(s):") and "max |e| at the end" in last
    # drones 4 and 5 are down and their plant commanded zero: the run diverges, and says so
    end = float(re.search(r"max \|e\| at the end ([0-9.e+-]+) m", last).group(1))
    assert end > 100.0 and "the results were written" in last
    for node in ("leader", "drone-3", "drone-4", "drone-5"):
        assert node in last


def test_the_dataset_holds_what_a_stalled_drone_held(faulty_run):
    _, stdout, _, out = faulty_run
    ds = load_dataset(out / "swarm.nc")
    skipped = ds["skipped"].values
    assert ds["skipped"].attrs["long_name"].startswith("tick skipped")
    assert "units" in ds["skipped"].attrs
    assert skipped[:, 2].sum() >= 10  # drone 3 jumped over its stopped ticks ...
    alpha, t = ds["alpha"].values, ds["time"].values
    assert np.isfinite(alpha[:, :3]).all()  # ... and drones 1-3 were never down
    assert np.isfinite(ds["p_hat"].values[:, :3]).all()
    assert np.isnan(alpha[t > t[-1] - 1.0, 3:]).all()  # drones 4, 5 were stopped: down
    assert not skipped[np.isnan(alpha[..., 0])].any()
    # the replay still reproduces the run bit for bit
    line = next(s for s in stdout.splitlines() if "p_distributed - p_replay" in s)
    assert max(float(x) for x in re.findall(r"\d: ([0-9.e+-]+)", line)) <= 1e-9
