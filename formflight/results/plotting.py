"""Figures from result datasets: tracking errors (paper Fig. 5) and 3-D paths (paper Fig. 6)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import scipy.sparse.csgraph
import scipy.spatial.distance
import xarray as xr
from matplotlib.figure import Figure

from .separation import Closest

AXES = ("x", "y", "z")
#: Figures of larger swarms draw this many drones, evenly spread over the numbering.
MAX_DRAWN = 60


def _drawn(n: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, MAX_DRAWN)).round().astype(int))


def _title(ds: xr.Dataset) -> str:
    n = ds.sizes["drone"]
    shown = "" if n <= MAX_DRAWN else f" ({MAX_DRAWN} of {n} drones drawn)"
    return str(ds.attrs.get("scenario_name", "")) + shown


def plot_errors(datasets: Sequence[xr.Dataset], max_legend: int = 12) -> Figure:
    """Tracking-error components of every drone against time; one column per dataset."""
    ncol = len(datasets)
    fig, axes = plt.subplots(3, ncol, figsize=(4.2 * ncol + 0.6, 7.5), sharex="col", squeeze=False)
    for c, ds in enumerate(datasets):
        t = ds["time"].values
        keep = _drawn(ds.sizes["drone"])
        e = ds["e"].isel(drone=keep).values
        n = e.shape[1]
        colors = plt.cm.viridis(np.linspace(0, 0.92, n))
        for a in range(3):
            ax = axes[a, c]
            for i in range(n):
                label = f"drone {int(ds['drone'].values[keep[i]])}" if n <= max_legend else None
                ax.plot(t, e[:, i, a], color=colors[i], lw=1.0, label=label)
            ax.axhline(0.0, color="0.6", lw=0.6)
            ax.grid(alpha=0.3)
            if c == 0:
                ax.set_ylabel(f"$e_{{i,{AXES[a]}}}$ (m)")
        axes[0, c].set_title(_title(ds), fontsize=10)
        axes[2, c].set_xlabel("time (s)")
    if datasets and datasets[0].sizes["drone"] <= max_legend:
        axes[0, -1].legend(loc="upper right", fontsize=7, ncol=1)
    fig.suptitle("Tracking errors $e_i = p_i - p_0 - p_{fi}$")
    fig.tight_layout()
    return fig


def formation_links(offsets: np.ndarray) -> list[tuple[int, int]]:
    """Edges of the Euclidean minimum spanning tree of the formation offsets (N, 3).

    Drawn between drones at a few instants it shows the formation's shape (a V for the
    paper's wedge).
    """
    if offsets.shape[0] < 2:
        return []
    d = scipy.spatial.distance.squareform(scipy.spatial.distance.pdist(offsets))
    mst = scipy.sparse.csgraph.minimum_spanning_tree(d + 1e-12 * (d == 0) * (1 - np.eye(len(d))))
    i, j = mst.nonzero()
    return [(int(a), int(b)) for a, b in zip(i, j)]


def plot_paths(datasets: Sequence[xr.Dataset], snapshots: int = 5) -> Figure:
    """3-D paths of the drones and the leader; the formation drawn at ``snapshots`` instants."""
    ncol = len(datasets)
    fig = plt.figure(figsize=(5.2 * ncol, 5.4))
    for c, ds in enumerate(datasets):
        ax = fig.add_subplot(1, ncol, c + 1, projection="3d")
        keep = _drawn(ds.sizes["drone"])
        p = ds["p"].isel(drone=keep).values
        p0 = ds["p0"].values
        n = p.shape[1]
        colors = plt.cm.viridis(np.linspace(0, 0.92, n))
        ax.plot(p0[:, 0], p0[:, 1], p0[:, 2], "k--", lw=1.2, label="leader $p_0$")
        for i in range(n):
            ax.plot(p[:, i, 0], p[:, i, 1], p[:, i, 2], color=colors[i], lw=0.8)
        offsets = np.array(json.loads(ds.attrs["scenario"])["formation"])[keep]
        links = formation_links(offsets)
        for k in np.linspace(0, p.shape[0] - 1, snapshots).astype(int):
            ax.scatter(p[k, :, 0], p[k, :, 1], p[k, :, 2], color=colors, s=12, depthshade=False)
            for a, b in links:
                ax.plot(*(p[k, [a, b], :].T), color="tab:red", lw=0.9, alpha=0.8)
        _mark_closest(ax, ds)
        span = np.ptp(np.concatenate([p.reshape(-1, 3), p0]), axis=0)
        ax.set_box_aspect(tuple(np.clip(span / span.max(), 0.25, 1.0)))
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.set_title(_title(ds), fontsize=10)
        if c == 0:
            ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(
        "Swarm paths; formation drawn at evenly spaced instants\n"
        "closest approach of two drones in magenta"
    )
    fig.tight_layout()
    return fig


def _mark_closest(ax: Any, ds: xr.Dataset) -> None:
    """The closest approach of ``ds``: its two drones' positions joined, labelled with the
    distance, the pair and the time (drawn whether or not the figure draws those drones)."""
    c = Closest.from_dataset(ds)
    if np.isnan(c.distance):
        return
    k = int(np.abs(ds["time"].values - c.time).argmin())
    drones = list(ds["drone"].values)
    q = ds["p"].isel(time=k, drone=[drones.index(c.pair[0]), drones.index(c.pair[1])]).values
    ax.plot(*q.T, color="magenta", lw=2.0, marker="o", ms=5, label="closest approach")
    span = np.ptp(ds["p"].values.reshape(-1, 3), axis=0)
    mid = q.mean(axis=0) + np.array([0.0, 0.0, 0.08]) * span  # above, not over, the mark
    label = f"{c.distance:.4g} m\n{c.pair[0]}-{c.pair[1]}, t = {c.time:.2f} s"
    box = {"facecolor": "white", "edgecolor": "magenta", "alpha": 0.85, "pad": 1.5}
    ax.text(*mid, label, color="purple", fontsize=7, bbox=box, zorder=10)
