"""``formflight sweep`` and :mod:`formflight.campaign`: grids, Monte Carlo, Dask, resume."""

from __future__ import annotations

import copy
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr
from click.testing import CliRunner

import formflight as ff
from formflight.campaign import (
    FIGURES,
    check_figures,
    figures_of,
    parse_vary,
    points,
    reseed,
    run_campaign,
    set_path,
)
from formflight.cli import main
from formflight.errors import OutputExistsError, ScenarioError
from formflight.results.output import load_dataset
from formflight.scenario import parse_document, read_document
from tests.dask_clusters import loopback_cluster, vehicle_scenario

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "examples" / "paper.toml"
GRID = ["sweep", "--vary", "gains.kappa=0.5,2", "--vary", "gains.mu_zeta=5,10"]


def _short(tmp: Path, duration: float = 3.0, name: str = "short") -> Path:
    text = PAPER.read_text().replace("duration = 100.0", f"duration = {duration}")
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path


def _figures_equal(
    ds: xr.Dataset, sel: dict[str, Any], direct: xr.Dataset, spec: Any = None
) -> None:
    """The point's figures are those of the direct run (and of `formflight check`)."""
    want = figures_of(direct)
    if spec is not None:
        want.update(check_figures(spec))
    assert set(want) == set(FIGURES) or spec is None
    for k in want:
        got = float(ds[k].sel(sel))
        assert (got == want[k]) or (np.isnan(got) and np.isnan(want[k])), k


@pytest.fixture(scope="module")
def client() -> Iterator[Any]:
    from dask.distributed import Client

    cluster = loopback_cluster(2)
    with Client(cluster) as c:
        yield c
    cluster.close()


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Any]:
    tmp = tmp_path_factory.mktemp("local")
    base = _short(tmp)
    out = tmp / "out"
    res = CliRunner().invoke(
        main,
        [*GRID, str(base), "--out", str(out), "--no-progress"],
    )
    assert res.exit_code == 0, res.output
    return base, out, res


# -- the grid ---------------------------------------------------------------------------------
def test_grid_writes_sweep_nc_and_a_point_equals_a_direct_run(local_sweep: Any) -> None:
    base, out, res = local_sweep
    ds = load_dataset(out / "sweep.nc")
    assert ds["peak_error"].dims == ("gains.kappa", "gains.mu_zeta")
    assert list(ds["gains.kappa"].values) == [0.5, 2.0]
    assert list(ds["gains.mu_zeta"].values) == [5, 10]
    assert (ds["status"].values == 0).all() and ds["status"].attrs[
        "flag_meanings"
    ] == "ok failed crashed"
    assert json.loads(ds.attrs["base_scenario"]) == read_document(base)
    assert "--vary gains.kappa=0.5,2" in ds.attrs["command"]
    doc = read_document(base)
    doc["gains"].update(kappa=0.5, mu_zeta=5)
    spec = parse_document(doc, str(base), base.stem)
    direct = ff.simulate(spec.scenario())
    _figures_equal(ds, {"gains.kappa": 0.5, "gains.mu_zeta": 5}, direct, spec)
    assert float(ds["margin"].sel({"gains.kappa": 0.5, "gains.mu_zeta": 5})) == 1e3  # capped
    # and what `formflight run` reports for that scenario
    run_doc = read_document(PAPER)
    run_doc["simulation"]["duration"] = 3.0
    run_doc["gains"].update(kappa=0.5, mu_zeta=5)
    assert ff.simulate(parse_document(run_doc).scenario()).e.equals(direct.e)
    assert len(list((out / "points").glob("*.json"))) == 4
    assert "4 points: 4 computed, 0 reused" in res.output
    assert res.output.count(" ok ") == 4


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_an_existing_cluster_through_scheduler_gives_the_same_dataset(
    local_sweep: Any, tmp_path: Path
) -> None:
    base, out, _ = local_sweep
    port = _free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    elsewhere = tmp_path / "worker"
    elsewhere.mkdir()
    dask = [str(Path(sys.executable).with_name("dask"))]
    if not Path(dask[0]).exists():
        dask = [sys.executable, "-m", "dask"]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env}
    procs = [
        subprocess.Popen(
            [*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            **quiet,  # type: ignore[call-overload]
        )
    ]
    try:
        address = f"tcp://127.0.0.1:{port}"
        procs.append(
            subprocess.Popen(  # in a folder of its own: it reads no scenario's files
                [*dask, "worker", address, "--nthreads", "1", "--no-dashboard"],
                cwd=elsewhere,
                **quiet,  # type: ignore[call-overload]
            )
        )
        from dask.distributed import Client

        deadline = time.monotonic() + 60
        while True:  # the scheduler is up and the worker has joined
            try:
                with Client(address, timeout="5s") as c:
                    c.wait_for_workers(1, timeout=30)
                break
            except (OSError, TimeoutError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        res = CliRunner().invoke(
            main,
            [*GRID, str(base), "--out", str(tmp_path / "remote"), "--scheduler", address],
        )
        assert res.exit_code == 0, res.output
        # a vehicle's parameter file beside the scenario, which the worker never sees
        vehicle = tmp_path / "vehicle"
        vehicle.mkdir()
        quad = vehicle_scenario(vehicle)
        res = CliRunner().invoke(
            main,
            ["sweep", str(quad), "--vary", "gains.kappa=1,2", "--scheduler", address,
             "--out", str(vehicle / "out"), "--no-progress"],
        )  # fmt: skip
        assert res.exit_code == 0, res.output
        ds = load_dataset(vehicle / "out" / "sweep.nc")
        assert (ds["status"].values == 0).all() and np.isfinite(ds["final_error"].values).all()
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    local = load_dataset(out / "sweep.nc")
    remote = load_dataset(tmp_path / "remote" / "sweep.nc")
    assert remote.attrs.pop("command") != local.attrs.pop("command")
    xr.testing.assert_identical(remote, local)


# -- resume, failures, refusals ---------------------------------------------------------------
def test_rerun_computes_only_the_missing_points(tmp_path: Path, client: Any) -> None:
    base = read_document(_short(tmp_path, 2.0))
    vary = [parse_vary("gains.kappa=0.5:2:3"), parse_vary("gains.mu_alpha=0.1,0.2")]
    out = tmp_path / "out"
    first = run_campaign(base, vary, out=out, client=client, progress=False)
    assert (first.computed, first.reused) == (6, 0)
    files = sorted((out / "points").glob("*.json"))
    for f in files[:2]:
        f.unlink()
    # sweep.nc of the first run is replaced only with force (the points are reused anyway)
    with pytest.raises(OutputExistsError, match=r"sweep\.nc"):
        run_campaign(base, vary, out=out, client=client, progress=False)
    again = run_campaign(base, vary, out=out, client=client, progress=False, force=True)
    assert (again.computed, again.reused) == (2, 4)
    xr.testing.assert_identical(again.dataset, first.dataset)
    assert load_dataset(out / "sweep.nc").equals(first.dataset)
    # a changed base is a new set of points (the hash is of the resolved document)
    base["simulation"]["duration"] = 1.0
    third = run_campaign(base, vary[:1], out=out, client=client, progress=False, force=True)
    assert (third.computed, third.reused) == (3, 0)


def test_ctrl_c_keeps_the_completed_points_and_a_rerun_resumes(tmp_path: Path) -> None:
    """A real SIGINT to a running ``formflight sweep``: exit 130, the completed points are
    on disk (sweep.nc is not), and the same command then computes only the rest."""
    out = tmp_path / "out"
    args = ["sweep", str(PAPER), "--vary", "gains.kappa=0.5:4:6", "--out", str(out)]
    # SIGINT as ctrl-c raises it, even where this test's parent ignores it (a background job)
    code = (
        "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "from formflight.cli import main; main(sys.argv[1:], prog_name='formflight')"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code, *args, "--no-progress"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    points_dir = out / "points"
    deadline = time.monotonic() + 120
    while len(list(points_dir.glob("*.json"))) < 2 and proc.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    kept = len(list(points_dir.glob("*.json")))
    line = f"formflight sweep stopped by SIGINT; kept {kept} completed points in {points_dir}"
    assert line in err
    assert 2 <= kept < 6 and not (out / "sweep.nc").exists()
    res = CliRunner().invoke(main, [*args, "--no-progress"])
    assert res.exit_code == 0, res.output
    assert f"6 points: {6 - kept} computed, {kept} reused" in res.output
    assert (load_dataset(out / "sweep.nc")["status"].values == 0).all()


def test_a_failing_point_is_recorded_and_the_others_complete(tmp_path: Path, client: Any) -> None:
    base = read_document(_short(tmp_path, 8.0))
    base["simulation"]["mode"] = "sampled"
    out = tmp_path / "out"
    res = run_campaign(
        base,
        [parse_vary("drones.u_max=20,40")],
        out=out,
        client=client,
        keep_runs=True,
        progress=False,
    )
    ds = res.dataset
    assert list(ds["status"].values) == [1, 0]
    assert "blew up" in str(ds["reason"].values[0]) and ds["reason"].values[1] == ""
    assert np.isnan(ds["peak_error"].values[0]) and ds["saturation"].values[1] > 0
    ok = res.points[1]
    run = load_dataset(out / "points" / f"{ok.digest}.nc")  # --keep-runs
    assert figures_of(run)["tail_error"] == float(ds["tail_error"].values[1])
    assert not (out / "points" / f"{res.points[0].digest}.nc").exists()


def test_a_bad_value_is_refused_before_any_work_naming_the_point(tmp_path: Path) -> None:
    base = _short(tmp_path)
    out = tmp_path / "out"
    res = CliRunner().invoke(
        main, ["sweep", str(base), "--vary", "gains.kappa=1,-1", "--out", str(out)]
    )
    assert res.exit_code == 2
    assert "gains.kappa=-1: gains.kappa: must be > 0" in res.output
    assert not out.exists()
    res = CliRunner().invoke(main, ["sweep", str(base), "--vary", "gains.kappa"])
    assert res.exit_code == 2 and "--vary" in res.output and "a:b:n" in res.output


def test_sweep_nc_never_replaces_a_file_formflight_did_not_write(tmp_path: Path) -> None:
    base = _short(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "sweep.nc").write_text("mine")
    res = CliRunner().invoke(
        main, ["sweep", str(base), "--vary", "gains.kappa=1", "--out", str(out)]
    )
    assert res.exit_code == 2 and "--force" in res.output
    assert (out / "sweep.nc").read_text() == "mine" and not (out / "points").exists()


# -- parsing and Monte Carlo ------------------------------------------------------------------
def test_value_lists_and_ranges_parse() -> None:
    assert parse_vary("gains.kappa=0.5,1,2").values == (0.5, 1, 2)
    assert parse_vary("simulation.mode=continuous,sampled").values == ("continuous", "sampled")
    np.testing.assert_allclose(parse_vary("gains.kappa=0.5:4:8").values, np.linspace(0.5, 4, 8))
    np.testing.assert_allclose(
        parse_vary("network.loss=log:0.01:1:5").values, [0.01, 0.0316227766, 0.1, 0.316227766, 1]
    )
    assert parse_vary("formation.offsets[2][0]=1,2").path == ("formation", "offsets", 2, 0)
    for bad in (
        "gains.kappa=",
        "=1",
        "gains.kappa=1:2",
        "gains.kappa=log:-1:1:3",
        "a..b=1",
        "gains.kappa=1,1",
        "gains.kappa=1:2:0",
        "gains.kappa=1,,2",
    ):
        with pytest.raises(ScenarioError, match="--vary"):
            parse_vary(bad)
    doc: dict[str, Any] = {"formation": {"offsets": [[0, 0, 0]]}}
    set_path(doc, "formation.offsets[0][1]", ("formation", "offsets", 0, 1), 7)
    assert doc["formation"]["offsets"] == [[0, 7, 0]]
    with pytest.raises(ScenarioError, match=r"has 1 items, no \[3\]"):
        set_path(doc, "formation.offsets[3]", ("formation", "offsets", 3), 1)


def test_monte_carlo_reseeds_every_seeded_draw_deterministically(
    tmp_path: Path, client: Any
) -> None:
    base = read_document(_short(tmp_path, 2.0))
    base["drones"]["dE"] = {"distribution": "uniform", "low": -0.5, "high": 0.5, "seed": 1}
    pts = points(base, [parse_vary("gains.kappa=0.5,2")], 3, seed=7)
    seeds = [p.doc["drones"]["dE"]["seed"] for p in pts]
    assert seeds[:3] == seeds[3:] and len(set(seeds[:3])) == 3  # per sample, not per point
    again = json.loads(json.dumps(base))
    reseed(again, 7, 1)
    assert again["drones"]["dE"]["seed"] == seeds[1]
    assert points(base, [parse_vary("gains.kappa=0.5,2")], 3, seed=8)[0].doc != pts[0].doc
    ds = ff.sweep(
        base, vary={"gains.kappa": [0.5, 2]}, samples=3, seed=7, client=client, progress=False
    )
    assert ds["peak_error"].dims == ("gains.kappa", "sample") and ds.attrs["seed"] == 7
    tails = ds["tail_error"].values
    assert np.isfinite(tails).all() and len(set(tails[0])) == 3
    with pytest.raises(ScenarioError, match="no seeded random draw"):
        ff.sweep(read_document(PAPER), vary={"gains.kappa": [1]}, samples=2, client=client)


def test_a_sweep_varies_the_safety_filter_and_records_what_it_did(
    tmp_path: Path, client: Any
) -> None:
    """``safety.gain`` and ``safety.braking`` varied on the filtered paper flight: each
    point's filter figures are those of the direct run (time active > 0, infeasible
    drone-ticks counted) and its separation stays above the radius."""
    base = read_document(_short(tmp_path, 3.0))
    base["simulation"].update(mode="sampled")
    for key in ("rtol", "atol", "method"):
        base["simulation"].pop(key, None)
    base["safety"] = {"radius": 2.2, "filter": "barrier", "sensing_radius": 8.0, "braking": 10.0}
    vary = [parse_vary("safety.gain=2,4"), parse_vary("safety.braking=5,10")]
    res = run_campaign(base, vary, out=tmp_path / "out", client=client, progress=False)
    ds = res.dataset
    assert (ds["status"].values == 0).all()
    assert (ds["filter_active"].values > 0).all()
    assert (ds["min_separation"].values >= 2.2).all()
    doc = copy.deepcopy(base)
    doc["safety"].update(gain=4, braking=5)
    direct = ff.simulate(parse_document(doc).scenario())
    _figures_equal(ds, {"safety.gain": 4, "safety.braking": 5}, direct)
