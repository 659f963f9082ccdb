"""The true plants: actuator limits with conditional integration, and RotorPy vehicles.

RotorPy itself flies the vehicles here (no mock): tests keep to one or two drones and a
few seconds, at about a millisecond per vehicle and physics step.
"""

from __future__ import annotations

import copy
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import formflight as ff
from formflight.engines.sampled import SampledSwarm
from formflight.errors import ScenarioError, SimulationError
from formflight.plants import Actuation, RotorPyFleet, VehicleSpec, WindSpec, nominal_model
from formflight.plants.vehicle import named_params
from formflight.results.metrics import format_table, summarize
from formflight.scenario import load_scenario
from formflight.scenario.build import parse_document
from tests.malformed import write_doc

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
CRAZYFLIE = tomllib.loads((EXAMPLES / "crazyflie.toml").read_text())


def _doc(**changes: object) -> dict:
    """The crazyflie example cut to two drones and 1 s, with top-level tables replaced."""
    doc = copy.deepcopy(CRAZYFLIE)
    doc["simulation"]["duration"] = 1.0
    doc["graph"]["edges"] = [[0, 1], [1, 2]]
    doc["formation"] = {"offsets": [[0.0, 0.0, 0.0], [-0.5, -0.5, -0.1]]}
    doc["drones"]["count"] = 2
    doc["drones"]["p_init"] = [[0.0, -0.3, 0.2], [0.0, 0.3, 0.2]]
    doc["plant"]["physics_step"] = 0.005
    for key, value in changes.items():
        doc[key] = value
    return doc


def _error(doc: dict) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        parse_document(doc).scenario()
    return info.value


# -- actuator limits ------------------------------------------------------------------------
vectors = st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3)


@settings(max_examples=200, deadline=None)
@given(u=st.lists(vectors, min_size=1, max_size=6), limit=st.floats(1e-3, 1e3))
def test_saturate_keeps_the_limit_and_the_direction(u: list, limit: float) -> None:
    u = np.array(u)
    n = u.shape[0]
    norm_sat, clipped = Actuation(np.full(n, limit), "norm").saturate(u)
    norms = np.linalg.norm(u, axis=1)
    assert (np.linalg.norm(norm_sat, axis=1) <= limit * (1 + 1e-12)).all()
    np.testing.assert_array_equal(clipped, norms > limit)
    np.testing.assert_array_equal(norm_sat[~clipped], u[~clipped])  # untouched within
    inside = clipped & (norms > 0)
    cos = (norm_sat[inside] * u[inside]).sum(axis=1) / (limit * norms[inside])
    np.testing.assert_allclose(cos, 1.0, rtol=1e-9)  # direction kept
    axis_sat, axis_clipped = Actuation(np.full(n, limit), "axis").saturate(u)
    assert (np.abs(axis_sat) <= limit).all()
    np.testing.assert_array_equal(axis_clipped, (np.abs(u) > limit).any(axis=1))
    np.testing.assert_array_equal(axis_sat, np.clip(u, -limit, limit))


def _limited(u_max: float, anti_windup: str = "none", **settings: object) -> ff.Scenario:
    sc = ff.paper_scenario(1).with_settings(mode="sampled", **settings)
    return replace(sc, actuation=Actuation(np.full(5, u_max), "norm", anti_windup))


def test_limited_run_records_saturation_and_matches_the_reference_backend() -> None:
    sc = _limited(40.0, duration=3.0, sample_interval=0.01)
    fast = ff.simulate(sc)
    ref = ff.simulate(sc.with_settings(riccati="reference"))
    np.testing.assert_allclose(fast.p.values, ref.p.values, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(fast.saturated.values, ref.saturated.values)
    # sample k (one tick apart) flags the command of the tick before it
    u = fast.u.values
    over = np.linalg.norm(u[:-1], axis=-1) > 40.0
    np.testing.assert_array_equal(fast.saturated.values[1:] > 0, over)
    frac = fast.saturation.values
    assert ((frac > 0) & (frac < 1)).any() and (frac >= 0).all() and (frac <= 1).all()
    assert fast.attrs["saturation_max"] == pytest.approx(frac.max())
    assert "sat" in format_table([summarize(fast)])


def test_unlimited_actuation_is_the_unchanged_fast_path() -> None:
    sc = ff.paper_scenario(1).with_settings(mode="sampled", duration=2.0)
    inf = replace(sc, actuation=Actuation(np.full(5, np.inf)))
    a, b = ff.simulate(sc), ff.simulate(inf)
    np.testing.assert_array_equal(a.p.values, b.p.values)
    assert "saturated" not in a and "saturated" not in b


def test_conditional_integration_holds_z_while_clipped() -> None:
    swarm = SampledSwarm(_limited(20.0, "conditional", duration=1.0))
    for _ in range(30):
        z_before = swarm.state.z.copy()
        swarm.step()
        held = swarm.clipped
        assert held.any()  # the paper's start asks ~100 m/s^2
        np.testing.assert_array_equal(swarm.state.z[held], z_before[held])
        if (~held).any():
            assert (swarm.state.z[~held] != z_before[~held]).any()


def test_a_hard_limit_loses_the_papers_unstable_drones() -> None:
    """Drones 3..5 of the paper are open-loop unstable (E_i = (i - 2) I3): held at 20
    m/s^2 the law cannot bring them back, with or without anti-windup; 40 m/s^2 is enough."""
    for remedy in ("none", "conditional"):
        with pytest.raises(SimulationError, match="blew up"):
            ff.simulate(_limited(20.0, remedy, duration=12.0))
    ds = ff.simulate(_limited(40.0, duration=12.0))
    assert float(np.linalg.norm(ds.e.values[-1], axis=-1).max()) < 5.0


# -- scenario files ---------------------------------------------------------------------------
def test_rotorpy_plant_loads_with_the_vehicles_nominal_model() -> None:
    sc = parse_document(_doc()).scenario()
    assert sc.vehicle is not None and sc.vehicle.command == "cmd_motor_speeds"
    E, G = nominal_model(named_params("crazyflie"))
    np.testing.assert_allclose(sc.plant.E_nom, np.broadcast_to(E, (2, 3, 3)))
    np.testing.assert_allclose(sc.plant.Gamma_nom, np.broadcast_to(G, (2, 3, 3)))
    assert E[0, 0] < 0 and E[2, 2] < 0 and (sc.plant.dE == 0).all()
    assert sc.to_dict()["plant"]["wind"]["kind"] == "dryden"


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda d: d["simulation"].update(mode="continuous"), "plant.model"),
        (lambda d: d["drones"].update(dE=0.5), "drones.dE"),
        (lambda d: d["drones"].update(u_max=5.0), "drones.u_max"),
        (lambda d: d["plant"]["wind"].update(amplitude=[1.0, 0, 0]), "plant.wind.amplitude"),
        (lambda d: d["plant"].update(physics_step=0.003), "plant.physics_step"),
        (lambda d: d["plant"].update(vehicle="no-such-drone.toml"), "plant.vehicle"),
        (lambda d: d["plant"].update(command="cmd_vel"), "plant.command"),
        (lambda d: d["plant"].update(model="double-integrator"), "plant.vehicle"),
    ],
)
def test_bad_plant_tables_name_the_field(change, field: str) -> None:
    doc = _doc()
    change(doc)
    assert _error(doc).field == field


def test_double_integrator_still_needs_its_matrices() -> None:
    doc = copy.deepcopy(tomllib.loads((EXAMPLES / "paper.toml").read_text()))
    del doc["drones"]["dGamma"]
    assert _error(doc).field == "drones.dGamma"
    doc = copy.deepcopy(tomllib.loads((EXAMPLES / "paper.toml").read_text()))
    doc["drones"]["u_max"] = [1.0, 2.0]
    assert _error(doc).field == "drones.u_max"


def test_a_parameter_file_is_a_vehicle(tmp_path: Path) -> None:
    params = named_params("hummingbird")
    params["rotor_pos"] = {k: v.tolist() for k, v in params["rotor_pos"].items()}
    params["rotor_directions"] = params["rotor_directions"].tolist()
    params = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in params.items()}
    write_doc(tmp_path, "hb.toml", params)
    doc = _doc()
    doc["plant"]["vehicle"] = "hb.toml"
    path = write_doc(tmp_path, "sc.toml", doc)
    sc = load_scenario(path)
    assert sc.vehicle is not None and sc.vehicle.params["mass"] == pytest.approx(0.5)
    del params["k_eta"]
    write_doc(tmp_path, "hb.toml", params)
    with pytest.raises(ScenarioError, match="k_eta") as info:
        load_scenario(path)
    assert info.value.field == "plant.vehicle"


# -- RotorPy vehicles ---------------------------------------------------------------------------
def test_rotorpy_run_is_repeatable_and_leaves_numpys_random_state_alone() -> None:
    sc = parse_document(_doc()).scenario()
    np.random.seed(123)  # noqa: NPY002
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    a = ff.simulate(sc)
    assert (np.random.get_state()[1] == before).all()  # noqa: NPY002
    b = ff.simulate(sc)
    np.testing.assert_array_equal(a.p.values, b.p.values)
    for name in ("attitude", "rotor_speeds", "thrust", "wind", "saturated"):
        assert name in a and np.isfinite(a[name].values).all()
    assert a.wind.values[1:].std() > 0  # the gusts blow
    assert a.attrs["min_separation"] > 0
    assert 0 <= a.attrs["saturation_max"] <= 1
    other = parse_document(_doc()).scenario()
    assert other.vehicle is not None and other.vehicle.wind is not None
    calm = replace(other, vehicle=replace(other.vehicle, wind=replace(other.vehicle.wind, seed=8)))
    assert not np.array_equal(ff.simulate(calm).p.values, a.p.values)


def _ideal(tau: float) -> VehicleSpec:
    """A Crazyflie whose attitude loop (natural frequency 1/tau, damping 1) and motors
    (time constant tau/4, so that they do not destabilise it) get faster with ``tau``; its
    inertia shrinks as tau^2, so that the faster loop asks no more torque of the rotors
    (which then never saturate on this flight); no drag, no wind; the physics step
    resolves both loops (tau/40)."""
    params = named_params("crazyflie")
    shrink = (tau / 0.04) ** 2
    params.update(tau_m=tau / 4, kp_att=1.0 / tau**2, kd_att=2.0 / tau)
    params.update({k: params[k] * shrink for k in ("Ixx", "Iyy", "Izz")})
    return VehicleSpec("crazyflie", "cmd_acc", physics_step=tau / 40, aero=False, params=params)


def test_ideal_vehicle_limit_approaches_the_double_integrator() -> None:
    """RotorPy's cmd_acc with no drag and no wind, its motor and attitude lag ``tau``
    shrunk (and the physics step with it): the positions approach the double-integrator
    run of the same law. The lag delays the applied acceleration by about 2 tau, so the
    deviation shrinks about in proportion to tau."""
    base = parse_document(_doc()).scenario().with_settings(duration=1.0, sample_interval=0.01)
    n = base.n_drones
    di = replace(base, vehicle=None)  # nominal = true: E = 0 (no drag), Gamma = I
    di = replace(di, plant=replace(di.plant, E_nom=np.zeros((n, 3, 3))))
    ref = ff.simulate(di).p.values
    devs = []
    for tau in (0.04, 0.02, 0.01):
        sc = replace(base, vehicle=_ideal(tau), plant=di.plant)
        devs.append(float(np.abs(ff.simulate(sc).p.values - ref).max()))
    print("deviation from the double integrator, m:", devs)
    assert devs[0] > devs[1] > devs[2]
    assert devs[0] / devs[2] > 3.0  # linear in tau: 4 ideally
    assert devs[2] < 0.02  # m, for a flight that moves ~0.5 m


def test_fleet_refuses_a_step_that_does_not_divide_the_period() -> None:
    spec = VehicleSpec("crazyflie", "cmd_acc", physics_step=0.003)
    with pytest.raises(ScenarioError, match="divide"):
        RotorPyFleet(spec, np.zeros((1, 3)), np.zeros((1, 3)), 0.01)
    with pytest.raises(ScenarioError, match=r"plant\.wind"):
        WindSpec("dryden", sigma=[-1.0, 0, 0])


def test_conditional_integration_cures_windup_on_stable_drones() -> None:
    """The paper's drones without their uncertainty (E = -2 I3, Gamma = I3: stable) and
    |u_i| <= 10 m/s^2: the internal model winds up while the start saturates the drones,
    and the loop never recovers; conditional integration brings it back."""
    sc = ff.paper_scenario(2).with_settings(mode="sampled", duration=60.0)
    sc = replace(sc, plant=sc.plant.scaled(0.0))
    tails = {}
    for remedy in ("none", "conditional"):
        ds = ff.simulate(replace(sc, actuation=Actuation(np.full(5, 10.0), "norm", remedy)))
        tails[remedy] = float(np.linalg.norm(ds.e.values[-200:], axis=-1).max())
        if remedy == "none":
            assert ds.saturation.values.min() > 0.9  # pinned at the limit
        else:
            assert ds.saturation.values.max() < 0.2
    assert tails["none"] > 50.0 and tails["conditional"] < 2.0


@pytest.mark.parametrize(
    ("wind", "expected"),
    [
        (WindSpec("constant", velocity=[1.0, -2.0, 0.5]), [1.0, -2.0, 0.5]),
        # amplitude * sin(2 pi f (t + phase)) at the last physics step, t = 0.01 - 0.005
        (
            WindSpec("sinusoid", amplitude=[1.0, 0, 0], frequency=[2.0, 0, 0], phase=[0.1, 0, 0]),
            [np.sin(2 * np.pi * 2.0 * (0.005 + 0.1)), 0.0, 0.0],
        ),
    ],
)
def test_rotorpy_winds_reach_the_vehicles(wind: WindSpec, expected: list) -> None:
    spec = VehicleSpec("crazyflie", "cmd_acc", physics_step=0.005, wind=wind)
    fleet = RotorPyFleet(spec, np.zeros((2, 3)), np.zeros((2, 3)), 0.01)
    p, v = np.zeros((2, 3)), np.zeros((2, 3))
    fleet.advance(0.0, p, v, np.zeros((2, 3)))
    np.testing.assert_allclose(fleet.sample()["wind"], [expected, expected], atol=1e-12)
    assert np.isfinite(p).all() and (p != 0).any()  # the wind moved them


def test_swarm_warns_when_its_plant_cannot_keep_real_time() -> None:
    from formflight.runtime.flight import plant_budget_warning

    heavy = load_scenario(EXAMPLES / "crazyflie.toml")  # 5 drones x 5 steps of ~1 ms a tick
    line = plant_budget_warning(heavy)
    assert line is not None and "fall behind real time" in line
    doc = _doc()
    doc["plant"]["physics_step"] = 0.05
    doc["simulation"].update(rate_hz=20.0, sample_interval=0.05)
    light = parse_document(doc).scenario()  # 2 drones x 1 step of ~1 ms in 50 ms
    assert plant_budget_warning(light) is None
    assert plant_budget_warning(ff.paper_scenario(1)) is None


def test_check_reports_the_true_plant() -> None:
    from formflight.scenario.checks import check

    doc = _doc()
    rows = {c.name: c for c in check(parse_document(doc)).conditions}
    assert rows["true plant"].ok and "RotorPy crazyflie via cmd_motor_speeds" in (
        rows["true plant"].detail
    )
    doc["simulation"]["mode"] = "continuous"
    bad = {c.name: c for c in check(parse_document(doc)).conditions}["true plant"]
    assert not bad.ok and bad.grade == "standing"
    limited = copy.deepcopy(tomllib.loads((EXAMPLES / "paper.toml").read_text()))
    limited["drones"]["u_max"] = 40.0
    row = {c.name: c for c in check(parse_document(limited)).conditions}["true plant"]
    assert "|u_i| <= 40" in row.detail and "unstable" in row.detail
