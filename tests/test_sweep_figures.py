"""The figures of a campaign (:mod:`formflight.campaign.figures`) and ``sweep.png``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xarray as xr
from click.testing import CliRunner

from formflight.campaign import FIGURES, plot_sweep, wilson_interval
from formflight.cli import main

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "examples" / "paper.toml"


def _closed_form(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    p = k / n
    c = (2 * n * p + z * z) / (2 * (n + z * z))
    h = z * math.sqrt(z * z + 4 * n * p * (1 - p)) / (2 * (n + z * z))
    return c - h, c + h


@pytest.mark.parametrize(
    ("k", "n", "want"),
    [(0, 10, (0.0, 0.2775)), (5, 10, (0.2366, 0.7634)), (10, 10, (0.7225, 1.0))],
)
def test_wilson_known_values(k: int, n: int, want: tuple[float, float]) -> None:
    lo, hi = wilson_interval(k, n)
    assert (lo, hi) == pytest.approx(want, abs=1e-4)
    assert (lo, hi) == pytest.approx(_closed_form(k, n), abs=1e-12)


def test_wilson_properties() -> None:
    for n in (1, 2, 7, 20, 100):
        for k in range(n + 1):
            for z in (1.0, 1.96, 2.58):
                lo, hi = wilson_interval(k, n, z)
                assert 0.0 <= lo <= k / n <= hi <= 1.0
    assert wilson_interval(5, 100, 2.58)[1] > wilson_interval(5, 100)[1]  # wider for larger z
    with pytest.raises(ValueError):
        wilson_interval(0, 0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def _dataset(keys: list[tuple[str, list[Any]]], samples: int = 0, seed: int = 0) -> xr.Dataset:
    """A dataset in sweep.nc's layout: random figures, the messages' and the filter's all
    nan, the second point (or its first sample) failed."""
    rng = np.random.default_rng(seed)
    dims = [k for k, _ in keys] + (["sample"] if samples else [])
    shape = tuple(len(v) for _, v in keys) + ((samples,) if samples else ())
    data = {k: rng.uniform(0.01, 2.0, shape) for k in FIGURES}
    data["messages_per_s"][...] = np.nan
    data["delivered_per_s"][...] = np.nan
    data["filter_active"][...] = np.nan  # (no safety filter)
    data["filter_infeasible"][...] = np.nan
    status = np.zeros(shape, np.int8)
    status.flat[1] = 1
    for v in data.values():
        v.flat[1] = np.nan
    coords: dict[str, Any] = {k: (k, np.asarray(v)) for k, v in keys}
    if samples:
        coords["sample"] = ("sample", np.arange(samples))
    return xr.Dataset(
        {
            **{k: (dims, data[k], {"units": FIGURES[k][0]}) for k in FIGURES},
            "status": (dims, status),
            "reason": (dims, np.full(shape, "")),
        },
        coords=coords,
    )


# messages_per_s, delivered_per_s and the filter's are nan everywhere: 6 of the 10 plotted
PANELS = 6  # peak, tail, settling, separation, saturation, margin (messages: nan)


def _titles(fig: Any) -> str:
    return " ".join(ax.get_title() for ax in fig.axes)


def test_one_key() -> None:
    fig = plot_sweep(_dataset([("gains.kappa", [0.01, 0.1, 1.0, 10.0])]))
    assert len(fig.axes) == PANELS
    assert "messages" not in _titles(fig)  # the nan-only variable is skipped
    ax = fig.axes[0]
    assert ax.get_xlabel() == "gains.kappa" and ax.get_xscale() == "log"  # spans 1000
    assert ax.get_yscale() == "log" and "(m)" in ax.get_ylabel()


def test_log_axes_for_wide_spans_and_log_ranges() -> None:
    from formflight.campaign.figures import _axis

    assert _axis(np.array([0.5, 1.0, 2.0]))[1]  # log:0.5:2:3
    assert not _axis(np.array([0.5, 1.0, 1.5]))[1]  # evenly spaced, a span of 3
    assert _axis(np.array([1.0, 30.0]))[1]  # a span over 20
    assert not _axis(np.array([-1.0, 1.0, 3.0]))[1]
    assert not _axis(np.array([2.0, 2.0 * 1.0000001, 2.0 * 1.0000002]))[1]


def test_one_key_monte_carlo() -> None:
    ds = _dataset([("gains.kappa", [0.5, 1.0, 1.5])], samples=12)
    ds["tail_error"][...] = 0.05  # every ok sample succeeds
    fig = plot_sweep(ds)
    assert len(fig.axes) == PANELS - 1 + 1  # the constant tail error: no panel; success
    assert "tail tracking error |e| 0.05 m" in fig.get_suptitle()
    success = fig.axes[-1]
    assert "Wilson" in success.get_title() and success.get_xscale() == "linear"
    assert "success probability" in success.get_ylabel()
    assert "10-90 %" in fig.axes[0].get_legend_handles_labels()[1]


def test_two_keys_heat_maps() -> None:
    ds = _dataset([("gains.kappa", [0.5, 1.0, 2.0]), ("gains.mu_zeta", [5.0, 10.0])])
    fig = plot_sweep(ds)
    assert len(fig.axes) == 2 * PANELS  # each heat map has its colour bar
    ax = fig.axes[0]
    assert ax.get_xlabel() == "gains.kappa" and ax.get_ylabel() == "gains.mu_zeta"
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0.5", "1", "2"]
    assert "failed" in ax.get_title()


def test_two_keys_monte_carlo() -> None:
    ds = _dataset([("gains.kappa", [0.5, 1.0, 2.0]), ("simulation.riccati", ["a", "b"])], 4)
    fig = plot_sweep(ds, tol=1.0)
    assert len(fig.axes) == 2 * (PANELS + 1)
    assert "success probability" in _titles(fig)


def test_three_keys_lines_and_the_rest_left_out() -> None:
    ds = _dataset([("a", [1.0, 2.0]), ("b", [1.0, 2.0, 3.0]), ("c", [1.0, 2.0, 3.0])], 3)
    fig = plot_sweep(ds)
    assert len(fig.axes) == PANELS + 1
    assert "first 8 of 9 combinations" in fig.axes[0].get_title()
    assert len(fig.axes[0].get_lines()) >= 8


def test_only_what_varies_is_drawn() -> None:
    """A figure constant over the grid (no time at a limit, messages sent at a fixed rate,
    whatever the loss) gets no heat map and no colour bar, only its value under the title;
    the messages panel says that it counts those sent."""
    ds = _dataset([("network.loss", [0.0, 0.25, 0.5]), ("network.delay", [0.0, 0.1])])
    ds["saturation"][...] = 0.0
    ds["messages_per_s"][...] = 100.0
    ds["delivered_per_s"][...] = (100.0 * (1 - ds["network.loss"])).broadcast_like(ds["status"])
    fig = plot_sweep(ds)
    titles = _titles(fig)
    assert "time at a limit" not in titles and "messages sent" not in titles
    assert "messages delivered per drone" in titles  # what falls with the loss
    assert len(fig.axes) == 2 * PANELS  # saturation out, messages delivered in
    note = fig.get_suptitle().split("\n")[-1]
    assert (
        note == "the same at every point: time at a limit 0 share, messages sent per drone 100 1/s"
    )
    ds["messages_per_s"][0, 0] = 50.0  # now it varies: a panel, named for what it counts
    assert "messages sent per drone" in _titles(plot_sweep(ds))


def test_nothing_to_draw() -> None:
    ds = _dataset([("gains.kappa", [0.5, 1.0])])
    for k in FIGURES:
        ds[k][...] = np.nan
    with pytest.raises(ValueError, match="every point failed"):
        plot_sweep(ds)


def test_cli_writes_the_figure(tmp_path: Path) -> None:
    out = tmp_path / "out"
    vary = ["--vary", "gains.kappa=0.5,2", "--vary", "simulation.duration=2"]
    args = ["sweep", str(PAPER), *vary, "--out", str(out), "--workers", "1", "--no-progress"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    for name in ("sweep.nc", "sweep.png", "sweep.pdf"):
        assert f"wrote {out / name}" in res.output
    png = (out / "sweep.png").read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n")
    from matplotlib.image import imread

    pixels = imread(str(out / "sweep.png"))
    assert pixels.shape[0] > 100 and np.ptp(pixels[..., :3]) > 0.5  # not blank
    assert (out / "sweep.pdf").read_bytes().startswith(b"%PDF")
    # a rerun keeps the earlier results; with --force it reuses every point and replaces them
    kept = CliRunner().invoke(main, args)
    assert kept.exit_code == 2 and "results of an earlier run" in kept.output
    again = CliRunner().invoke(main, [*args, "--force"])
    assert again.exit_code == 0 and "0 computed, 2 reused" in again.output
