"""Commands a quadrotor can fly (issue 26, item 5): the vehicle-aware limit on the law's
command, a command no attitude flies, and one attitude loop for both commands."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from formflight.plants import BatchedFleet, CommandLimit, RotorPyFleet, VehicleSpec
from formflight.plants.vehicle import G, checked_params, named_params

EPS = np.finfo(float).eps
vectors = st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3)


@settings(max_examples=200)
@given(
    u=st.lists(vectors, min_size=1, max_size=8), name=st.sampled_from(["crazyflie", "hummingbird"])
)
def test_the_limit_keeps_thrust_and_tilt_and_the_direction(u: list, name: str) -> None:
    lim = CommandLimit.of(named_params(name))
    u = np.array(u)
    out, limited = lim.apply(u)
    f = out + np.array([0.0, 0.0, G])
    tol = 64 * EPS * max(1.0, float(np.abs(u).max()))
    assert (f[:, 2] >= lim.f_min - tol).all() and (f[:, 2] <= lim.f_max + tol).all()
    assert (np.linalg.norm(f, axis=1) <= lim.f_max + tol).all()
    h = np.hypot(f[:, 0], f[:, 1])
    assert (h <= f[:, 2] * np.tan(lim.max_tilt) + tol).all()
    inside = ~limited
    assert (out[inside] == u[inside]).all()  # what it flies anyway, bit for bit
    # the horizontal direction is kept (where there is one)
    hu = np.hypot(u[:, 0], u[:, 1])
    keep = (hu > 1e-9) & (h > 1e-9)
    cross = u[keep, 0] * out[keep, 1] - u[keep, 1] * out[keep, 0]
    assert (np.abs(cross) <= 1e-9 * hu[keep] * h[keep]).all()
    assert ((u[keep, :2] * out[keep, :2]).sum(axis=1) > 0).all()


def test_the_limit_is_the_vehicles() -> None:
    q = named_params("crazyflie")
    cf = CommandLimit.of(q)
    full = 4 * q["k_eta"] * q["rotor_speed_max"] ** 2 / q["mass"]  # 1.95 g
    assert cf.f_max == pytest.approx(0.8 * full) and cf.f_min == pytest.approx(0.2 * G)
    assert 0 < cf.f_min < G and cf.up > 0 and cf.down > 0
    assert cf.sideways == pytest.approx(G)  # 45 degrees at hover thrust
    text = cf.describe()
    assert "tilt <= 45 deg" in text and "up 5.52" in text


@pytest.mark.parametrize("fleet", [BatchedFleet, RotorPyFleet])
def test_a_limited_vehicle_flies_what_tips_an_unlimited_one_over(fleet: type) -> None:
    """u = (30, 0, 0) m/s^2 for 1 s: unlimited, the Crazyflie's motors saturate and it
    tips past 90 degrees; limited, it tilts 45 degrees, holds its height, flags it."""
    tilts, heights, flags = {}, {}, {}
    for limit in ("none", "vehicle"):
        spec = VehicleSpec(command_limit=limit)  # type: ignore[arg-type]
        plant = fleet(spec, np.zeros((1, 3)), np.zeros((1, 3)), 0.01)
        p, v, tilt, flagged = np.zeros((1, 3)), np.zeros((1, 3)), 0.0, 0
        for k in range(100):
            flagged += int(plant.advance(k * 0.01, p, v, np.array([[30.0, 0.0, 0.0]]))[0])
            q = plant.s[0, 6:10] if fleet is BatchedFleet else plant.states[0]["q"]
            tilt = max(tilt, float(np.degrees(np.arccos(Rotation.from_quat(q).as_matrix()[2, 2]))))
        tilts[limit], heights[limit], flags[limit] = tilt, p[0, 2], flagged
    assert tilts["none"] > 90.0 and heights["none"] < -1.0
    assert tilts["vehicle"] < 46.0 and abs(heights["vehicle"]) < 0.5
    assert flags["vehicle"] == 100  # a limited command counts as clipped (anti-windup)


def test_minus_g_is_flown_with_the_limit() -> None:
    for fleet in (BatchedFleet, RotorPyFleet):
        plant = fleet(
            VehicleSpec(command_limit="vehicle"), np.zeros((1, 3)), np.zeros((1, 3)), 0.01
        )
        p, v = np.zeros((1, 3)), np.zeros((1, 3))
        plant.advance(0.0, p, v, np.array([[0.0, 0.0, -G]]))  # falls at g - f_min, no error
        assert v[0, 2] < 0 and np.isfinite(p).all()


def test_both_commands_fly_the_same_attitude_loop_without_gains_in_the_file() -> None:
    """A parameter file without kp_att, kd_att: RotorPy's SE3Control (310, 57) and its
    Multirotor's cmd_acc (3000, 360) would differ; both get the same gains, both fly alike."""
    params = dict(importlib.import_module("rotorpy.vehicles.px4_sihsim_quadx_params").quad_params)
    assert "kp_att" not in params
    assert checked_params(params, "px4")["kp_att"] == 310.0
    flights = []
    for command in ("cmd_motor_speeds", "cmd_acc"):
        spec = VehicleSpec(vehicle="px4.toml", params=params, command=command)  # type: ignore[arg-type]
        plant = RotorPyFleet(spec, np.zeros((1, 3)), np.zeros((1, 3)), 0.01)
        p, v = np.zeros((1, 3)), np.zeros((1, 3))
        for k in range(30):
            plant.advance(k * 0.01, p, v, np.array([[2.0, -1.0, 0.5]]) - 2.0 * v)
        flights.append(p.copy())
    assert np.abs(flights[0] - flights[1]).max() < 1e-9


def test_check_and_identify_show_the_limit() -> None:
    from pathlib import Path

    from click.testing import CliRunner

    from formflight.cli.main import main

    example = Path(__file__).resolve().parents[1] / "examples"
    out = CliRunner().invoke(main, ["check", str(example / "crazyflie.toml")]).output
    assert "command limit: specific thrust 1.96..15.3 m/s^2" in out
    assert "(not applied: plant.command_limit)" in out
    out = CliRunner().invoke(main, ["check", str(example / "crazyflie-1000.toml")]).output
    assert "command limit: specific thrust" in out and "not applied" not in out
    run = CliRunner().invoke(main, ["identify", "crazyflie", "--duration", "2", "--no-progress"])
    assert "command limit: specific thrust 1.96..15.3" in run.output


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda d: np.linalg.norm(d) > 1e-3),
    st.sampled_from(["crazyflie", "hummingbird"]),
)
def test_the_braking_bound_is_inside_the_limit_in_every_direction(d: list, name: str) -> None:
    """``CommandLimit.braking`` (the ball about hover inside the limit): an acceleration of
    that size in any direction passes the limit unchanged, and a little more does not in
    the tightest direction."""
    lim = CommandLimit.of(named_params(name))
    r = lim.braking
    u = r * (1.0 - 1e-9) * np.asarray(d) / np.linalg.norm(d)
    out, limited = lim.apply(u[None])
    assert not limited[0]
    np.testing.assert_allclose(out[0], u, rtol=0, atol=1e-12)
    tight = [np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])]
    assert any(lim.apply((1.01 * r * t)[None])[1][0] for t in tight) or r < lim.sideways


def test_the_filter_brakes_within_the_vehicles_limit() -> None:
    """A command-limited vehicle's filter assumes half the limit's braking bound (as half
    the smallest ``u_max`` for double integrators); an unlimited one the default."""
    from dataclasses import replace

    from formflight.engines.safety import barrier_params
    from formflight.safety import BarrierFilter
    from formflight.safety.spec import BRAKING_SHARE, DEFAULT_BRAKING
    from formflight.scenario import load_scenario
    from formflight.scenario.model import Safety
    from tests.test_plants import EXAMPLES

    sc = load_scenario(EXAMPLES / "crazyflie.toml")
    sc = replace(sc, safety=Safety(0.1, BarrierFilter()))
    assert sc.vehicle is not None
    assert barrier_params(sc).braking == DEFAULT_BRAKING
    limited = replace(sc, vehicle=replace(sc.vehicle, command_limit="vehicle"))
    bound = CommandLimit.of(named_params("crazyflie")).braking
    assert barrier_params(limited).braking == pytest.approx(BRAKING_SHARE * bound)
