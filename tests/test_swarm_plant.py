"""``formflight swarm`` with the plants layer: actuator limits and RotorPy vehicles.

The plant process steps the scenario's plant (:func:`formflight.plants.make_plant`), logs
the clipped flags and the vehicle states, and the swarm's dataset has the sampled engine's
variables. In one process (lockstep, every message on time) the runtime flies the engine's
run exactly; a real flight (processes over Zenoh on loopback) flies it exactly too when no
message missed its deadline, and its one-process replay is the flight whatever the timing.

Tolerances: with every message on time every node uses the engine's inputs, the linear
plant is :class:`~formflight.plants.LinearPlant` in both and RotorPy steps deterministically
from the same commands, so positions agree to rounding (1e-9 m). On a loaded box a state
or control message may be late: the node then uses the one before (one tick old), which
moves the flight a little; the bounds for that case are loose on purpose (the replay,
exact whatever the timing, is the sharp check).
"""

import copy
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from formflight.engines.sampled import simulate_sampled
from formflight.errors import ScenarioError
from formflight.results.dataset import variables_for
from formflight.runtime.flight import run_swarm
from formflight.runtime.lockstep import run_lockstep
from formflight.runtime.options import SwarmOptions
from formflight.runtime.report import compare_positions, replay_dataset
from formflight.runtime.summary import swarm_report
from formflight.scenario import load_scenario
from tests.malformed import write_doc

ROOT = Path(__file__).resolve().parent.parent
PAPER = tomllib.loads((ROOT / "examples" / "paper.toml").read_text())
KEY = bytes(range(32))
EXACT = 1e-9  # m: the same inputs, the same arithmetic up to rounding


def limited_doc(anti_windup: str = "conditional") -> dict:
    """The paper's five drones at 50 Hz for 3 s with |u_i| <= 20 m/s^2: every drone is
    clipped for a good part of the flight (the paper's start asks for ~100 m/s^2)."""
    d = copy.deepcopy(PAPER)
    d["drones"].update(u_max=20.0, u_limit="norm", anti_windup=anti_windup)
    d["simulation"].update(mode="sampled", rate_hz=50.0, duration=3.0, sample_interval=0.1)
    return d


def rotorpy_doc(anti_windup: str = "none") -> dict:
    """Two Crazyflies 0.5 m apart behind a leader at 0.05 m/s, 100 Hz, 1 s."""
    d = copy.deepcopy(PAPER)
    d["name"] = "two crazyflies"
    d["graph"] = {"edges": [[0, 1], [1, 2]]}
    d["formation"] = {"offsets": [[0.0, 0.0, 0.0], [-0.5, -0.5, 0.0]]}
    d["leader"] = {"polynomial": {"y": [0.0, 0.05]}}
    dr = d["drones"]
    for k in ("E_nom", "Gamma_nom", "dE", "dGamma"):
        dr.pop(k, None)  # the vehicle's defaults
    dr.update(
        count=2,
        p_init=[[0.0, 0.0, 0.0], [-0.5, -0.5, 0.0]],
        v_init=[0.0, 0.0, 0.0],
        anti_windup=anti_windup,
    )
    d["plant"] = {
        "model": "rotorpy",
        "vehicle": "crazyflie",
        "command": "cmd_motor_speeds",
        "physics_step": 0.01,
    }
    d["simulation"].update(mode="sampled", rate_hz=100.0, duration=1.0, sample_interval=0.05)
    return d


def _scenario(tmp_path: Path, name: str, doc: dict):
    return load_scenario(write_doc(tmp_path, name, doc))


def _lockstep_positions(res, sc) -> np.ndarray:
    s = sc.simulation
    k = np.minimum(np.round(s.times * s.rate_hz).astype(int), res.x.shape[0] - 1)
    return res.p[k], res.plant_records[k]


def _fly(sc):
    t0 = time.perf_counter()
    run = run_swarm(sc, KEY, "test", SwarmOptions(progress=False))
    wall = time.perf_counter() - t0
    # on a loaded machine Zenoh may drop messages (its queues drop, never block): a link
    # that lost past the bound is a named fault; anything else is a real failure
    assert all(" degraded: its transport lost " in f for f in run.failures), run.failures
    misses = sum(r.deadline_misses for r in run.links)
    if run.failures:
        assert misses > 0, (run.failures, misses)
    return run, misses, wall


def _plant_variables(ds, sc) -> None:
    """The engine's variables for this plant, and the per-drone saturation."""
    assert set(variables_for(sc)) <= set(ds.data_vars)
    assert ds["saturation"].dims == ("drone",)
    assert ds.attrs["saturation_max"] == pytest.approx(float(ds["saturation"].max()))


@pytest.mark.parametrize("anti_windup", ["none", "conditional"])
def test_lockstep_limited_is_the_engine(tmp_path, anti_windup):
    """Every message on time: the clipped plant and the drones' own conditional
    integration give exactly the engine's flight, clipped flags and saturation."""
    sc = _scenario(tmp_path, "lim.toml", limited_doc(anti_windup))
    eng = simulate_sampled(sc)
    res = run_lockstep(sc)
    p, rec = _lockstep_positions(res, sc)
    assert np.abs(p - eng["p"].values).max() < EXACT
    np.testing.assert_array_equal(rec["clipped"].astype(float), eng["saturated"].values)
    np.testing.assert_allclose(rec["saturation"][-1], eng["saturation"].values, rtol=0, atol=1e-12)
    assert eng["saturation"].values.min() > 0.05  # every drone really was clipped


def test_swarm_limited_double_integrator(tmp_path):
    """A real flight with u_max = 20 m/s^2 and conditional integration: the engine's
    positions and saturation fractions; the replay is the flight."""
    sc = _scenario(tmp_path, "lim.toml", limited_doc())
    run, misses, wall = _fly(sc)
    ds = run.dataset
    eng = simulate_sampled(sc)
    _plant_variables(ds, sc)
    assert set(ds["saturated"].values.ravel()) <= {0.0, 1.0}
    rep = replay_dataset(sc, run)
    assert compare_positions(ds, rep).max() < EXACT
    np.testing.assert_array_equal(ds["saturation"].values, rep["saturation"].values)
    d = compare_positions(ds, eng).max()
    dsat = np.abs(ds["saturation"].values - eng["saturation"].values).max()
    if misses == 0 and sum(run.skipped.values()) == 0:  # every input on time, every tick
        assert d < EXACT, d
        assert dsat < 1e-12, dsat
        np.testing.assert_array_equal(ds["saturated"].values, eng["saturated"].values)
    else:
        # a loaded box: late messages and lost ticks change what was used; near the limit
        # that can move the flight far from the engine's (63 m seen at load 8 with 42
        # misses), so nothing holds against the engine then; the replay above holds always
        assert np.isfinite(d) and 0.0 <= dsat <= 1.0, (d, dsat, misses)
    text = swarm_report(sc, run, eng)
    assert "fraction of the time at an actuator limit per drone: 1: " in text
    assert wall < 60.0


def test_swarm_rotorpy(tmp_path):
    """Two RotorPy Crazyflies: the dataset has the vehicle states (finite), and the
    positions are the sampled engine's."""
    sc = _scenario(tmp_path, "rotor.toml", rotorpy_doc())
    run, misses, wall = _fly(sc)
    ds = run.dataset
    _plant_variables(ds, sc)
    for name, shape in (("attitude", (2, 3)), ("rotor_speeds", (2, 4)), ("thrust", (2,))):
        assert ds[name].shape[1:] == shape
        assert np.isfinite(ds[name].values).all()
    assert ds["thrust"].values.min() > 0.0
    assert ds.sizes["rotor"] == 4 and list(ds["angle"].values) == ["roll", "pitch", "yaw"]
    eng = simulate_sampled(sc)
    d = compare_positions(ds, eng).max()
    skipped = sum(run.skipped.values())
    if misses == 0 and skipped == 0:
        assert d < EXACT, d
        for name in ("attitude", "rotor_speeds", "thrust"):
            np.testing.assert_allclose(ds[name].values, eng[name].values, rtol=0, atol=1e-6)
    elif skipped == 0:  # late messages: commands a tick old, as many as were missed; the
        # replay below holds the flight exactly to what was used, whatever the timing
        assert d < 5.0, (d, misses)
    # else a drone lost the CPU for whole periods and skipped ticks (sending no command
    # for them: the plant held the last one): another flight than the engine's, which the
    # replay reproduces exactly
    rep = replay_dataset(sc, run)
    assert compare_positions(ds, rep).max() < EXACT
    assert wall < 60.0


def test_rotorpy_conditional_is_refused_before_starting(tmp_path):
    """Conditional integration on RotorPy vehicles: only the plant sees the motors'
    saturation, so the swarm refuses it at once (no process is started)."""
    sc = _scenario(tmp_path, "rotor.toml", rotorpy_doc("conditional"))
    t0 = time.perf_counter()
    with pytest.raises(ScenarioError, match="anti_windup"):
        run_swarm(sc, KEY, "test", SwarmOptions(progress=False))
    assert time.perf_counter() - t0 < 5.0
    with pytest.raises(ScenarioError, match="anti_windup"):
        run_lockstep(sc, 2)
