"""A router killed mid-flight is named, on both sides, at the time it happened.

The two-site swarm of :mod:`tests.swarm_sites`; SIGKILL of router B a few seconds into the
flight. Launcher a reports that it lost the launcher on b, with b's
nodes and the flight time of b's last beat, and that b's logs never arrived (exit 1, the
results written); launcher b reports that it lost its router, keeps its nodes' logs in
the working folder and prints their statistics (exit 1), both well before the logs
timeout of a launcher that is merely slow. ``formflight swarm-merge`` then puts b's kept
logs into a's results.
"""

from __future__ import annotations

import re
import signal
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from formflight.runtime.kept import META, read_meta
from formflight.runtime.linkwatch import LOST_AFTER, LOST_GRACE
from formflight.runtime.rendezvous import LOGS_TIMEOUT
from tests.swarm_sites import DURATION, Sites, fly_two_sites, merge, no_node_outlives


@pytest.fixture(scope="module")
def cut_flight(tmp_path_factory: pytest.TempPathFactory) -> Sites:
    def kill_router_b(s: Sites) -> None:
        s.routers[1].send_signal(signal.SIGKILL)

    return fly_two_sites(tmp_path_factory.mktemp("cut"), kill_router_b)


def _flight_time(text: str, pattern: str) -> float:
    m = re.search(pattern + r" at t = ([0-9.]+) s", text)
    assert m is not None, text[-3000:]
    return float(m.group(1))


def _kept(text: str) -> Path:
    m = re.search(r"node logs are kept in (\S+)", text)
    assert m is not None, text[-3000:]
    return Path(m.group(1))


def test_the_recorder_names_the_lost_launcher_and_when(cut_flight: Sites) -> None:
    a = cut_flight.exits["a"]
    assert a.rc == 1, a.text[-3000:]
    t = _flight_time(a.text, r"lost the launcher on b \(3-5\)")
    assert 0.5 < t < DURATION - LOST_AFTER, t  # during the flight, not at its end
    assert "the logs of the launcher on b (3-5) never arrived: it was lost at" in a.text
    summary = (cut_flight.out / "summary.txt").read_text()
    assert "lost the launcher on b (3-5)" in summary
    # it did not sit out the whole logs timeout once b was known lost
    assert a.after < DURATION + LOST_GRACE + 30 < DURATION + LOGS_TIMEOUT, a.after
    # it kept its own logs for a merge: the run spec, the scenario, whose logs it lacks
    rec = read_meta(cut_flight.out / "logs")
    assert rec.recorder and [(m.host, m.nodes) for m in rec.missing] == [("b", "3-5")]


def test_the_cut_off_launcher_names_its_router_and_keeps_its_logs(cut_flight: Sites) -> None:
    b = cut_flight.exits["b"]
    assert b.rc == 1, b.text[-3000:]
    t = _flight_time(b.text, r"this launcher lost its router \(tcp/127\.0\.0\.1:\d+\)")
    assert 0.5 < t < DURATION, t
    kept = _kept(b.text)
    assert kept.parent == cut_flight.tmp and kept.name.startswith("formflight-swarm-logs-b-")
    names = {p.name.split(".")[0] for p in kept.iterdir() if p.name != META}
    assert names == {"drone-3", "drone-4", "drone-5"}
    assert read_meta(kept).host == "b"
    assert all(f"drone-{i} " in b.text for i in (3, 4, 5))  # the nodes' statistics
    assert b.after < DURATION + LOST_GRACE + 60, b.after


def test_the_kept_logs_merge_into_the_results(cut_flight: Sites) -> None:
    kept = _kept(cut_flight.exits["b"].text)
    with xr.open_dataset(cut_flight.out / "swarm.nc") as ds:
        before = ds["alpha"].values
    assert np.isnan(before[:, 2:]).all()  # drones 3-5: no records without b's logs
    done = merge(cut_flight, kept)
    assert done.returncode == 0, done.stdout + done.stderr
    with xr.open_dataset(cut_flight.out / "swarm.nc") as ds:
        after = ds["alpha"].values
        events = ds.attrs["events"]
    # b's drones flew on, cut off: their records are there now, the others' unchanged
    assert np.isfinite(after[: len(after) // 4, 2:]).all()
    np.testing.assert_array_equal(after[:, :2], before[:, :2])
    assert "merged after the flight" in events and "lost the launcher on b" in events
    summary = (cut_flight.out / "summary.txt").read_text()
    assert "[b] this launcher lost its router" in summary
    # b's drones 3 and 4 named the links from a's drones that fell silent, in flight
    t_router = _flight_time(summary, r"\[b\] this launcher lost its router \(tcp/[0-9.:]+\)")
    for link in ("1->3", "2->3", "2->4"):
        m = re.search(rf"t = +([0-9.]+) s  \[b\] link {link} silent: nothing heard", summary)
        assert m is not None, summary[-3000:]
        assert abs(float(m.group(1)) - t_router) < 2.0, (link, m.group(1), t_router)
    assert read_meta(cut_flight.out / "logs").missing == []
    again = merge(cut_flight, kept)  # nothing is missing any more
    assert again.returncode == 2 and "in the results already" in again.stderr


def test_no_node_or_temporary_folder_outlives_the_cut(cut_flight: Sites) -> None:
    assert no_node_outlives(cut_flight) == set()
    assert list(cut_flight.a_tmp.iterdir()) == list(cut_flight.b_tmp.iterdir()) == []
