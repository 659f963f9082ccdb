"""Launcher, drone and plant kills on the two-site swarm of :mod:`tests.swarm_sites`:
each named with the flight time it happened, exit 1, no node and no temporary folder
left, no node's logs lost.

- SIGKILL of launcher b: the recorder (a) names the lost launcher and when, writes the
  results and keeps its own logs; b's janitor keeps b's nodes' logs in the working
  folder (naming b's death as a fault) and removes b's temporary folder;
  ``formflight swarm-merge`` puts them into a's results.
- SIGKILL of b's drone 4, then of a's plant: b names drone 4's death and when; a names
  the plant's and gives up (no results without the plant's record), b hears it, and both
  keep their nodes' logs in the working folder.
"""

from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from formflight.runtime.kept import read_meta
from formflight.runtime.linkwatch import LOST_AFTER
from tests.swarm_sites import DURATION, Sites, fly_two_sites, merge, no_node_outlives


def _t(text: str, pattern: str) -> float:
    m = re.search(pattern + r".*?[ (]t = ([0-9.]+) s", text)
    assert m is not None, text[-3000:]
    return float(m.group(1))


def _kept(s: Sites, host: str) -> list[Path]:
    return sorted(s.tmp.glob(f"formflight-swarm-logs-{host}-*"))


@pytest.fixture(scope="module")
def launcher_killed(tmp_path_factory: pytest.TempPathFactory) -> Sites:
    def kill_launcher_b(s: Sites) -> None:
        s.launchers["b"].send_signal(signal.SIGKILL)

    return fly_two_sites(tmp_path_factory.mktemp("launcher"), kill_launcher_b)


def test_a_killed_launcher_is_named_and_its_logs_are_kept(launcher_killed: Sites) -> None:
    s = launcher_killed
    a, b = s.exits["a"], s.exits["b"]
    assert b.rc == -signal.SIGKILL
    assert a.rc == 1, a.text[-3000:]
    t = _t(a.text, r"lost the launcher on b \(3-5\)")
    assert 0.5 < t < DURATION - LOST_AFTER, t
    assert no_node_outlives(s) == set()
    end = time.monotonic() + 30.0  # the janitor waits for b's nodes, then keeps and cleans
    while (list(s.b_tmp.iterdir()) or not _kept(s, "b")) and time.monotonic() < end:
        time.sleep(0.2)
    assert list(s.b_tmp.iterdir()) == [] and list(s.a_tmp.iterdir()) == []
    (kept,) = _kept(s, "b")
    meta = read_meta(kept)
    assert meta.host == "b" and meta.nodes == "3-5"
    (death,) = [w for _, w, f in meta.events if f and "without cleaning up" in w]
    assert 0.5 < _t(death, "this launcher ended") < DURATION
    done = merge(s, kept)
    assert done.returncode == 0, done.stdout + done.stderr
    with xr.open_dataset(s.out / "swarm.nc") as ds:
        alpha = ds["alpha"].values
    # b's drones' records up to its death are in the results now
    assert np.isfinite(alpha[: len(alpha) // 4, 2:]).all()
    assert "[b] this launcher ended" in (s.out / "summary.txt").read_text()


@pytest.fixture(scope="module")
def nodes_killed(tmp_path_factory: pytest.TempPathFactory) -> Sites:
    def kill_drone_then_plant(s: Sites) -> None:
        os.kill(s.node_pid("b", "drone", 4), signal.SIGKILL)
        time.sleep(1.5)
        os.kill(s.node_pid("a", "plant"), signal.SIGKILL)

    return fly_two_sites(tmp_path_factory.mktemp("nodes"), kill_drone_then_plant)


def test_killed_drone_and_plant_are_named_and_no_logs_are_lost(nodes_killed: Sites) -> None:
    s = nodes_killed
    a, b = s.exits["a"], s.exits["b"]
    assert a.rc == 1 and b.rc == 1, a.text[-2000:] + b.text[-2000:]
    t_plant = _t(a.text, r"the plant process killed by SIGKILL")
    t_drone = _t(b.text, r"drone-4 stopped before the end: killed by SIGKILL")
    assert 0.5 < t_drone < t_plant < DURATION, (t_drone, t_plant)
    assert "the recorder gave up" in b.text
    assert no_node_outlives(s) == set()
    assert list(s.a_tmp.iterdir()) == list(s.b_tmp.iterdir()) == []
    for host, nodes in (
        ("a", {"leader", "plant", "drone-1", "drone-2"}),
        ("b", {"drone-3", "drone-4", "drone-5"}),
    ):
        (kept,) = _kept(s, host)
        names = {p.name.split(".")[0] for p in kept.iterdir() if p.suffix == ".ticks"}
        assert nodes <= names, (host, names)
        assert f"node logs are kept in {kept}" in (a if host == "a" else b).text
    (b_kept,) = _kept(s, "b")
    assert any("drone-4 stopped before the end" in f for f in read_meta(b_kept).failures)
