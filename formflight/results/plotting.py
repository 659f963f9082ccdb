"""Figures from result datasets: tracking errors (paper Fig. 5) and 3-D paths (paper Fig. 6).

matplotlib is imported when a figure is drawn, and only through its object API
(:class:`matplotlib.figure.Figure`, saved with ``savefig``): importing this module, or
drawing a figure, never selects or switches the user's matplotlib backend, and
``import formflight`` loads no matplotlib at all.

Colours: a drone's colour is a function of its number alone (:func:`drone_colour`), so
drone 3 is the same colour in the errors and paths figures, the animation and the HTML
report, whatever the swarm's size: the Okabe-Ito palette (:data:`OKABE_ITO`, safe for the
common colour-vision deficiencies) for drones 1-6, then six of Paul Tol's colour-blind-safe
colours, :data:`DRONE_COLOURS` repeating after twelve. Black is the leader's, reddish
purple the closest approach's. Every figure of formflight (the sweep's too) takes its
colours from here.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .figure_data import (
    ENVELOPE_PERCENTILES,
    MAX_DRAWN,
    Drawable,
    FigureRun,
    figure_run,
    point_bounds,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["ENVELOPE_PERCENTILES", "MAX_DRAWN", "plot_errors", "plot_paths"]

AXES = ("x", "y", "z")
#: Swarms of at most this many drones get a legend entry per drone.
MAX_LEGEND = 12
#: Width of one column of the paths figure's legend, inches (its longest entry at 8 pt).
LEGEND_COLUMN_IN = 1.75

#: The Okabe-Ito palette (Okabe & Ito 2008): distinguishable with every common colour-vision
#: deficiency, and in grey.
OKABE_ITO = {
    "black": "#000000",
    "orange": "#E69F00",
    "sky blue": "#56B4E9",
    "bluish green": "#009E73",
    "yellow": "#F0E442",
    "blue": "#0072B2",
    "vermillion": "#D55E00",
    "reddish purple": "#CC79A7",
}
#: Six more colour-blind-safe colours for drones 7-12 (Paul Tol's "muted" scheme: indigo,
#: wine, olive, green, cyan, and his dark brown), unlike the Okabe-Ito ones before them.
TOL_MORE = ("#332288", "#882255", "#999933", "#117733", "#88CCEE", "#661100")
#: Drone colours by number: drone i gets ``DRONE_COLOURS[(i - 1) % 12]`` (black is the
#: leader's, reddish purple the closest approach's; yellow, faint on white, sixth).
DRONE_COLOURS = (
    *(OKABE_ITO[k] for k in ("orange", "sky blue", "bluish green", "vermillion", "blue", "yellow")),
    *TOL_MORE,
)
LEADER_COLOUR = OKABE_ITO["black"]
#: where the safety filter acted (the animation's marker rings and spans, the report's)
FILTER_COLOUR = "#C00000"
CLOSEST_COLOUR = OKABE_ITO["reddish purple"]
#: the formation's links between drones at a snapshot
LINK_COLOUR = "0.45"


def palette(k: int) -> str:
    """The ``k``-th categorical colour (Okabe-Ito, cycling), for lines that are not drones."""
    colours = [c for c in OKABE_ITO.values() if c != OKABE_ITO["black"]]
    return colours[k % len(colours)]


def drone_colour(drone: int) -> str:
    """The colour of drone number ``drone`` (1..N) in every figure, animation and report."""
    return DRONE_COLOURS[(int(drone) - 1) % len(DRONE_COLOURS)]


def drone_colours(drones: Sequence[int] | np.ndarray | int) -> list[str]:
    """The colours of the drones numbered ``drones`` (an int ``n``: drones 1..n)."""
    ids = range(1, drones + 1) if isinstance(drones, int | np.integer) else drones
    return [drone_colour(int(i)) for i in ids]


def _figure(width: float, height: float, margins: dict[str, float], **space: float) -> Figure:
    """A figure of ``width`` x ``height`` inches whose subplots leave ``margins`` (inches:
    left, right, bottom, top) free. A fixed layout, not matplotlib's constrained one: the
    grids here are regular, and laying them out again at every save took most of the
    time of writing them."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height))
    fig.subplots_adjust(
        left=margins["left"] / width,
        right=1.0 - margins["right"] / width,
        bottom=margins["bottom"] / height,
        top=1.0 - margins["top"] / height,
        **space,
    )
    return fig


def _log_floor(norms: list[np.ndarray]) -> float:
    """The bottom of the log panels: the smallest positive error, but at most 10 decades
    below the largest (m)."""
    flat = np.concatenate([a.ravel() for a in norms]) if norms else np.ones(1)
    flat = flat[np.isfinite(flat)]
    top = float(flat.max(initial=1.0))
    positive = flat[flat > 0]
    low = float(positive.min()) if positive.size else top * 1e-10
    return max(low, top * 1e-10)


def _envelope(ax: Any, t: np.ndarray, envelope: np.ndarray, n: int, floor: float) -> None:
    """On a log panel: the ``|e_i|`` of all ``n`` drones (``FigureRun.envelope``: median,
    90th percentile and maximum (3, T) m) as its maximum (a black line) and the band from
    the median to the 90th percentile (grey), labelled; drawn once for the swarm whatever
    its size."""
    lo, hi, top = envelope
    ax.fill_between(t, np.maximum(lo, floor), np.maximum(hi, floor), color="0.75", alpha=0.6,
                    lw=0, zorder=0, label=f"median..90 % of {n} drones")  # fmt: skip
    ax.plot(t, np.maximum(top, floor), color=LEADER_COLOUR, lw=1.2, ls="-",
            label=f"max of {n} drones")  # fmt: skip
    ax.legend(loc="upper right", fontsize=7, frameon=False)


def _lines(
    ax: Any, t: np.ndarray, y: np.ndarray, colours: list[str], ids: np.ndarray | None
) -> None:
    """Drone ``i``'s ``y[:, i]`` against ``t`` (T,) on ``ax``, in ``colours[i]``: one
    labelled line each when ``ids`` names them (the legend's), else one collection for
    them all (a :data:`MAX_DRAWN`-line panel drawn as one artist: a fraction of the time)."""
    if ids is not None or y.shape[1] <= 1:
        for i in range(y.shape[1]):
            label = f"drone {int(ids[i])}" if ids is not None else None
            ax.plot(t, y[:, i], color=colours[i], lw=1.0, label=label)
        return
    from matplotlib.collections import LineCollection

    ax.add_collection(LineCollection(list(np.stack(np.broadcast_arrays(t[:, None], y), axis=-1)
                      .transpose(1, 0, 2)), colors=colours, linewidths=1.0))  # fmt: skip
    ax.autoscale_view()


def plot_errors(datasets: Sequence[Drawable], max_legend: int = MAX_LEGEND) -> Figure:
    """Tracking errors of every drone against time; one column per dataset.

    Rows 1-3: the components ``e_{i,x}, e_{i,y}, e_{i,z}`` (m); row 4: ``|e_i|`` on a log
    scale, where the runs' tails differ. Above :data:`MAX_DRAWN` drones a labelled,
    evenly spread subset is drawn, and row 4 adds the whole swarm's envelope (its maximum
    and the median to 90th percentile band over all drones). Every row shares its y axis
    across the columns, so gain sets compare at a glance. ``datasets``: result datasets or
    their reductions (:func:`~formflight.results.figure_data.figure_run`).
    """
    runs = [figure_run(ds) for ds in datasets]
    ncol = max(1, len(runs))
    margins = {"left": 0.85, "right": 1.15, "bottom": 0.55, "top": 0.7}
    fig = _figure(3.4 * ncol + 1.9, 9.0, margins, wspace=0.06, hspace=0.1)
    axes = fig.subplots(4, ncol, sharex="col", sharey="row", squeeze=False)
    norms = [np.linalg.norm(run.e, axis=-1) for run in runs]
    floor = _log_floor(norms)
    for c, run in enumerate(runs):
        t, e, ids = run.t, run.e, run.ids
        n = e.shape[1]
        colours = drone_colours(ids)
        for a in range(3):
            ax = axes[a, c]
            _lines(ax, t, e[:, :, a], colours, ids if n <= max_legend else None)
            ax.axhline(0.0, color="0.6", lw=0.6, zorder=0)
        ax = axes[3, c]
        _lines(ax, t, np.maximum(norms[c], floor), colours, None)
        if run.envelope is not None:  # the drones not drawn: the whole swarm's envelope
            _envelope(ax, t, run.envelope, run.n_drones, floor)
        ax.set_yscale("log")
        ax.set_ylim(bottom=floor)
        axes[0, c].set_title(run.title, fontsize=10)
        axes[3, c].set_xlabel("time (s)")
    for a in range(4):
        axes[a, 0].set_ylabel("$|e_i|$ (m), log" if a == 3 else f"$e_{{i,{AXES[a]}}}$ (m)")
        for ax in axes[a]:
            ax.grid(alpha=0.3, which="major")
    if runs and min(run.n_drones for run in runs) <= max_legend:
        fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="upper right",
                   bbox_to_anchor=(1.0, 1.0 - margins["top"] / 9.0), fontsize=8,
                   frameon=False)  # fmt: skip
    fig.suptitle("Tracking errors $e_i = p_i - p_0 - p_{fi}$")
    return fig


def _limits(datasets: Sequence[Drawable]) -> np.ndarray:
    """(3, 2) axis limits holding every drone and the leader of every run, padded."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for ds in datasets:
        if isinstance(ds, FigureRun):
            bounds = ds.bounds
        else:  # (positions alone are enough)
            bounds = point_bounds(np.asarray(ds["p"].values), np.asarray(ds["p0"].values))
        if bounds is not None:
            lo, hi = np.minimum(lo, bounds[0]), np.maximum(hi, bounds[1])
    lo, hi = np.where(np.isfinite(lo), lo, -1.0), np.where(np.isfinite(hi), hi, 1.0)
    pad = 0.04 * np.maximum(hi - lo, 1e-9) + 1e-9 * (hi == lo)
    return np.stack([lo - pad, hi + pad], axis=1)


def _legend_entries(runs: Sequence[FigureRun]) -> int:
    """How many entries the paths figure's legend has: each labelled drone, the leader,
    the formation and the closest approach."""
    drones = {int(d) for run in runs if run.n_drones <= MAX_LEGEND for d in run.ids}
    return len(drones) + 3


def plot_paths(datasets: Sequence[Drawable], snapshots: int = 5) -> Figure:
    """3-D paths of the drones and the leader, one column per dataset, on the same axis
    ranges; the formation drawn (grey links) at ``snapshots`` instants, each labelled with
    its time beside the leader, and the closest approach of two drones marked.
    ``datasets``: result datasets or their reductions (:func:`figure_run`)."""
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    runs = [figure_run(ds) for ds in datasets]
    ncol = max(1, len(runs))
    width = 4.4 * ncol + 0.6
    entries = _legend_entries(runs)
    rows = -(-entries // max(1, min(entries, int(width // LEGEND_COLUMN_IN))))
    columns = -(-entries // rows)  # the rows as full as each other
    legend_in = 0.2 * rows
    fig = _figure(width, 4.7 + legend_in, {"left": 0.0, "right": 0.3, "bottom": 0.25 + legend_in,
                  "top": 0.7}, wspace=0.0)  # fmt: skip
    lim = _limits(runs)
    span = lim[:, 1] - lim[:, 0]
    handles: dict[str, Any] = {}
    for c, run in enumerate(runs):
        ax = fig.add_subplot(1, ncol, c + 1, projection="3d")
        p, p0, t, ids = run.p, run.p0, run.t, run.ids
        n = p.shape[1]
        colours = drone_colours(ids)
        if n <= MAX_LEGEND:
            for i in range(n):
                (line,) = ax.plot(p[:, i, 0], p[:, i, 1], p[:, i, 2], color=colours[i], lw=0.9)
                handles.setdefault(f"drone {int(ids[i])}", line)
        else:  # one artist for the drawn drones' paths: a fraction of the drawing time
            ax.add_collection3d(Line3DCollection(list(p.transpose(1, 0, 2)), colors=colours,
                                                 linewidths=0.9), autolim=False)  # fmt: skip
        (lead,) = ax.plot(p0[:, 0], p0[:, 1], p0[:, 2], color=LEADER_COLOUR, lw=1.8, ls="--")
        handles.setdefault("leader $p_0$", lead)
        links = run.links
        instants = np.unique(np.linspace(0, p.shape[0] - 1, snapshots).round().astype(int))
        if links:  # every link at every instant, one artist
            pairs = np.array(links)
            segments = p[instants][:, pairs, :].reshape(-1, 2, 3)
            ax.add_collection3d(Line3DCollection(list(segments), colors=LINK_COLOUR,
                                                 linewidths=0.9), autolim=False)  # fmt: skip
        for k in instants:
            ax.scatter(p[k, :, 0], p[k, :, 1], p[k, :, 2], color=colours, s=14,
                       depthshade=False, edgecolors="none")  # fmt: skip
            ax.scatter(*p0[k], color=LEADER_COLOUR, s=10, marker="s", depthshade=False)
            at = p0[k] + np.array([0.0, 0.0, 0.1]) * span
            ax.text(*at, f"{t[k]:.0f} s", fontsize=7, ha="center", va="bottom")
        handles.setdefault("formation (at the times shown)", Line2D([], [], color=LINK_COLOUR))
        closest = _mark_closest(ax, run)
        if closest is not None:
            handles.setdefault("closest approach", closest)
        ax.set(xlim=lim[0], ylim=lim[1], zlim=lim[2])
        ax.view_init(elev=22, azim=-58)
        ax.set_box_aspect(tuple(np.clip(span / span.max(), 0.4, 1.0)), zoom=1.05)
        for axis, name in zip((ax.xaxis, ax.yaxis, ax.zaxis), AXES):
            axis.set_major_locator(MaxNLocator(4))
            axis.set_label_text(f"{name} (m)")
        ax.tick_params(labelsize=7, pad=0)
        ax.set_title(run.title, fontsize=10)
    fig.legend(list(handles.values()), list(handles), loc="lower center", fontsize=8,
               frameon=False, ncols=columns, bbox_to_anchor=(0.5, 0.02))  # fmt: skip
    fig.suptitle(f"Swarm paths, the formation at {snapshots} times")
    return fig


def _mark_closest(ax: Any, run: FigureRun) -> Any:
    """The closest approach of ``run``: its two drones' positions joined (drawn whether
    or not the figure draws those drones), the distance, the pair and the time written
    under the title; its line, or None when there is none."""
    if run.closest is None:
        return None
    c, q = run.closest
    (line,) = ax.plot(*q.T, color=CLOSEST_COLOUR, lw=2.0, marker="o", ms=5)
    label = (
        f"closest approach {c.distance:.4g} m: drones {c.pair[0]}-{c.pair[1]}, t = {c.time:.2f} s"
    )
    box = {"facecolor": "white", "edgecolor": CLOSEST_COLOUR, "pad": 2.0}
    ax.text2D(0.5, 0.97, label, transform=ax.transAxes, fontsize=7, bbox=box, ha="center",
              va="top")  # fmt: skip
    return line
