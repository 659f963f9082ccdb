"""``formflight report``: one offline HTML page per result file, of every kind.

The page must need no network (plotly.js inlined, no script from a URL) and must show
plots in a real browser: headless Chromium takes a screenshot and the drones' colours
must be on it. Without Chromium that test is skipped, unless
``FORMFLIGHT_REQUIRE_BROWSER=1`` (CI) makes it fail.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image
from result_files import result_file

from formflight.cli import main
from formflight.results.animate import PALETTE
from formflight.results.interactive import MAX_FRAMES, paths_figure
from formflight.results.output import load_dataset


def report(*args: object):
    return CliRunner().invoke(main, ["report", *map(str, args)])


@pytest.fixture(scope="module")
def pages(tmp_path_factory) -> dict[str, tuple[object, str]]:
    """kind -> (result file, the report's HTML) for each kind of result."""
    out = {}
    for kind in ("continuous", "network", "saturated", "swarm"):
        nc = result_file(kind, tmp_path_factory)
        target = tmp_path_factory.mktemp(f"report-{kind}") / f"{kind}.html"
        res = report(nc, "--out", target)
        assert res.exit_code == 0, res.output
        assert f"wrote {target}" in res.output
        out[kind] = (nc, target.read_text(encoding="utf-8"))
    return out


@pytest.mark.parametrize("kind", ["continuous", "network", "saturated", "swarm"])
def test_the_page_is_self_contained(pages, kind):
    _, page = pages[kind]
    scripts = re.findall(r"<script[^>]*>", page)
    assert scripts and not [s for s in scripts if "src=" in s]  # every script inline
    assert not re.search(r"""<(?:link|img|iframe)[^>]+(?:href|src)=["']?https?:""", page)
    # plotly.js inlined once (its banner); outside the library's own text no URL at all
    parts = re.split(r"(<script[^>]*>.*?</script>)", page, flags=re.S)
    library = [p for p in parts if "plotly.js v" in p]
    assert len(library) == 1 and len(library[0]) > 1e6
    rest = "".join(p for p in parts if "plotly.js v" not in p)
    assert "http" not in rest
    assert 1e6 < len(page) < 12e6


def test_the_header_and_sections_follow_the_file(pages):
    nc, page = pages["network"]
    ds = load_dataset(nc)
    assert ds.attrs["scenario_name"] in page
    edges = json.loads(ds.attrs["scenario"])["graph"]["edges"]
    assert f"{len(edges)} edges" in page and "0→1" in page
    assert "delivered" in page and "messages per link" in page  # the link statistics
    sections = {k: set(re.findall(r"<h2>([^<]+)</h2>", html)) for k, (_, html) in pages.items()}
    assert "Links" in sections["network"]
    assert "Saturation" in sections["saturated"] and "actuator saturation" in pages["saturated"][1]
    assert "Skipped ticks" in sections["swarm"]
    assert not sections["continuous"] & {"Links", "Saturation", "Skipped ticks"}
    assert "swarm over udp" in pages["swarm"][1].lower()  # one machine: UDP by default
    for found in sections.values():
        assert {"Paths", "Tracking errors", "Observer convergence", "Separation"} <= found


def test_slider_frames_are_bounded_and_follow_the_drones(pages):
    nc, _ = pages["continuous"]
    ds = load_dataset(nc)
    assert ds.sizes["time"] > MAX_FRAMES
    fig = paths_figure(ds)
    assert len(fig.frames) == MAX_FRAMES
    steps = fig.layout.sliders[0].steps
    assert len(steps) == MAX_FRAMES and steps[0].label == "0.00" and steps[-1].label == "4.00"
    last = fig.frames[-1].data
    markers = next(tr for tr in last if len(tr.x) == ds.sizes["drone"])  # the drones at t
    np.testing.assert_allclose(
        np.c_[markers.x, markers.y, markers.z], ds["p"].values[-1], rtol=1e-6, atol=1e-5
    )


def test_a_switching_graph_in_the_header_and_the_slider(tmp_path_factory):
    from result_files import CHAIN

    from formflight.results.report_page import report_html

    ds = load_dataset(result_file("switching", tmp_path_factory))
    assert "1 switch, at 1 s" in report_html(ds)
    fig = paths_figure(ds)
    edges = {f.name: f.data[0] for f in fig.frames}  # the first moving trace: the graph
    segments = {
        name: int(np.isnan(np.asarray(tr.x, dtype=float)).sum()) for name, tr in edges.items()
    }
    assert segments["0.50"] == 6 and segments["2.00"] == len(CHAIN)


def test_bad_input_and_the_overwrite_rule(pages, tmp_path):
    nc, _ = pages["continuous"]
    assert report(tmp_path / "none.nc").exit_code == 2
    bad = report(nc, "--out", tmp_path / "r.pdf")
    assert bad.exit_code == 2 and "--out" in bad.output and ".html" in bad.output
    mine = tmp_path / "mine.html"
    mine.write_text("my notes")
    refused = report(nc, "--out", mine)
    assert refused.exit_code == 2 and "--force" in refused.output
    assert mine.read_text() == "my notes"
    assert report(nc, "--out", mine, "--force").exit_code == 0
    assert mine.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def test_a_headless_browser_draws_the_plots(pages, tmp_path):
    browser = _chromium()
    if browser is None:
        if os.environ.get("FORMFLIGHT_REQUIRE_BROWSER") == "1":
            pytest.fail("FORMFLIGHT_REQUIRE_BROWSER=1 but no chromium on PATH")
        pytest.skip("no chromium on PATH (set FORMFLIGHT_REQUIRE_BROWSER=1 to require it)")
    _, page = pages["network"]
    html = tmp_path / "report.html"
    html.write_text(page, encoding="utf-8")
    shot = tmp_path / "shot.png"
    cmd = [
        browser,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--no-first-run",
        "--disable-extensions",
        f"--user-data-dir={tmp_path / 'profile'}",
        f"--screenshot={shot}",
        "--window-size=1200,1800",
        "--virtual-time-budget=15000",
        html.as_uri(),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert shot.exists(), done.stderr[-2000:]
    img = np.asarray(Image.open(shot).convert("RGB"), dtype=np.int16)
    assert img.shape[:2] == (1800, 1200)
    plots = img[450:]  # below the header: the 3-D view and the error curves
    background = (np.abs(plots - 255).sum(axis=-1) > 30).mean()
    assert background > 0.05  # plot areas, axes, traces
    colours = np.unique(plots.reshape(-1, 3), axis=0)
    assert len(colours) > 200
    # every drone's colour is drawn (3-D markers and trails, error curves): plotly ran
    for hex_colour in PALETTE[:5]:
        rgb = np.array([int(hex_colour[i : i + 2], 16) for i in (1, 3, 5)])
        near = (np.abs(plots - rgb).sum(axis=-1) < 45).sum()
        assert near > 30, (hex_colour, near)
