"""Campaigns: parameter sweeps and Monte Carlo over a scenario, on this machine or a Dask
cluster, with the results as one labelled dataset (``formflight sweep``)."""

from __future__ import annotations

from .execute import FIGURE_FILES, SWEEP_FILE, Outcome, assemble, run_campaign, sweep, validate
from .figures import drawable, plot_sweep, wilson_interval
from .grid import Point, digest, points, reseed, seeded_tables
from .point import (
    CHECK_FIGURES,
    FIGURES,
    STATUS_NAMES,
    WarmUp,
    check_figures,
    figures_of,
    run_point,
)
from .store import POINTS, PointStore
from .vary import Vary, as_vary, parse_key, parse_vary, set_path, with_values

__all__ = [
    "CHECK_FIGURES",
    "FIGURES",
    "FIGURE_FILES",
    "POINTS",
    "STATUS_NAMES",
    "SWEEP_FILE",
    "Outcome",
    "Point",
    "PointStore",
    "Vary",
    "WarmUp",
    "as_vary",
    "assemble",
    "check_figures",
    "digest",
    "drawable",
    "figures_of",
    "parse_key",
    "parse_vary",
    "plot_sweep",
    "points",
    "reseed",
    "run_campaign",
    "run_point",
    "seeded_tables",
    "set_path",
    "sweep",
    "validate",
    "wilson_interval",
    "with_values",
]
