"""The ``[network]`` model in the distributed runtime: the same messages as the engine.

In one process (lockstep, every message on time) the runtime's fault-injecting layer must
give the sampled engine's flight with every feature of the table on; a real ``formflight
swarm`` flight (processes over Zenoh) must drop exactly the engine's messages per link,
fly the engine's flight up to the real deadline misses it reports, and replay bit for bit.
"""

import csv
import os
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from formflight.engines.sampled import simulate_sampled
from formflight.network import Delay, Dropout, Switching, Trigger
from formflight.results.output import load_dataset
from formflight.runtime.lockstep import run_lockstep
from formflight.runtime.options import swarm_settings
from formflight.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
LOSSY = ROOT / "examples" / "lossy-paper.toml"

PAPER = ((0, 1, 1.0), (1, 2, 1.0), (1, 3, 1.0), (2, 3, 1.0), (2, 4, 1.0), (3, 5, 1.0))
CHAIN = ((0, 1, 1.0), (1, 2, 1.0), (2, 3, 1.0), (3, 4, 1.0), (4, 5, 1.0))


def _positions(res, sc) -> np.ndarray:
    s = sc.simulation
    k = np.minimum(np.round(s.times * s.rate_hz).astype(int), res.x.shape[0] - 1)
    return res.p[k]


def test_lockstep_equals_engine_with_every_feature():
    """Jittered delays, extrapolation, a lower send rate, dropouts (a drone, the leader, a
    link of each graph), the event trigger and switching graphs: the runtime's layer is the
    engine's model, and each link carries the engine's messages."""
    sc = swarm_settings(load_scenario(LOSSY), 4.0, 50.0)
    net = replace(
        sc.network,
        delay=Delay(0.02, 0.06, "uniform"),
        hold="extrapolate",
        rate_hz=25.0,
        dropouts=(
            Dropout(2, 1.0, 1.5),
            Dropout(0, 2.0, 2.3),
            Dropout(1, 0.3, 0.9, to=3),  # 1 -> 3: the paper's graph only
            Dropout(3, 1.5, 2.2, to=4),  # 3 -> 4: the chain only
        ),
        trigger=Trigger(1e-3, 0.05, 0.2),
        switching=Switching("schedule", (PAPER, CHAIN), times=(1.2, 2.6), order=(1, 0)),
    )
    sc = replace(sc, network=net)
    ds = simulate_sampled(sc)
    res = run_lockstep(sc)
    assert np.abs(_positions(res, sc) - ds["p"].values).max() < 1e-9
    # the chain's links 3->4, 4->5 exist only in the switched graph: they carried messages
    links = {(j, i) for i, node in res.drones.items() for j in node.agent.links}
    assert {(3, 4), (4, 5), (0, 1), (1, 2)} <= links
    assert res.drones[5].agent.links[4].counts.taken > 0
    for j, i, sent in zip(ds["link_from"].values, ds["link_to"].values, ds["link_sent"].values):
        taken = res.drones[int(i)].agent.links[int(j)].counts.taken  # + the last tick's, unused
        assert 0 <= taken - sent <= 1, (j, i)
    assert res.drones[3].agent.links[1].counts.silenced > 0
    assert res.drones[4].agent.links[3].counts.silenced > 0


def test_lockstep_identity_without_table():
    """A table that changes nothing (loss 0, delay 0) flies the run without a table."""
    sc = swarm_settings(load_scenario(LOSSY), 2.0, 50.0)
    ideal = replace(sc, network=replace(sc.network, loss=type(sc.network.loss)(), delay=Delay()))
    plain = replace(sc, network=None)
    a, b = run_lockstep(ideal), run_lockstep(plain)
    assert np.array_equal(a.x, b.x)


def _links(path: Path) -> dict[str, dict[str, str]]:
    with open(path) as fh:
        return {r["link"]: r for r in csv.DictReader(fh)}


def _per_drone(line: str) -> list[float]:
    return [float(x) for x in re.findall(r"\d: ([-+0-9.e]+)", line.split("(m):", 1)[1])]


def test_swarm_with_network_matches_engine(tmp_path):
    """A real flight (loss 0.2, delay 0.05 s, seed 2022): exit 0; per link the model drops
    exactly the engine's messages; positions equal the engine's when no deadline was
    missed (else close); the replay is bit for bit."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "formflight", "swarm", str(LOSSY), "--duration", "4"]
    cmd += ["--rate", "50", "--compare", "--replay", "--out", str(out), "--no-progress"]
    proc = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=500, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    text = (out / "summary.txt").read_text()
    sc = swarm_settings(load_scenario(LOSSY), 4.0, 50.0)
    eng = simulate_sampled(sc)
    rows = _links(out / "links.csv")
    for j, i, lost, sent, delivered in zip(
        eng["link_from"].values,
        eng["link_to"].values,
        eng["link_lost"].values,
        eng["link_sent"].values,
        eng["link_delivered"].values,
    ):
        r = rows[f"leader->{i}" if j == 0 else f"{j}->{i}"]
        net, model_lost = int(r["net_sent"]), int(r["model_lost"])
        # the model decides each message by (seed, link, seq): the very same decisions; a
        # sender that lost the CPU on a loaded box skipped ticks, and sent that many fewer
        assert net <= sent, (j, i, net, sent)
        assert lost - (sent - net) <= model_lost <= lost, (j, i, model_lost, lost, net, sent)
        if net < sent:
            continue
        if int(r["lost"]) == 0 and int(r["deadline_misses"]) == 0:
            assert int(r["delivered"]) == delivered
    assert int(rows["plant->1"]["sent"]) > 0 and rows["plant->1"]["model_lost"] == ""
    ds = load_dataset(out / "swarm.nc")
    # the [network] model is the Python loop's (runtime.lean flies drones without it)
    assert (
        ds.attrs["drone_loops"]
        == f"0 compiled (runtime.lean), {sc.n_drones} Python (runtime.loops)"
    )
    # the rates of what was sent: the engine's, less what senders that skipped ticks on a
    # loaded box did not send
    skipped = any(int(r["net_sent"]) < s for r, s in _sent_by_link(rows, eng))
    for what in ("network_messages_per_s_per_drone", "network_bytes_per_s_per_drone"):
        if skipped:
            assert 0.9 * eng.attrs[what] <= ds.attrs[what] <= eng.attrs[what] * (1 + 1e-12)
        else:
            assert ds.attrs[what] == pytest.approx(eng.attrs[what])
    assert "messages/s per drone" in text
    (line_eng,) = [x for x in text.splitlines() if "|p_distributed - p_engine|" in x]
    (line_rep,) = [x for x in text.splitlines() if "|p_distributed - p_replay|" in x]
    assert max(_per_drone(line_rep)) == 0.0
    misses = int(re.search(r"deadline misses over all links: (\d+)", text).group(1))
    transport_lost = sum(int(r["lost"]) for r in rows.values())
    if misses == 0 and transport_lost == 0:
        assert max(_per_drone(line_eng)) == 0.0
    else:  # a loaded box: a message really late changes what was used, a little
        assert max(_per_drone(line_eng)) < 5.0


def _sent_by_link(rows, eng):
    """``(links.csv row, messages the engine's sender sent)`` per graph and leader link."""
    for j, i, sent in zip(
        eng["link_from"].values, eng["link_to"].values, eng["link_sent"].values, strict=True
    ):
        yield rows[f"leader->{i}" if j == 0 else f"{j}->{i}"], int(sent)
