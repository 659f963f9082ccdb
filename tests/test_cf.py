"""Result files are self-describing (CF-1.10), compressed, reproducible and re-flyable.

Each writer is checked on a real file: the in-memory dataset (``formflight run``,
continuous), the streamed one (sampled mode, a lossy network), a RotorPy vehicle's
(skipped without RotorPy) and the swarm's report (real processes, one short flight), by
formflight's own rules and by the IOOS compliance checker's CF-1.10 suite.
"""

import os
import subprocess
import sys
import warnings
from dataclasses import replace
from datetime import datetime
from pathlib import Path

import cf_xarray  # noqa: F401  (registers the .cf accessor)
import h5py
import numpy as np
import pytest
import xarray as xr
from compliance_checker.runner import CheckSuite

from formflight.engines import simulate
from formflight.engines.sampled import simulate_sampled
from formflight.errors import ScenarioError
from formflight.results import cf
from formflight.results.describe import formation_offsets, graph_edges
from formflight.results.output import OutputDir, load_dataset
from formflight.scenario import Scenario, load_scenario, load_spec, paper_scenario

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "SOURCE_DATE_EPOCH": "1700000000"}
STATIC = (
    "edge_source",
    "edge_target",
    "edge_weight",
    "leader_weight",
    "formation_offset",
    "E_nom",
    "Gamma_nom",
    "dE",
    "dGamma",
)


#: The one rule of the compliance checker that a result file breaks, on purpose: it guesses
#: from the *name* ``time`` that the dimension is a CF time coordinate and wants
#: ``standard_name = "time"``, which (in the same checker, section 4.4) needs units with a
#: reference date, which plain xarray decodes to dates. A flight has no date: its ``time``
#: is elapsed seconds (units ``s``), which CF allows; CF does not standardise names.
NAME_GUESS = "Coordinate variable 'time' should have standard_name='time', found: 'None'"
#: A check of the compliance checker that fails on string coordinates (x, y, z): its bug.
CHECKER_BUGS = {"check_coordinate_variables_strict_monotonicity"}


def cf_checker_failures(path: Path) -> list[str]:
    """What the IOOS compliance checker's CF-1.10 suite finds wrong in the file (medium
    and high priority; low ones are recommendations), less :data:`NAME_GUESS`."""
    suite = CheckSuite()
    with warnings.catch_warnings():  # its deprecated IOOS SOS checkers, not used here
        warnings.simplefilter("ignore", DeprecationWarning)
        suite.load_all_available_checkers()
    ds = suite.load_dataset(str(path))
    results, crashed = suite.run_all(ds, ["cf:1.10"], skip_checks=[])["cf:1.10"]
    ds.close()
    out = [f"the checker crashed in {name}" for name in set(crashed) - CHECKER_BUGS]
    for r in results:
        scored, possible = r.value if isinstance(r.value, tuple) else (r.value, True)
        if r.weight >= 2 and scored < possible:
            out += [f"{r.name}: {m}" for m in r.msgs if m != NAME_GUESS]
    return out


def cf_problems(path: Path) -> list[str]:
    """Every way the file at ``path`` breaks the rules of docs/results.md (empty: none)."""
    out = []
    ds = load_dataset(path)
    for key in ("title", "history", "source", "references", "date_created"):
        if not (isinstance(ds.attrs.get(key), str) and ds.attrs[key]):
            out.append(f"global attribute {key} missing")
    if ds.attrs.get("Conventions") != "CF-1.10":
        out.append("Conventions is not CF-1.10")
    datetime.fromisoformat(ds.attrs["date_created"])
    if "doi:10.3390/drones6100266" not in ds.attrs["references"]:
        out.append("references lacks the paper")
    for pkg in ("formflight", "numpy", "scipy", "numba", "xarray", "h5netcdf"):
        if pkg not in ds.attrs["source"]:
            out.append(f"source lacks {pkg}")
    if "wall_time_s" in ds.attrs:
        out.append("the wall time is stored without record_timing")
    with xr.open_dataset(path) as plain:  # as users open it: seconds, not dates
        if plain["time"].dtype != np.float64 or plain["time"].attrs.get("units") != "s":
            out.append(f"time opens as {plain['time'].dtype}, {plain['time'].attrs}")
    for name, var in ds.variables.items():
        if "long_name" not in var.attrs and "standard_name" not in var.attrs:
            out.append(f"{name} has no long_name")
        if name not in ds.coords and "units" not in var.attrs:
            out.append(f"{name} has no units")
        if "flag_values" in var.attrs:
            if len(var.attrs["flag_meanings"].split()) != np.size(var.attrs["flag_values"]):
                out.append(f"{name}: flag_values and flag_meanings differ in number")
    for name in STATIC:
        if name not in ds:
            out.append(f"{name} missing")
    with h5py.File(path, "r") as f:
        for name in ds.coords:
            if "_FillValue" in f[name].attrs:
                out.append(f"coordinate {name} has a _FillValue")
        for name, var in ds.data_vars.items():
            h5 = f[name]
            if var.size > 1 and var.dtype.kind in "fiu":
                if h5.compression != "gzip" or not h5.shuffle:
                    out.append(f"{name} is not compressed (zlib + shuffle)")
    if ds.cf.coordinates.get("time"):
        out.append("cf_xarray takes the elapsed time for a dated time coordinate")
    return out + cf_checker_failures(path)


def _run(args: list[str], cwd: Path, **env: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "formflight", *args, "--no-progress"]
    res = subprocess.run(
        cmd, cwd=cwd, env={**ENV, **env}, capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return res


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two identical continuous runs and two identical streamed (lossy, sampled) runs,
    each pair from its own folder with the same command line."""
    base = tmp_path_factory.mktemp("cf")
    out = {}
    for kind, args in {
        "paper": ["run", str(EXAMPLES / "paper.toml"), "--duration", "3"],
        "lossy": ["run", str(EXAMPLES / "lossy-paper.toml"), "--duration", "2"],
    }.items():
        for copy in ("a", "b"):
            cwd = base / kind / copy
            cwd.mkdir(parents=True)
            _run([*args, "--out", "out"], cwd)
            out[kind, copy] = next((cwd / "out").glob("*.nc"))
    return out


@pytest.mark.parametrize("kind", ["paper", "lossy"])
def test_files_follow_cf(runs, kind):
    assert cf_problems(runs[kind, "a"]) == []


@pytest.mark.parametrize("kind", ["paper", "lossy"])
def test_identical_runs_give_identical_bytes(runs, kind):
    a, b = runs[kind, "a"], runs[kind, "b"]
    assert a.read_bytes() == b.read_bytes()
    ds = load_dataset(a)
    assert ds.attrs["date_created"] == "2023-11-14T22:13:20Z"
    assert ds.attrs["history"].startswith("2023-11-14T22:13:20Z formflight run ")
    assert ds.attrs["history"].endswith("--out out --no-progress")


def test_the_run_is_described_by_variables(runs):
    ds = load_dataset(runs["paper", "a"])
    sc = load_scenario(EXAMPLES / "paper.toml")
    src, dst, w = graph_edges(ds)
    assert [(int(a), int(b), float(c)) for a, b, c in zip(src, dst, w)] == sc.graph.edges
    assert ds["edge_source"].dims == ("edge",)
    np.testing.assert_array_equal(formation_offsets(ds), sc.formation)
    np.testing.assert_array_equal(ds["leader_weight"].values, sc.graph.leader_weights)
    for name in ("E_nom", "Gamma_nom", "dE", "dGamma"):
        assert ds[name].dims == ("drone", "axis", "axis2")
        np.testing.assert_array_equal(ds[name].values, getattr(sc.plant, name))
    np.testing.assert_allclose(ds["time"].values[[0, -1]], [0.0, 3.0])


def test_plain_xarray_gives_seconds(runs):
    """``xr.open_dataset(path)`` with no options, as users open a file: seconds from the
    start, selectable by number."""
    with xr.open_dataset(runs["paper", "a"]) as ds:
        assert ds["time"].dtype == np.float64
        assert float(ds["time"][-1]) == 3.0
        at = ds["e"].sel(time=1.5, method="nearest")
        assert float(at["time"]) == pytest.approx(1.5, abs=0.02)
        np.testing.assert_array_equal(
            at.values, load_dataset(runs["paper", "a"])["e"].sel(time=1.5, method="nearest").values
        )
        assert Scenario.from_dataset(ds).name == "paper, gain set 1"


def test_files_from_before_elapsed_time_still_load(runs, tmp_path):
    """A file written with the placeholder date (``seconds since 1970-01-01``) reads as
    seconds with this version's attributes, and re-flies."""
    old = tmp_path / "old.nc"
    old.write_bytes(runs["paper", "a"].read_bytes())
    with h5py.File(old, "r+") as f:
        f["time"].attrs["units"] = cf.LEGACY_TIME_UNITS
        f["time"].attrs["standard_name"] = "time"
    with xr.open_dataset(old) as raw:  # what such a file gave plain xarray: dates
        assert raw["time"].dtype.kind == "M"
    ds = load_dataset(old)
    assert ds["time"].dtype == np.float64 and ds["time"].attrs == cf.coordinate_attrs()["time"]
    np.testing.assert_array_equal(ds["time"].values, load_dataset(runs["paper", "a"])["time"])
    assert (
        Scenario.from_dataset(ds).to_dict()
        == load_scenario(EXAMPLES / "paper.toml").with_settings(duration=3.0).to_dict()
    )


def test_a_result_file_reflies_bit_for_bit(runs, tmp_path):
    first = runs["paper", "a"]
    _run(["run", str(first), "--out", str(tmp_path)], tmp_path)
    again = load_dataset(tmp_path / f"{first.stem}.nc")
    ds = load_dataset(first)
    assert again.attrs["scenario"] == ds.attrs["scenario"]
    for name in ("p", "v", "u", "alpha", "p_hat"):
        np.testing.assert_array_equal(again[name].values, ds[name].values)


def _scenarios() -> dict[str, Scenario]:
    return {
        "paper": paper_scenario(2),
        "sampled": load_scenario(EXAMPLES / "paper.toml").with_settings(mode="sampled"),
        "lossy": load_scenario(EXAMPLES / "lossy-paper.toml"),
        "random-uncertainty": load_scenario(EXAMPLES / "random-uncertainty.toml"),
        "multitone": load_scenario(EXAMPLES / "multitone-star-chain.yaml"),
        "internal": load_scenario(EXAMPLES / "paper.toml").with_settings(save_internal=True),
    }


@pytest.mark.parametrize("name", list(_scenarios()))
def test_the_scenario_round_trips(name):
    sc = _scenarios()[name]
    back = Scenario.from_dataset(xr.Dataset(attrs={"scenario": sc.to_json()}))
    assert back.to_dict() == sc.to_dict()
    np.testing.assert_array_equal(back.leader.alpha0, sc.leader.alpha0)
    assert back.leader.name == sc.leader.name


@pytest.mark.parametrize("seed", range(6))
def test_random_scenarios_round_trip(seed):
    from tests.random_scenarios import random_scenario

    sc = random_scenario(seed, n=5, mode="sampled" if seed % 2 else "continuous")
    back = Scenario.from_dict(sc.to_dict())
    assert back.to_dict() == sc.to_dict()
    for name in ("E_nom", "Gamma_nom", "dE", "dGamma"):
        np.testing.assert_array_equal(getattr(back.plant, name), getattr(sc.plant, name))
    np.testing.assert_array_equal(back.graph.adjacency, sc.graph.adjacency)


def test_a_rotorpy_scenario_round_trips():
    pytest.importorskip("rotorpy")
    sc = load_scenario(EXAMPLES / "crazyflie.toml")
    back = Scenario.from_dataset(xr.Dataset(attrs={"scenario": sc.to_json()}))
    assert back.to_dict() == sc.to_dict()
    assert back.vehicle is not None and back.vehicle.wind is not None


def test_a_rebuilt_scenario_flies_identically():
    sc = paper_scenario(1).with_settings(duration=2.0)
    ds = simulate(sc)
    again = simulate(Scenario.from_dataset(ds))
    np.testing.assert_array_equal(again["p"].values, ds["p"].values)
    sampled = load_scenario(EXAMPLES / "lossy-paper.toml").with_settings(duration=1.0)
    ds = simulate_sampled(sampled)
    np.testing.assert_array_equal(simulate_sampled(Scenario.from_dataset(ds))["p"], ds["p"])


def test_not_a_result_is_a_clear_error(tmp_path):
    with pytest.raises(ScenarioError, match="no 'scenario' attribute"):
        Scenario.from_dataset(xr.Dataset())
    bad = tmp_path / "x.nc"
    xr.Dataset({"a": ("t", [1.0])}).to_netcdf(bad, engine="h5netcdf")
    with pytest.raises(ScenarioError, match="not a formflight result"):
        load_spec(bad)
    with pytest.raises(ScenarioError, match="no such file"):
        load_spec(tmp_path / "missing.nc")


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_internal_states_on_request(tmp_path, mode):
    sc = paper_scenario(1).with_settings(duration=1.0, mode=mode)
    plain = simulate(sc)
    assert "zeta" not in plain and "z" not in plain
    ds = simulate(sc.with_settings(save_internal=True))
    phi = sc.phi
    assert ds["zeta"].dims == ("time", "drone", "coef", "axis")
    assert ds["z"].dims == ("time", "drone", "axis", "state") and ds.sizes["state"] == phi + 1
    # p_hat is the observer state's first row; everything starts at zero
    np.testing.assert_array_equal(ds["zeta"].values[:, :, 0, :], ds["p_hat"].values)
    assert not ds["z"].values[0].any() and ds["z"].values[-1].any()
    np.testing.assert_array_equal(ds["p"].values, plain["p"].values)  # nothing else changes
    if mode == "sampled":  # the stream writes them too
        path = tmp_path / "s.nc"
        streamed = simulate_sampled(sc.with_settings(save_internal=True), stream_to=path)
        np.testing.assert_array_equal(streamed["z"].values, ds["z"].values)
        assert cf_problems(path) == []


def test_wall_time_only_on_request(tmp_path):
    sc = paper_scenario(1).with_settings(duration=0.5)
    out = OutputDir(tmp_path)
    for stem, record in (("plain", False), ("timed", True)):
        ds = simulate(sc.with_settings(record_timing=record))
        assert ds.attrs["wall_time_s"] >= 0  # in memory, for the summary
        with out.transaction([f"{stem}.nc"]):
            out.write_dataset(f"{stem}.nc", ds)
    plain = load_dataset(tmp_path / "plain.nc")
    assert "wall_time_s" not in plain.attrs
    # from the Python API, history holds the call (pytest is not formflight's command line)
    assert plain.attrs["history"].endswith(
        " formflight.engines.simulate(<Scenario 'paper, gain set 1'>)"
    )
    assert load_dataset(tmp_path / "timed.nc").attrs["wall_time_s"] >= 0


def test_the_cli_flags_reach_the_settings(tmp_path):
    res = _run(
        [
            "run",
            str(EXAMPLES / "paper.toml"),
            "--duration",
            "0.5",
            "--save-internal",
            "--record-timing",
            "--out",
            str(tmp_path),
        ],
        tmp_path,
    )
    ds = load_dataset(tmp_path / "paper.nc")
    assert "zeta" in ds and "wall_time_s" in ds.attrs, res.stderr
    assert Scenario.from_dataset(ds).simulation.save_internal


def test_large_datasets_are_stored_plain(tmp_path, monkeypatch):
    """Beyond COMPRESS_MAX_BYTES neither writer compresses (deflate would cost more time
    than the little it saves on trajectories); below it both do."""
    sc = paper_scenario(1)
    sc = replace(sc, simulation=replace(sc.simulation, duration=2.0, mode="sampled"))
    for limit, packed in ((cf.COMPRESS_MAX_BYTES, True), (1000, False)):
        monkeypatch.setattr(cf, "COMPRESS_MAX_BYTES", limit)
        stream = tmp_path / f"stream-{limit}.nc"
        simulate_sampled(sc, stream_to=stream).close()
        ds = simulate(sc)
        memory = tmp_path / f"memory-{limit}.nc"
        ds.to_netcdf(memory, engine="h5netcdf", encoding=cf.encoding(ds))
        for path in (stream, memory):
            with h5py.File(path, "r") as f:
                assert (f["p"].compression == "gzip") is packed, (path, limit)


def test_compression_shrinks_the_file():
    ds = simulate(paper_scenario(2))  # 100 s; 1.65 MB plain, 1.02 MB packed
    packed = ds.to_netcdf(engine="h5netcdf", encoding=cf.encoding(ds))
    plain = ds.to_netcdf(engine="h5netcdf")
    assert len(bytes(packed)) < 0.7 * len(bytes(plain))


def test_the_swarm_report_follows_cf(tmp_path):
    cmd = ["swarm", "paper", "--duration", "1", "--rate", "50", "--out", str(tmp_path)]
    _run(cmd, tmp_path)
    path = tmp_path / "swarm.nc"
    assert cf_problems(path) == []
    ds = load_dataset(path)
    assert ds.attrs["history"].startswith("2023-11-14T22:13:20Z formflight swarm paper")
    assert Scenario.from_dataset(ds).name == "paper, gain set 1"
