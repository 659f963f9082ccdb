"""Linked keys, list values, check's figures per point, the robustness example's maths,
and the opt-in dashboard of :mod:`formflight.campaign`."""

from __future__ import annotations

import json
import socket
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import formflight as ff
from formflight.campaign import (
    as_vary,
    assemble,
    check_figures,
    drawable,
    parse_vary,
    plot_sweep,
    points,
    run_campaign,
)
from formflight.errors import ScenarioError
from formflight.scenario import parse_document, read_document
from formflight.scenario.checks import check

ROOT = Path(__file__).resolve().parents[1]
ROBUST = ROOT / "examples" / "robustness.toml"
PAPER = ROOT / "examples" / "paper.toml"


@pytest.fixture(scope="module")
def client() -> Iterator[Any]:
    from formflight.campaign.execute import local_cluster

    cluster = local_cluster(1)
    from dask.distributed import Client

    with Client(cluster) as c:
        yield c
    cluster.close()


# -- syntax ------------------------------------------------------------------------------------
def test_linked_keys_parse_into_one_dimension() -> None:
    v = parse_vary("drones.dE.std=log:0.5:2:3 & drones.dGamma.std=0.25,0.5,1")
    assert v.key == "drones.dE.std" and v.keys == ("drones.dE.std", "drones.dGamma.std")
    np.testing.assert_allclose(v.values, [0.5, 1.0, 2.0])
    assert v.linked[0].values == (0.25, 0.5, 1)
    assert v.linked[0].path == ("drones", "dGamma", "std")
    for bad, why in (
        ("a.b=1,2 & c.d=1", "as many values"),
        ("a.b=1,2 & a.b=3,4", "linked to itself"),
        ("a.b=1,2 &", "no KEY="),
    ):
        with pytest.raises(ScenarioError, match=why):
            parse_vary(bad)
    api = as_vary(("a.b", "c.d"), ([1, 2], [3, 4]))
    assert api.keys == ("a.b", "c.d") and api.linked[0].values == (3, 4)
    with pytest.raises(ScenarioError, match="tuple of 2 value lists"):
        as_vary(("a.b", "c.d"), [1, 2])


def test_json_values_may_be_lists_and_tables() -> None:
    v = parse_vary("drones.u_max=[[5,5,5,8,8],[10,10,10,20,20]]")
    assert v.values == ([5, 5, 5, 8, 8], [10, 10, 10, 20, 20])
    assert v.coordinate() == ("[5,5,5,8,8]", "[10,10,10,20,20]")
    t = parse_vary('plant.wind=[{"kind":"constant","velocity":[1,0,0]},{"kind":"none & x"}]')
    assert t.values[1] == {"kind": "none & x"} and not t.linked  # '&' inside a text stays
    linked = parse_vary("a.b=[[1,2],[3,4]] & c.d=1,2")
    assert linked.values == ([1, 2], [3, 4]) and linked.linked[0].values == (1, 2)
    for bad, why in (
        ("a.b=[1,", "does not parse"),
        ("a.b=[]", "no values"),
        ("a.b=[[1],[1]]", "repeated"),
        ("a.b=[null]", "not a number"),
        ("a.b=[1e999]", "not finite"),
    ):
        with pytest.raises(ScenarioError, match=why):
            parse_vary(bad)


def test_points_set_linked_keys_together_and_the_dataset_has_them_as_coordinates() -> None:
    base = read_document(ROBUST)
    v = parse_vary("drones.dE.std=0.5,1 & drones.dGamma.std=0.2,0.4")
    w = parse_vary("drones.u_max=[[10,10,10,10,10],[20,20,20,20,40]]")
    pts = points(base, [v, w], 1, 0)
    assert len(pts) == 4
    p = pts[3]
    assert p.doc["drones"]["dE"]["std"] == 1 and p.doc["drones"]["dGamma"]["std"] == 0.4
    assert p.doc["drones"]["u_max"] == [20, 20, 20, 20, 40]
    assert p.label([v, w]) == (
        "drones.dE.std=1 (drones.dGamma.std=0.4), drones.u_max=[20,20,20,20,40]"
    )
    assert base["drones"]["dE"]["std"] == 1.0  # the base document is left alone
    records = {
        q.digest: {"peak_error": float(i), "status": "ok", "reason": ""} for i, q in enumerate(pts)
    }
    for r in records.values():
        r.update({k: np.nan for k in ff.campaign.FIGURES if k not in r})
    ds = assemble(pts, records, [v, w], 1, {})
    assert ds["peak_error"].dims == ("drones.dE.std", "drones.u_max")
    assert ds["drones.dGamma.std"].dims == ("drones.dE.std",)
    assert list(ds["drones.dGamma.std"].values) == [0.2, 0.4]
    assert ds["drones.u_max"].values[1] == "[20,20,20,20,40]"
    assert (
        float(ds["peak_error"].sel({"drones.dE.std": 1, "drones.u_max": ds["drones.u_max"][1]}))
        == 3
    )


# -- check's figures and the robustness example ------------------------------------------------
def test_check_figures_are_the_smallest_margin_and_the_status() -> None:
    spec = parse_document(read_document(ROOT / "examples" / "random-uncertainty.toml"))
    report = check(spec)
    got = check_figures(spec)
    assert got["margin"] == min(r.margin for r in report.drones if r.margin is not None)
    assert got["check_status"] == report.status == 0
    paper = check_figures(parse_document(read_document(PAPER)))
    assert paper == {"margin": 1e3, "check_status": 0.0}  # capped: dE_i = i I is far inside
    doc = read_document(PAPER)
    doc["drones"]["dE"] = doc["drones"]["dGamma"] = 0.0
    assert check_figures(parse_document(doc))["margin"] == np.inf  # nothing uncertain


def test_margins_scale_inversely_with_the_size_of_a_drawn_uncertainty() -> None:
    """Common random numbers: a sample's matrices at std s are s times those at std 1, so
    its margin times s is the same at every s (the size at which its loop stops being
    Hurwitz); check's status flips exactly there."""
    base = read_document(ROBUST)
    v = parse_vary("drones.dE.std=0.3,0.6,1.2,2.4 & drones.dGamma.std=0.15,0.3,0.6,1.2")
    pts = points(base, [v], 3, seed=5)
    std = np.array([0.3, 0.6, 1.2, 2.4])
    for j in range(3):
        own = [p for p in pts if p.sample == j]
        figs = [check_figures(parse_document(p.doc)) for p in own]
        boundary = std * np.array([f["margin"] for f in figs])
        np.testing.assert_allclose(boundary, boundary[0], rtol=2e-4)  # bisection: 1e-4
        for s, f in zip(std, figs):
            if abs(s / boundary[0] - 1) > 1e-3:
                assert (f["check_status"] == 0) == (s < boundary[0])


def test_flights_converge_inside_the_margin_and_fail_outside(client: Any) -> None:
    """One draw at 0.6 and 1.6 times its boundary std: converged, then not."""
    base = read_document(ROBUST)
    doc = json.loads(json.dumps(base))
    boundary = check_figures(parse_document(doc))["margin"] * 1.0  # std = 1 in the file
    vary = {("drones.dE.std", "drones.dGamma.std"): (
        [0.6 * boundary, 1.6 * boundary], [0.3 * boundary, 0.8 * boundary]
    )}  # fmt: skip
    ds = ff.sweep(base, vary=vary, client=client, progress=False)
    inside, outside = ds.isel({"drones.dE.std": 0}), ds.isel({"drones.dE.std": 1})
    assert int(inside["status"]) == 0 and float(inside["tail_error"]) < 0.1
    assert int(inside["check_status"]) == 0 and float(inside["margin"]) > 1
    assert int(outside["check_status"]) == 1 and float(outside["margin"]) < 1
    assert int(outside["status"]) == 1 or float(outside["tail_error"]) > 1.0


# -- figures over degenerate keys ---------------------------------------------------------------
def _ds(shape: dict[str, list[Any]], samples: int) -> Any:
    import xarray as xr

    rng = np.random.default_rng(3)
    dims = [*shape, "sample"]
    size = (*[len(v) for v in shape.values()], samples)
    figs = {k: rng.uniform(0.01, 2.0, size) for k in ff.campaign.FIGURES}
    figs["check_status"] = rng.integers(0, 2, size).astype(float)
    return xr.Dataset(
        {
            **{k: (dims, x, {"units": ff.campaign.FIGURES[k][0]}) for k, x in figs.items()},
            "status": (dims, np.zeros(size, np.int8)),
            "reason": (dims, np.full(size, "")),
        },
        coords={**{k: (k, np.asarray(v)) for k, v in shape.items()}, "sample": np.arange(samples)},
    )


def test_a_key_with_one_value_is_fixed_not_an_axis() -> None:
    ds = _ds({"gains.kappa": [0.5, 1.0, 2.0], "simulation.duration": [20.0]}, 5)
    assert drawable(ds)
    fig = plot_sweep(ds)
    assert "simulation.duration = 20" in fig.get_suptitle()
    assert all(ax.get_xlabel() == "gains.kappa" for ax in fig.axes if ax.get_xlabel())
    success = fig.axes[-1]
    assert "check: conditions hold" in success.get_legend_handles_labels()[1]


def test_a_single_point_with_samples_draws_distributions() -> None:
    ds = _ds({"gains.kappa": [0.5]}, 30)
    fig = plot_sweep(ds)
    hist = fig.axes[0]
    assert sum(p.get_height() for p in hist.patches) == 30  # every sample in a bar
    assert [t.get_text() for t in fig.axes[-1].get_xticklabels()] == [
        "flown: converged",
        "check: conditions hold",
    ]
    single = _ds({"gains.kappa": [0.5]}, 1).isel(sample=0, drop=True)
    assert not drawable(single)
    with pytest.raises(ValueError, match="single point"):
        plot_sweep(single)


# -- the dashboard ------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_dashboard_is_served_on_loopback_only_when_asked(tmp_path: Path) -> None:
    doc = read_document(PAPER)
    doc["simulation"]["duration"] = 1.0
    port = _free_port()
    seen: dict[str, Any] = {}

    def on_start(c: Any) -> None:
        seen["link"] = c.dashboard_link
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/status", timeout=30) as page:
            seen["status"], seen["body"] = page.status, page.read().decode()

    run_campaign(
        doc, [parse_vary("gains.kappa=0.5")], workers=1, progress=False,
        dashboard=str(port), on_start=on_start,
    )  # fmt: skip
    assert seen["link"].startswith(f"http://127.0.0.1:{port}/")
    assert seen["status"] == 200 and "Dask" in seen["body"]
    for bad, why in (("99999", "is not"), ("host:", "is not"), ("x", "is not")):
        with pytest.raises(ScenarioError, match=why):
            run_campaign(doc, [parse_vary("gains.kappa=0.5")], dashboard=bad)
    with pytest.raises(ScenarioError, match="existing cluster"):
        run_campaign(
            doc, [parse_vary("gains.kappa=0.5")], scheduler="tcp://127.0.0.1:1", dashboard="0"
        )
