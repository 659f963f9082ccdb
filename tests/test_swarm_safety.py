"""The safety filter inside ``formflight swarm`` (issue 25, item 4).

The plant process tells each drone what it senses (``Kind.SENSED``); each drone filters its
own command with the engine's per-drone filter (:mod:`formflight.safety.single`). Checked
here: the per-drone path against :meth:`SafetyFilter.apply` on random states (compiled: bit
for bit; reference: to 1e-6 where the answer is unique), the sensed message's wire rules,
the plant's sensing against brute force, lockstep flights against ``formflight run``'s
sampled engine (positions and every filter variable: equal), a missing sensed message
(the drone brakes, counted), and real flights over Zenoh on loopback.

What a real flight on a loaded 2-core box guarantees, and so what is asserted there: the
one-process replay is the flight bit for bit whatever the timing; with no input late and
no tick skipped the flight is the engine's bit for bit; every tick a drone lacked its
state or sensed message of the tick is a brake, counted as infeasible and as a sensing
miss, and equals the sensed link's deadline misses (plus the state's).
"""

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from formflight.engines.safety import barrier_params
from formflight.engines.sampled import simulate_sampled
from formflight.errors import ScenarioError
from formflight.kernels.safety import FALLBACK, sensed_neighbours
from formflight.runtime.flight import run_swarm
from formflight.runtime.lockstep import run_lockstep
from formflight.runtime.messages import (
    HEADER,
    MAX_SENSED,
    PLANT_ID,
    Codec,
    Gate,
    Kind,
    MessageError,
    sensed_limit,
    sensed_message,
    wire_size,
)
from formflight.runtime.options import SwarmOptions, swarm_settings
from formflight.runtime.report import compare_positions, lockstep_dataset, replay_dataset
from formflight.runtime.sensing import Sensing
from formflight.runtime.spec import node_keys
from formflight.runtime.transport import InProcessBus, sensed_key
from formflight.safety import BarrierFilter
from formflight.safety.barrier import BarrierParams, braking
from formflight.safety.filter import SafetyFilter
from formflight.safety.single import DroneFilter
from formflight.scenario import load_scenario
from tests.malformed import write_doc

ROOT = Path(__file__).resolve().parent.parent
PAPER = tomllib.loads((ROOT / "examples" / "paper.toml").read_text())
KEY = bytes(range(32))
FILTER_VARS = ("filter_change", "filter_active", "filter_infeasible")
DRONE_VARS = ("filter_time", "filter_fallbacks")
ATTRS = ("filter_active_s", "filter_max_change", "filter_infeasible_ticks", "filter_braking",
         "filter_sensing_radius", "filter_model_error")  # fmt: skip


def paper_doc(duration: float = 3.0, rate: float = 100.0, **drones) -> dict:
    """The paper's five drones in sampled mode with the barrier filter, radius 1 m (the
    filter changes commands for seconds on the way into formation)."""
    d = copy.deepcopy(PAPER)
    d["drones"].update(drones)
    d["simulation"].update(mode="sampled", rate_hz=rate, duration=duration, sample_interval=0.1)
    d["safety"] = {"radius": 1.0, "filter": "barrier"}
    return d


def scenario(tmp_path: Path, doc: dict, name: str = "filtered.toml"):
    return load_scenario(write_doc(tmp_path, name, doc))


# ---------------------------------------------------------------------------------------
# One drone's filter against the whole swarm's


def random_swarm(rng, trial):
    n = 30
    p = rng.uniform(-2, 2, (n, 3))
    v = rng.normal(0, 1.5, (n, 3))
    u = rng.normal(0, 5, (n, 3))
    E_nom = np.broadcast_to(-0.1 * np.eye(3), (n, 3, 3)).copy()
    G_nom = np.broadcast_to(np.eye(3), (n, 3, 3)) * rng.uniform(0.5, 2, (n, 1, 1))
    umax = rng.uniform(3, 10, n) if trial % 2 else None
    spec = BarrierFilter(sensing_radius=1.5, max_speed="auto" if trial % 4 == 0 else None)
    prm = BarrierParams.resolve(spec, 0.3, E_nom, G_nom, umax, trial % 3 == 0, 0.01)
    model = (
        E_nom + rng.normal(0, 0.05, (n, 3, 3)),
        G_nom + rng.normal(0, 0.05, (n, 3, 3)),
        rng.normal(0, 0.2, (n, 3)),
    )
    return p, v, u, prm, model


@pytest.mark.parametrize("compiled", [True, False])
def test_one_drone_filter_is_the_swarms(compiled):
    """Each drone filtered alone from its own state and its sensed neighbours (the plant's
    grid search, ascending) gives what the engine's filter of the whole swarm gives: the
    same numbers bit for bit compiled; the reference to 1e-6 m/s^2 or 1e-8 of it (the
    same status) except on fallback ticks, whose least common slack is not unique (the
    order of the planes, set by the engine's k-d tree, then picks among equals)."""
    rng = np.random.default_rng(7)
    statuses = np.zeros(4, dtype=int)
    for trial in range(12):
        p, v, u, prm, (E, G, d) = random_swarm(rng, trial)
        whole = SafetyFilter(prm, compiled=compiled).apply(p, v, u, (E, G, d))
        start, nbr = sensed_neighbours(p, prm.sensing)
        for i in range(p.shape[0]):
            js = nbr[start[i] : start[i + 1]]
            one = DroneFilter(prm, i, compiled)
            ui, change, status = one.apply(p[i], v[i], u[i], js, p[js], v[js], (E[i], G[i], d[i]))
            assert status == whole.status[i], (trial, i)
            statuses[status] += 1
            if compiled:
                assert np.array_equal(ui, whole.u[i]), (trial, i)
                assert change == whole.change[i]
            elif status != FALLBACK:
                np.testing.assert_allclose(ui, whole.u[i], rtol=1e-8, atol=1e-6)
    assert (statuses > 0).all(), statuses  # every outcome was met


def test_brake_is_the_braking_acceleration_within_the_limit():
    rng = np.random.default_rng(3)
    _, v, u, prm, (E, G, d) = random_swarm(rng, 1)  # limited
    for i in range(5):
        f = DroneFilter(prm, i)
        ub, change, status = f.brake(v[i], u[i], (E[i], G[i], d[i]))
        assert status == FALLBACK and change == pytest.approx(np.linalg.norm(ub - u[i]))
        assert np.linalg.norm(ub) <= prm.u_max[i] * (1 + 1e-12) + 1e-12
        if np.linalg.norm(ub) < prm.u_max[i] * (1 - 1e-9):  # not clipped: exactly braking
            a = E[i] @ v[i] + G[i] @ ub + d[i]
            np.testing.assert_allclose(a, braking(v[i], prm), atol=1e-9)


# ---------------------------------------------------------------------------------------
# The sensed message: its size limits, its numbers, the gate, the plant's sensing


N, PHI = 6, 4
CODEC = Codec(KEY, 0xABCD, N, PHI)


def signed(body: bytes) -> bytes:
    return body + CODEC._tag(body)


def raw_sensed(values, subject: int = 2, count: int | None = None) -> bytes:
    v = np.asarray(values, "<f8").ravel()
    c = v.size if count is None else count
    head = HEADER.pack(b"FFLY", 1, int(Kind.SENSED), PLANT_ID, subject, c, CODEC.session, 5, 0.0)
    return head + v.tobytes()


def reason(data: bytes) -> str:
    with pytest.raises(MessageError) as info:
        CODEC.decode(data)
    return info.value.reason


def test_sensed_message_round_trip_and_size():
    ids = np.array([1, 4, 6])
    p, v = np.arange(9.0).reshape(3, 3), -np.arange(9.0).reshape(3, 3)
    data = CODEC.encode(sensed_message(2, 5, ids, p, v, 1.5))
    assert len(data) == wire_size(21) == 68 + 56 * 3
    m = CODEC.decode(data)
    assert (m.kind, m.sender, m.subject, m.seq) == (Kind.SENSED, PLANT_ID, 2, 5)
    got = m.sensed
    np.testing.assert_array_equal(got[0], ids)
    np.testing.assert_array_equal(got[1], p)
    np.testing.assert_array_equal(got[2], v)
    none = np.zeros((0, 3))
    empty = CODEC.decode(CODEC.encode(sensed_message(3, 1, np.zeros(0), none, none)))
    assert empty.sensed[0].size == 0
    assert sensed_limit(N) == N - 1 and sensed_limit(10**6) == MAX_SENSED
    assert wire_size(7 * MAX_SENSED) <= 65536  # under what Zenoh reassembles


def test_sensed_message_refusals():
    row = [1.0, 0, 0, 0, 0, 0, 0]
    assert CODEC.decode(signed(raw_sensed([row]))).subject == 2
    # size: checked before the HMAC (no tag needed to refuse)
    assert reason(raw_sensed(np.zeros(8)) + bytes(32)) == "count"  # not a multiple of 7
    assert reason(raw_sensed(np.zeros(7 * N)) + bytes(32)) == "count"  # more than N - 1
    assert reason(raw_sensed(np.zeros(7), count=14) + bytes(32)) == "length"
    # who may send it, about whom
    bad = bytearray(raw_sensed([row]))
    bad[6:8] = (3).to_bytes(2, "little")  # a drone claiming to be the world
    assert reason(signed(bytes(bad))) == "sender"
    assert reason(signed(raw_sensed([row], subject=N + 1))) == "sender"
    # its numbers: whole drones of this swarm, ascending, not the subject
    for ids in ([2], [0], [N + 1], [1.5], [3, 1], [3, 3]):
        vals = np.zeros((len(ids), 7))
        vals[:, 0] = ids
        assert reason(signed(raw_sensed(vals))) == "content", ids
    vals = np.zeros((1, 7))
    vals[0, 0], vals[0, 3] = 1, np.nan
    assert reason(signed(raw_sensed(vals))) == "non-finite"
    with pytest.raises(ValueError):
        CODEC.encode(sensed_message(2, 1, np.arange(1, N + 1), np.zeros((N, 3)), np.zeros((N, 3))))


def test_gate_takes_only_the_drones_own_sensed_message():
    gate = Gate(CODEC, [(Kind.SENSED, PLANT_ID, 2)])
    one = np.zeros((1, 3))
    assert gate.admit(CODEC.encode(sensed_message(2, 1, np.array([1]), one, one))) is not None
    assert gate.admit(CODEC.encode(sensed_message(3, 2, np.array([1]), one, one))) is None
    assert gate.admit(CODEC.encode(sensed_message(2, 1, np.array([1]), one, one))) is None
    assert dict(gate.rejected) == {"not-neighbour": 1, "replay": 1}


def test_plant_senses_what_brute_force_finds(tmp_path):
    sc = scenario(tmp_path, paper_doc())
    sensing = Sensing(sc)
    rng = np.random.default_rng(0)
    p = rng.uniform(-15, 15, (5, 3))
    v = rng.normal(size=(5, 3))
    for msg in sensing.messages(4, p, v, 0.0):
        i = msg.subject - 1
        ids, qp, qv = CODEC_5.decode(CODEC_5.encode(msg)).sensed
        dist = np.linalg.norm(p - p[i], axis=1)
        want = [j + 1 for j in range(5) if j != i and dist[j] <= sensing.radius]
        assert ids.tolist() == want and msg.seq == 4
        np.testing.assert_array_equal(qp, p[ids - 1])
        np.testing.assert_array_equal(qv, v[ids - 1])
    sensing.cap = 2  # a crowd beyond the message's limit: the nearest that many
    crowd = np.zeros((5, 3))
    crowd[:, 0] = [0.0, 0.1, 0.3, 0.2, 0.4]
    ids = sensing.messages(0, crowd, crowd, 0.0)[0].sensed[0]
    assert ids.tolist() == [2, 4]


CODEC_5 = Codec(KEY, 0xABCD, 5, PHI)


def test_keys_name_the_sensed_channel(tmp_path):
    sc = scenario(tmp_path, paper_doc())
    subs, _ = node_keys(sc, "s", "drone", 3)
    assert sensed_key("s", 3) in subs
    _, pubs = node_keys(sc, "s", "plant", None)
    assert all(sensed_key("s", i) in pubs for i in range(1, 6))
    plain = node_keys(sc.with_safety(filter="none"), "s", "plant", None)[1]
    assert not any("/sensed/" in k for k in plain)


def test_links_neighbours_are_refused_naming_the_field(tmp_path):
    doc = paper_doc()
    doc["network"] = {"loss": 0.1}
    doc["safety"].update(neighbours="links", neighbour_accel=50.0)
    sc = scenario(tmp_path, doc)
    with pytest.raises(ScenarioError, match=r"safety\.neighbours") as info:
        swarm_settings(sc, 1.0, None)
    assert "sensed" in str(info.value) and "formflight run" in str(info.value)
    with pytest.raises(ScenarioError, match=r"safety\.neighbours"):
        run_swarm(sc, KEY, "test", SwarmOptions(progress=False))


# ---------------------------------------------------------------------------------------
# Lockstep: the engine's flight, filter and all


def assert_filter_equal(ds, eng):
    for name in FILTER_VARS + DRONE_VARS:
        np.testing.assert_array_equal(ds[name].values, eng[name].values, err_msg=name)
    for name in ATTRS:
        assert ds.attrs.get(name) == eng.attrs.get(name), name
    np.testing.assert_array_equal(ds["u"].values, eng["u"].values)


@pytest.mark.parametrize(
    "drones",
    [
        {},
        {"u_max": 30.0, "u_limit": "norm"},
        {"u_max": 12.0, "u_limit": "axis"},
        {"u_max": 30.0, "u_limit": "norm", "anti_windup": "conditional"},
    ],
    ids=["unlimited", "norm-limited", "axis-limited", "conditional"],
)
def test_lockstep_filtered_flight_is_the_engines(tmp_path, drones):
    """Every message on time: the swarm's filtered flight is the sampled engine's bit for
    bit (positions, the law's u, every filter variable and attribute), 3 s at 100 Hz."""
    sc = scenario(tmp_path, paper_doc(**drones))
    eng = simulate_sampled(sc)
    ds = lockstep_dataset(sc, run_lockstep(sc))
    assert compare_positions(ds, eng).max() < 1e-6  # measured: 0 (bit for bit)
    assert_filter_equal(ds, eng)
    assert eng.attrs["filter_active_s"] > 0.2  # the filter really acted
    assert int(ds.attrs["filter_sensed_missed_ticks"]) == 0


def test_lockstep_rotorpy_filter_is_the_engines(tmp_path):
    """Two RotorPy Crazyflies started 0.35 m apart, slots 0.42 m apart, radius 0.1 m: each
    drone filters with the vehicle's nominal model (no fit, as the engine); the engine's
    flight and filter variables bit for bit."""
    from tests.test_swarm_plant import rotorpy_doc

    d = rotorpy_doc()
    d["formation"] = {"offsets": [[0.0, 0.0, 0.0], [-0.3, -0.3, 0.0]]}
    d["drones"]["p_init"] = [[0.0, 0.0, 0.0], [0.25, 0.25, 0.0]]
    d["safety"] = {"radius": 0.1, "filter": "barrier"}
    sc = scenario(tmp_path, d, "rotor.toml")
    eng = simulate_sampled(sc)
    ds = lockstep_dataset(sc, run_lockstep(sc))
    assert compare_positions(ds, eng).max() < 1e-6  # measured: 0 (bit for bit)
    assert_filter_equal(ds, eng)
    assert "filter_model_error" not in ds.attrs and eng.attrs["filter_active_s"] > 0.1


def test_cli_refuses_links_before_any_process(tmp_path):
    from click.testing import CliRunner

    from formflight.cli import main

    doc = paper_doc()
    doc["network"] = {"loss": 0.1}
    path = write_doc(tmp_path, "net.toml", doc)
    args = ["swarm", str(path), "--neighbours", "links", "--neighbour-accel", "50",
            "--out", str(tmp_path / "out")]  # fmt: skip
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2, res.output
    assert "safety.neighbours" in res.output and '"sensed"' in res.output
    assert not (tmp_path / "out").exists()


def test_lockstep_reference_backend(tmp_path):
    """``riccati = "reference"``: the drones filter through the numpy reference, the
    engine too: the same flight to 1e-6 m."""
    doc = paper_doc(duration=2.0)
    doc["simulation"]["riccati"] = "reference"
    sc = scenario(tmp_path, doc)
    eng = simulate_sampled(sc)
    ds = lockstep_dataset(sc, run_lockstep(sc))
    assert compare_positions(ds, eng).max() < 1e-6
    np.testing.assert_array_equal(ds["filter_fallbacks"].values, eng["filter_fallbacks"].values)


class DroppingBus(InProcessBus):
    """Loses the sensed messages ``(drone, seq)`` in ``drop``."""

    def __init__(self, drop: set[tuple[int, int]]) -> None:
        super().__init__()
        self.drop = drop

    def _publish(self, key: str, payload: bytes) -> None:
        head = HEADER.unpack_from(payload)
        if head[2] == int(Kind.SENSED) and (head[4], head[7]) in self.drop:
            return
        super()._publish(key, payload)


def test_missing_sensed_message_brakes_and_is_counted(tmp_path):
    """Drone 2's sensed messages of ticks 30 and 31 are lost: at those ticks it brakes (the
    fallback), counted as infeasible and as sensing misses; every other tick filters."""
    sc = scenario(tmp_path, paper_doc(duration=1.0))
    res = run_lockstep(sc, bus=DroppingBus({(2, 30), (2, 31)}))
    rec = res.drones[2].ticks.array()
    missed = rec["tick"][rec["filter_missed"]]
    assert missed.tolist() == [30, 31]
    assert (rec["filter_status"][rec["filter_missed"]] == FALLBACK).all()
    assert (rec["sensed_seq"][rec["filter_missed"]] == -1).all()
    prm = barrier_params(sc)
    for k in (30, 31):  # the drone brakes along its velocity: measured by the true plant
        r = rec[rec["tick"] == k][0]  # (the drone's fitted model is near the true one)
        a = (res.x[k + 1, 1, 3:] - r["v"]) * sc.simulation.rate_hz
        np.testing.assert_allclose(a, braking(r["v"], prm), rtol=0, atol=0.05)
        assert np.linalg.norm(braking(r["v"], prm)) == pytest.approx(prm.braking)
    ds = lockstep_dataset(sc, res)
    assert ds["filter_sensed_missed"].values.tolist() == [0, 2, 0, 0, 0]
    assert int(ds["filter_fallbacks"].values[1]) >= 2
    assert int(ds.attrs["filter_infeasible_ticks"]) >= 2
    assert ds.attrs["filter_first_infeasible"].startswith("drone 2 at t = 0.300")
    others = np.concatenate([res.drones[i].ticks.array()["filter_missed"] for i in (1, 3, 4, 5)])
    assert not others.any()


# ---------------------------------------------------------------------------------------
# Real flights: processes over Zenoh on loopback


def _sensed_misses(run, sc) -> int:
    """Drone-ticks (applied by the plant) without the state or sensed message of the tick."""
    n_ticks = int(run.dataset.attrs["ticks"]) - 1
    total = 0
    for incs in run.timing.drones.values():
        for inc in incs:
            t = inc.ticks
            keep = t["tick"] < n_ticks
            late = (t["state_seq"] != t["tick"]) | (t["sensed_seq"] != t["tick"])
            total += int(np.count_nonzero(late & keep))
    return total


def test_swarm_filtered_flight(tmp_path):
    """The paper with the filter, 3 s at 50 Hz, seven processes: the replay is the flight;
    every missing sensed (or state) message a brake, counted; with nothing late, the
    engine's flight and filter figures exactly."""
    sc = scenario(tmp_path, paper_doc(duration=3.0, rate=50.0))
    run = run_swarm(sc, KEY, "test", SwarmOptions(progress=False))
    assert not run.failures, run.failures
    ds = run.dataset
    for name in FILTER_VARS + DRONE_VARS + ("filter_sensed_missed",):
        assert name in ds and np.isfinite(ds[name].values).all(), name
    rep = replay_dataset(sc, run)
    assert compare_positions(ds, rep).max() == 0.0
    for name in FILTER_VARS + DRONE_VARS:
        np.testing.assert_array_equal(ds[name].values, rep[name].values)
    missed = int(ds.attrs["filter_sensed_missed_ticks"])
    assert missed == _sensed_misses(run, sc)
    assert int(ds.attrs["filter_infeasible_ticks"]) >= missed
    sensed_links = [r for r in run.links if r.kind == "sensed"]
    assert len(sensed_links) == 5 and all(r.sent == r.received + r.lost for r in sensed_links)
    misses = sum(r.deadline_misses for r in run.links)
    eng = simulate_sampled(sc)
    if misses == 0 and sum(run.skipped.values()) == 0:  # every input on time, every tick
        assert missed == 0
        assert compare_positions(ds, eng).max() == 0.0
        assert_filter_equal(ds, eng)
    print(f"deadline misses {misses}, sensed misses {missed}, |p - p_engine| max "
          f"{compare_positions(ds, eng).max():.3g} m")  # fmt: skip
