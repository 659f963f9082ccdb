"""A campaign survives its bad points: crashes and killed workers are recorded, never the
end of the campaign; a vehicle's parameter file travels with its points; the client
checks a grid by its values, not point by point."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from formflight.campaign import execute, parse_vary, points, run_campaign
from formflight.campaign.execute import SPOT_MAX, spot_points
from formflight.campaign.point import run_point
from formflight.cli import main
from formflight.scenario import read_document
from tests.dask_clusters import crazyflies, loopback_cluster, vehicle_file
from tests.malformed import write_doc

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "examples" / "paper.toml"


def _short(tmp: Path, duration: float = 2.0) -> dict[str, Any]:
    doc = read_document(PAPER)
    doc["simulation"]["duration"] = duration
    return doc


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    """Two workers under nannies (a killed worker is restarted), and the scheduler
    giving up on a point after its second worker death (Dask's default: the fourth)."""
    import dask
    from dask.distributed import Client

    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        cl = loopback_cluster(2)
        with Client(cl) as c:
            yield c
        cl.close()


def test_points_that_kill_their_workers_hang_or_raise_are_recorded_and_the_rest_complete(
    tmp_path: Path, cluster: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """On a real cluster with nannies: the point with kappa = 2 ends its worker's process
    every time it runs (as a crash in compiled code or the kernel's out-of-memory killer
    would), kappa = 3 never returns, kappa = 5 raises out of the task. Dask gives up on the
    first, the watchdog on the second (its worker restarted), the third is an error: each is
    recorded as crashed with its reason and every other point completes; a rerun reuses the
    records, ``retry_failed`` runs them again."""

    def faulty(doc: dict[str, Any], *args: Any) -> Any:
        kappa = doc["gains"]["kappa"]
        if kappa == 2:
            os._exit(17)
        if kappa == 3:
            time.sleep(3600)
        if kappa == 5:
            raise RuntimeError("a bug in a point")
        return run_point(doc, *args)

    monkeypatch.setattr(execute, "run_point", faulty)
    base, out = _short(tmp_path), tmp_path / "out"
    vary = [parse_vary("gains.kappa=0.5,2,3,4,5")]
    started = time.monotonic()
    res = run_campaign(base, vary, out=out, client=cluster, progress=False, point_timeout=6.0)
    assert time.monotonic() - started < 120
    status = [r["status"] for r in res.records]
    assert status == ["ok", "crashed", "crashed", "ok", "crashed"], res.records
    reasons = [r["reason"] for r in res.records]
    assert "KilledWorker" in reasons[1] and "died 2 times" in reasons[1]
    assert reasons[2].startswith("timed out: still running after") and "restarted" in reasons[2]
    assert reasons[4] == "RuntimeError: a bug in a point"
    assert np.isnan(res.dataset["peak_error"].values[1])
    assert list(res.dataset["status"].values) == [0, 2, 2, 0, 2]
    assert len(list((out / "points").glob("*.json"))) == 5
    again = run_campaign(base, vary, out=out, client=cluster, progress=False, force=True)
    assert (again.computed, again.reused) == (0, 5)
    assert [r["status"] for r in again.records] == status
    monkeypatch.setattr(execute, "run_point", run_point)
    retried = run_campaign(
        base, vary, out=out, client=cluster, progress=False, force=True, retry_failed=True
    )
    assert (retried.computed, retried.reused) == (3, 2)
    assert [r["status"] for r in retried.records] == ["ok"] * 5


def test_any_error_in_a_point_is_recorded_as_crashed_and_the_cli_exits_1(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An exception that is neither numerical nor a refused value (here the engine's
    ``MemoryError``) is the point's record, not the campaign's end; ``formflight sweep``
    writes every file, names the point and exits 1."""
    from formflight.campaign import point as point_module

    real = point_module.simulate

    def out_of_memory(scenario: Any) -> Any:
        if np.all(np.asarray(scenario.gains.kappa) == 2):
            raise MemoryError("cannot allocate 8 GiB")
        return real(scenario)

    record, run = run_point(_short(tmp_path), None, "p", False)
    assert record["status"] == "ok" and run is None
    monkeypatch.setattr(point_module, "simulate", out_of_memory)
    doc = _short(tmp_path)
    doc["gains"]["kappa"] = 2
    record, _ = run_point(doc, None, "p", False)
    assert (
        record["status"] == "crashed" and record["reason"] == "MemoryError: cannot allocate 8 GiB"
    )
    assert np.isfinite(record["margin"])  # formflight check's figures were computed first
    assert np.isnan(record["peak_error"])
    # the whole command, on its own cluster (in-process: the patch holds in its workers)
    path = write_doc(tmp_path, "short.toml", _short(tmp_path))
    out = tmp_path / "cli"
    monkeypatch.setattr(
        execute,
        "local_cluster",
        lambda workers, dashboard=None: loopback_cluster(1, processes=False),
    )
    monkeypatch.setenv("FORMFLIGHT_THREADS", "1")  # what the in-process worker sets
    res = CliRunner().invoke(
        main,
        ["sweep", str(path), "--vary", "gains.kappa=1,2", "--out", str(out), "--no-progress"],
    )
    assert res.exit_code == 1, res.output
    assert "crashed: gains.kappa=2: MemoryError: cannot allocate 8 GiB" in res.output
    assert "1 of 2 points crashed" in res.output and "--retry-failed" in res.output
    assert (out / "sweep.nc").exists()


def test_a_combination_the_spot_check_let_through_is_a_failed_point(tmp_path: Path) -> None:
    """The client builds every value of every key once (here 2 of the 4 points); a
    combination refused only together is the point's failure, with the message."""
    base = _short(tmp_path)
    base["simulation"]["mode"] = "sampled"
    base["safety"] = {"radius": 0.5}
    vary = [
        parse_vary("simulation.mode=sampled,continuous"),
        parse_vary("safety.filter=barrier,none"),
    ]
    pts = points(base, vary, 1, 0)
    spot = spot_points(pts, vary)
    assert [p.index for p in spot] == [(0, 0), (1, 1)]
    record, _ = run_point(pts[2].doc, None, "p", False)  # continuous with the filter
    assert record["status"] == "failed" and "ScenarioError" in record["reason"]
    assert "sampled" in record["reason"]


def test_the_spot_check_covers_every_value_of_every_key_in_few_builds() -> None:
    base = read_document(PAPER)
    vary = [parse_vary("gains.kappa=0.5:4:30"), parse_vary("gains.mu_zeta=1:10:7")]
    pts = points(base, vary, 3, 0)
    spot = spot_points(pts, vary)
    assert len(spot) == 30 and all(p.sample == 0 for p in spot)
    for k, v in enumerate(vary):
        assert {p.index[k] for p in spot} == set(range(len(v.values)))
    many = [parse_vary("gains.kappa=0.5:4:200")]
    assert len(spot_points(points(base, many, 1, 0), many)) == SPOT_MAX


def test_a_vehicle_file_travels_with_its_points_and_is_in_their_hash(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The client reads the parameter file (relative to the scenario file) once; the
    workers fly from the shipped bytes even where the file is not (here: removed, and the
    worker in another folder); a changed file is a new point, not a stale record."""
    vehicle_file(tmp_path, 0.03)
    doc = crazyflies(tmp_path)
    source = str(write_doc(tmp_path, "cf.toml", doc))
    vary = [parse_vary("gains.kappa=1,2")]
    pts = points(doc, vary, 1, 0, source)
    assert all(set(p.files) == {"quad.toml"} for p in pts)
    first = pts[0].digest
    (tmp_path / "quad.toml").unlink()
    elsewhere = tmp_path / "worker"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    record, _ = run_point(pts[0].doc, source, "cf", False, pts[0].files)
    assert record["status"] == "ok", record["reason"]
    record, _ = run_point(pts[0].doc, source, "cf", False, {})
    assert record["status"] == "failed" and "plant.vehicle" in record["reason"]
    vehicle_file(tmp_path, 0.031)
    changed = points(doc, vary, 1, 0, source)
    assert changed[0].digest != first and changed[0].doc == pts[0].doc
