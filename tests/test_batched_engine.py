"""The batched quadrotor fleet inside the sampled engine: chosen by ``[plant] fleet`` (or
by the number of vehicles), threaded over vehicles bit for bit with one thread, the same
result variables as the per-vehicle RotorPy path and the same flight to its accuracy."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from formflight.engines import simulate
from formflight.engines.sampled import SampledSwarm
from formflight.engines.threads import compute_threads
from formflight.errors import ScenarioError
from formflight.plants import BATCHED_FROM, BatchedFleet, RotorPyFleet, VehicleSpec
from formflight.scenario import parse_document

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
LARGE = tomllib.loads((EXAMPLES / "crazyflie-1000.toml").read_text())
SMALL = tomllib.loads((EXAMPLES / "crazyflie.toml").read_text())


def _large(count: int, seconds: float, **plant: object) -> dict:
    doc = copy.deepcopy(LARGE)
    doc["drones"]["count"] = count
    doc["graph"]["leader_to"] = list(range(1, 11))
    doc["formation"]["columns"] = doc["drones"]["p_init"]["columns"] = 10
    doc["simulation"]["duration"] = seconds
    doc["plant"].update(plant)
    return doc


def _small(seconds: float, **plant: object) -> dict:
    doc = copy.deepcopy(SMALL)
    doc["simulation"]["duration"] = seconds
    doc["plant"].update(plant)
    return doc


def test_the_fleet_is_chosen_by_the_key_and_the_count() -> None:
    for doc, fleet in (
        (_small(0.1), RotorPyFleet),
        (_small(0.1, fleet="batched"), BatchedFleet),
        (_large(BATCHED_FROM, 0.1), BatchedFleet),
        (_large(BATCHED_FROM, 0.1, fleet="rotorpy"), RotorPyFleet),
    ):
        sc = parse_document(doc).scenario()
        assert isinstance(SampledSwarm(sc).true_plant, fleet)
    # the key travels with the scenario (and old scenarios, without it, read as "auto")
    sc = parse_document(_small(0.1, fleet="batched")).scenario()
    assert sc.vehicle is not None and VehicleSpec.from_dict(sc.vehicle.to_dict()).fleet == "batched"
    assert "fleet" not in parse_document(_small(0.1)).scenario().vehicle.to_dict()  # type: ignore[union-attr]


def test_a_bad_fleet_names_the_key() -> None:
    with pytest.raises(ScenarioError, match=r"plant\.fleet"):
        parse_document(_small(0.1, fleet="gpu")).scenario()
    doc = _small(0.1)
    doc["plant"] = {"model": "double-integrator", "fleet": "batched"}
    with pytest.raises(ScenarioError, match=r"plant\.fleet"):
        parse_document(doc).scenario()


def test_threads_give_the_numbers_of_one_thread() -> None:
    sc = parse_document(_large(160, 0.3)).scenario()
    with compute_threads(1):
        one = simulate(sc)
    with compute_threads(2):
        two = simulate(sc)
    for ds in (one, two):  # when and how long: the clock's
        for name in ("wall_time_s", "date_created", "history"):
            del ds.attrs[name]
    assert one.identical(two)


def test_the_batched_flight_is_the_rotorpy_flight() -> None:
    """The crazyflie example (5 vehicles, Dryden gust) for 2 s on both paths: the same
    variables, positions within the RK45-against-RK4 bound of tests/test_batched_fleet.py."""
    ref = simulate(parse_document(_small(2.0)).scenario())
    mine = simulate(parse_document(_small(2.0, fleet="batched")).scenario())
    assert set(ref.data_vars) == set(mine.data_vars)
    for name in ("attitude", "rotor_speeds", "thrust", "wind", "saturated", "saturation"):
        assert name in mine and mine[name].dims == ref[name].dims
    assert float(abs(mine.p - ref.p).max()) < 1e-8
    assert (mine.wind == ref.wind).all()  # the same gusts, bit for bit
    assert float(abs(mine.rotor_speeds - ref.rotor_speeds).max()) < 1e-4
    assert np.array_equal(mine.saturated.values, ref.saturated.values)


def test_identify_flies_either_fleet() -> None:
    """``formflight identify --fleet batched``: the same fit to the integrators' agreement."""
    from formflight.plants.identify import identify

    ref = identify(VehicleSpec(fleet="rotorpy"), duration=4.0)
    mine = identify(VehicleSpec(fleet="batched"), duration=4.0)
    assert np.abs(mine.E - ref.E).max() < 1e-5
    assert np.abs(mine.Gamma - ref.Gamma).max() < 1e-5
    assert mine.saturation == ref.saturation


def test_identify_cli_takes_the_fleet() -> None:
    from click.testing import CliRunner

    from formflight.cli.main import main

    args = ["identify", "crazyflie", "--duration", "2", "--fleet", "batched", "--no-progress"]
    run = CliRunner().invoke(main, args)
    assert run.exit_code == 0, run.output
    assert "[drones]" in run.output


def test_step_cost_times_the_fleet_the_swarm_flies() -> None:
    from formflight.plants import step_cost

    batched = step_cost(VehicleSpec(fleet="batched"), steps=50, n=100)
    assert 0 < batched < 1e-4  # a few us a vehicle-step at most, loaded machine and all
    assert step_cost(VehicleSpec(), steps=2) > 10 * batched  # RotorPy's own step


def test_the_swarm_plant_flies_the_batched_fleet() -> None:
    """``formflight swarm``'s plant process (``plants.make_plant``, one thread), every
    message on time (lockstep): the engine's flight with the batched fleet, to rounding."""
    from formflight.engines.sampled import simulate_sampled
    from formflight.runtime.lockstep import run_lockstep

    sc = parse_document(_small(0.5, fleet="batched")).scenario()
    eng = simulate_sampled(sc)
    res = run_lockstep(sc)
    s = sc.simulation
    k = np.minimum(np.round(s.times * s.rate_hz).astype(int), res.x.shape[0] - 1)
    assert np.abs(res.p[k] - eng["p"].values).max() < 1e-9


def test_a_batched_run_compiles_its_kernel_first() -> None:
    from formflight.engines.compile import _kernels, cache_is_cold, prepare

    prepare([parse_document(_large(BATCHED_FROM, 0.1)).scenario()], notice=None)
    assert all(k.overloads for k in _kernels("quadrotor"))
    assert not cache_is_cold(["quadrotor"])
