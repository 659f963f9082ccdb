"""Identifying a RotorPy vehicle's nominal model: plants.identify and `formflight identify`.

Each flight costs about 1 ms of wall time per 2 ms physics step, so the flights are short
(8 s, 800 samples at 100 Hz) and each is flown once per module.
"""

import json
import tomllib

import numpy as np
import pytest
from click.testing import CliRunner

pytest.importorskip("rotorpy")

from formflight.cli.main import main
from formflight.plants.identify import identify
from formflight.plants.vehicle import VehicleSpec

FLIGHT = 8.0

# Tolerances. The first-order lag stands in for the attitude loop and the motor lag (a
# third-order chain on x, y): what it misses is left in the residual, rms ~0.03 m/s^2 on
# velocities of rms ~0.3 m/s and commands of rms ~0.8 m/s^2. By Cauchy-Schwarz, an
# unmodelled acceleration of that size can move the least-squares E by at most about
# rms / rms(v) ~ 0.1 1/s and Gamma by rms / rms(u) ~ 0.04; hence 0.1 on both (on E, still
# under half the crazyflie's rotor drag, 0.18..0.24 1/s, so runs with and without drag are
# told apart). Ignoring the lag altogether biases E by +0.1..+0.8 (see test_lag_matters).
E_TOL, GAMMA_TOL = 0.1, 0.1


@pytest.fixture(scope="module")
def ideal():
    spec = VehicleSpec(vehicle="crazyflie", command="cmd_acc", aero=False)
    return identify(spec, duration=FLIGHT, seed=1)


@pytest.fixture(scope="module")
def dragged():
    spec = VehicleSpec(vehicle="crazyflie", command="cmd_acc", aero=True)
    return identify(spec, duration=FLIGHT, seed=1)


def test_without_drag_the_vehicle_is_a_lagged_double_integrator(ideal):
    assert ideal.saturation == 0.0  # the excitation stays within the motors' range
    assert np.abs(ideal.E).max() < E_TOL
    assert np.abs(ideal.Gamma - np.eye(3)).max() < GAMMA_TOL
    assert (ideal.r2 > 0.99).all()
    # z's lag is the motors' (RotorPy's tau_m); x, y add the attitude loop's
    tau_m = VehicleSpec(vehicle="crazyflie").params["tau_m"]
    assert ideal.tau[2] == pytest.approx(tau_m, rel=0.2)
    assert (ideal.tau[:2] > 1.5 * ideal.tau[2]).all()
    # with RotorPy's drag off the nominal has none either: the uncertainty is what is left
    assert not ideal.E_nom.any()
    np.testing.assert_array_equal(ideal.dE, ideal.E - ideal.E_nom)


def test_lag_matters(ideal):
    """The plain double-integrator fit explains less and must absorb the lag into E."""
    assert (ideal.r2_nolag < ideal.r2).all()
    assert (np.diag(ideal.E_nolag)[:2] > E_TOL).all()


def test_drag_has_the_nominal_sign_and_size(dragged, ideal):
    """The crazyflie's only drag is RotorPy's linear rotor drag (its c_D are 0), which is
    what nominal_model linearises; within a factor 2, which the lag model's E_TOL allows
    against the nominal's 0.18..0.24 1/s."""
    e_id, e_nom = np.diag(dragged.E), np.diag(dragged.E_nom)
    assert (e_nom < 0).all() and (e_id < 0).all()
    ratio = e_id / e_nom
    assert ((ratio > 0.5) & (ratio < 2.0)).all(), ratio
    assert (np.diag(dragged.E) < np.diag(ideal.E)).all()  # drag damps every axis
    assert np.abs(dragged.Gamma - np.eye(3)).max() < GAMMA_TOL


def test_identify_repeats_given_the_seed():
    spec = VehicleSpec(vehicle="crazyflie", command="cmd_acc", aero=False)
    a, b = (identify(spec, duration=2.0, seed=3) for _ in range(2))
    assert np.array_equal(a.E, b.E) and np.array_equal(a.tau, b.tau)


def _cli(*args):
    return CliRunner().invoke(main, ["identify", *args])


def test_cli_prints_the_table_and_snippet():
    run = _cli("crazyflie", "--duration", "2.5", "--no-progress")
    assert run.exit_code == 0, run.output
    out = run.stdout
    assert "[drones]" in out and "E_nom = [[" in out and "Gamma_nom = [[" in out
    assert "tau" in out and "E_nom" in out
    snippet = out[out.index("[drones]") :]
    doc = tomllib.loads(snippet)["drones"]
    assert np.array(doc["E_nom"]).shape == (3, 3)
    assert np.array(doc["Gamma_nom"]).shape == (3, 3)


def test_cli_json():
    run = _cli("crazyflie", "--duration", "2", "--json", "--command", "cmd_acc", "--no-aero")
    assert run.exit_code == 0, run.output
    doc = json.loads(run.stdout)
    assert doc["command"] == "cmd_acc" and doc["aero"] is False
    assert np.array(doc["uncertainty"]["dE"]).shape == (3, 3)
    assert len(doc["tau"]) == 3 and "[drones]" in doc["snippet"]


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["nosuch"], "plant.vehicle"),
        (["crazyflie", "--duration", "0.5"], "duration"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2(args, field):
    run = _cli(*args, "--no-progress")
    assert run.exit_code == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in run.stderr


def test_cli_parameter_file_lacking_keys(tmp_path):
    path = tmp_path / "quad.toml"
    path.write_text("mass = 0.5\n")
    run = _cli(str(path))
    assert run.exit_code == 2
    assert "plant.vehicle" in run.stderr and "lacks" in run.stderr
