"""The interactive figures of a run's HTML report (``formflight report``, the page itself:
:mod:`~formflight.results.report_page`), plotly figures from its result dataset alone.

The page needs no network: plotly.js is inlined once, every figure's data is in the page.
It shows a header (the scenario, the mode, the graph, the summary figures of
:func:`~formflight.results.metrics.summarize`), the 3-D paths with a time slider (drones,
their trails up to the slider's time, the leader, the communication graph at that time),
the tracking-error components, the observers' convergence (``|alpha_i - alpha_0|`` and
``|p_hat_i - p_0|``, log scale), the distance between the closest two drones, and, when
the file has them, the link statistics of a network model, the ticks a swarm's drones
skipped and the actuator saturation.

Sizes are bounded: at most :data:`MAX_FRAMES` slider frames, :data:`MAX_POINTS` samples
per curve and about :data:`TRAIL_BUDGET` trail points over all frames; curves are stored
as float32.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import xarray as xr

from . import describe
from .animate import LEADER_COLOR, drone_colors

#: slider frames of the 3-D view, at most
MAX_FRAMES = 100
#: samples of one time curve, at most (evenly spaced, the last one kept)
MAX_POINTS = 1500
#: trail points over all drones and frames, about (each point 3 float32 numbers)
TRAIL_BUDGET = 400_000
#: at most this many drones drawn (evenly spread over the numbering)
MAX_DRAWN = 60
#: graph edges listed by name in the header, at most
MAX_EDGES_LISTED = 40

_GRAPH_COLOR = "#7F7F7F"


def _subsample(n: int, at_most: int) -> np.ndarray:
    """Indices of at most ``at_most`` evenly spread samples of ``n``, first and last kept."""
    if n <= at_most:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, at_most).round().astype(int))


def _f32(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float32)


def drawn_drones(n: int) -> np.ndarray:
    """Indices (0-based) of the drones drawn: all up to :data:`MAX_DRAWN`, else evenly spread."""
    return _subsample(n, MAX_DRAWN)


# -- the 3-D view -------------------------------------------------------------------------


def _edge_lines(nodes: np.ndarray, src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, ...]:
    """x, y, z of the segments sender -> receiver, separated by NaN (one trace for all)."""
    seg = np.full((src.size, 3, 3), np.nan)
    seg[:, 0], seg[:, 1] = nodes[src], nodes[dst]
    flat = seg.reshape(-1, 3)
    return flat[:, 0], flat[:, 1], flat[:, 2]


def paths_figure(ds: xr.Dataset) -> Any:
    """3-D paths with a slider: drones and their trails up to the slider's time, the
    leader's point and path, the communication graph's edges at that time."""
    import plotly.graph_objects as go

    t = ds["time"].values.astype(float)
    keep = drawn_drones(ds.sizes["drone"])
    p = ds["p"].values[:, keep]  # (T, n, 3)
    p0 = ds["p0"].values
    labels = [f"drone {int(d)}" for d in ds["drone"].values[keep]]
    colors = drone_colors(ds["drone"].values[keep])
    schedule = describe.graph_schedule(ds)
    position = {0: 0, **{int(k) + 1: j + 1 for j, k in enumerate(keep)}}

    def edges_at(time: float) -> tuple[np.ndarray, np.ndarray]:
        """The edges in force at ``time`` between drawn nodes, as indices of the drawn nodes."""
        src, dst, _ = describe.graph_at(schedule, time)
        shown = np.isin(src, list(position)) & np.isin(dst, list(position))
        return (
            np.array([position[int(s)] for s in src[shown]], dtype=int),
            np.array([position[int(d)] for d in dst[shown]], dtype=int),
        )

    kf = _subsample(t.size, MAX_FRAMES)  # sample index of each frame
    per_trail = max(20, TRAIL_BUDGET // max(1, keep.size * kf.size * 3 // 2))
    grid = _subsample(t.size, per_trail)  # samples the trails are drawn through

    def trail(i: int, k: int) -> tuple[np.ndarray, ...]:
        idx = np.append(grid[grid < k], k)
        return tuple(_f32(p[idx, i, a]) for a in range(3))

    def moving(k: int) -> list[Any]:
        nodes = np.vstack([p0[k][None, :], p[k]])
        ex, ey, ez = _edge_lines(nodes, *edges_at(float(t[k])))
        out: list[Any] = [
            go.Scatter3d(x=_f32(ex), y=_f32(ey), z=_f32(ez)),
            go.Scatter3d(x=[p0[k, 0]], y=[p0[k, 1]], z=[p0[k, 2]]),
            go.Scatter3d(x=_f32(p[k, :, 0]), y=_f32(p[k, :, 1]), z=_f32(p[k, :, 2])),
        ]
        for i in range(keep.size):
            x, y, z = trail(i, k)
            out.append(go.Scatter3d(x=x, y=y, z=z))
        return out

    fig = go.Figure()
    lp = p0[grid]
    fig.add_trace(
        go.Scatter3d(
            x=_f32(lp[:, 0]),
            y=_f32(lp[:, 1]),
            z=_f32(lp[:, 2]),
            mode="lines",
            line={"color": LEADER_COLOR, "dash": "dash", "width": 2},
            name="leader path p0",
            hoverinfo="skip",
        )
    )
    first = moving(kf[0])
    first[0].update(
        mode="lines", line={"color": _GRAPH_COLOR, "width": 3}, name="communication graph"
    )
    first[1].update(
        mode="markers",
        marker={"color": LEADER_COLOR, "symbol": "diamond", "size": 7},
        name="leader",
    )
    first[2].update(
        mode="markers",
        marker={"color": colors, "size": 6, "line": {"color": "black", "width": 1}},
        name="drones",
        text=labels,
        hovertemplate="%{text}<br>(%{x:.2f}, %{y:.2f}, %{z:.2f}) m<extra></extra>",
    )
    for i, tr in enumerate(first[3:]):
        tr.update(
            mode="lines",
            line={"color": colors[i], "width": 4},
            name=labels[i],
            showlegend=keep.size <= 12,
            hoverinfo="skip",
        )
    for tr in first:
        fig.add_trace(tr)
    moving_idx = list(range(1, 1 + len(first)))
    fig.frames = [go.Frame(data=moving(k), traces=moving_idx, name=f"{t[k]:.2f}") for k in kf]
    everything = np.concatenate([p.reshape(-1, 3), p0])
    finite = everything[np.isfinite(everything).all(axis=1)]
    lo, hi = finite.min(axis=0), finite.max(axis=0)
    pad = 0.05 * np.maximum(hi - lo, 1e-6)
    span = np.maximum(hi - lo, 1e-6)
    ratio = np.clip(span / span.max(), 0.25, 1.0)
    scene = {
        f"{a}axis": {"range": [float(lo[j] - pad[j]), float(hi[j] + pad[j])], "title": f"{a} (m)"}
        for j, a in enumerate("xyz")
    }
    step = {"frame": {"duration": 0, "redraw": True}, "mode": "immediate"}
    fig.update_layout(
        scene={
            **scene,
            "aspectmode": "manual",
            "aspectratio": dict(zip("xyz", map(float, ratio))),
        },
        height=720,
        margin={"l": 0, "r": 0, "t": 30, "b": 0},
        legend={"x": 0.0, "y": 1.0},
        uirevision="paths",
        updatemenus=[
            {
                "type": "buttons",
                "x": 0.05,
                "y": 0.02,
                "xanchor": "right",
                "buttons": [
                    {
                        "label": "play",
                        "method": "animate",
                        "args": [
                            None,
                            {
                                **step,
                                "frame": {"duration": 80, "redraw": True},
                                "fromcurrent": True,
                            },
                        ],
                    },
                    {"label": "pause", "method": "animate", "args": [[None], step]},
                ],
            }
        ],
        sliders=[
            {
                "active": 0,
                "x": 0.08,
                "len": 0.9,
                "y": 0.02,
                "currentvalue": {"prefix": "t = ", "suffix": " s"},
                "steps": [
                    {"label": f"{t[k]:.2f}", "method": "animate", "args": [[f"{t[k]:.2f}"], step]}
                    for k in kf
                ],
            }
        ],
    )
    return fig


# -- time curves --------------------------------------------------------------------------


def _time_curves(
    ds: xr.Dataset,
    values: np.ndarray,
    titles: list[str],
    ylabel: list[str],
    log: bool = False,
    height: int = 300,
) -> Any:
    """One row per entry of ``titles``: ``values`` (T, N, rows) per drone against time."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    t = ds["time"].values.astype(float)
    ks = _subsample(t.size, MAX_POINTS)
    keep = drawn_drones(values.shape[1])
    colors = drone_colors(ds["drone"].values[keep])
    rows = len(titles)
    fig = make_subplots(rows=rows, cols=1, shared_xaxes=True, subplot_titles=titles)
    for r in range(rows):
        for j, i in enumerate(keep):
            y = values[ks, i, r]
            if log:
                y = np.where(y > 0, y, np.nan)
            fig.add_trace(
                go.Scatter(
                    x=_f32(t[ks]),
                    y=_f32(y),
                    mode="lines",
                    line={"color": colors[j], "width": 1.2},
                    name=f"drone {int(ds['drone'].values[i])}",
                    legendgroup=str(i),
                    showlegend=r == 0 and keep.size <= 12,
                ),
                row=r + 1,
                col=1,
            )
        fig.update_yaxes(title_text=ylabel[r], type="log" if log else "linear", row=r + 1, col=1)
    fig.update_xaxes(title_text="time (s)", row=rows, col=1)
    fig.update_layout(height=height * rows, margin={"t": 40, "b": 40})
    return fig


def errors_figure(ds: xr.Dataset) -> Any:
    """The tracking-error components ``e_x, e_y, e_z`` of every drone against time."""
    return _time_curves(
        ds,
        ds["e"].values,
        [f"tracking error e_{a} = (p_i - p_0 - p_fi)_{a}" for a in "xyz"],
        [f"e_{a} (m)" for a in "xyz"],
        height=260,
    )


def observer_figure(ds: xr.Dataset) -> Any:
    """``|alpha_i - alpha_0|`` and ``|p_hat_i - p_0|`` per drone against time, log scale."""
    alpha0 = np.asarray(ds.attrs["alpha0"], dtype=float).reshape(-1)
    da = np.linalg.norm(ds["alpha"].values - alpha0[None, None, :], axis=-1)
    dp = np.linalg.norm(ds["p_hat"].values - ds["p0"].values[:, None, :], axis=-1)
    return _time_curves(
        ds,
        np.stack([da, dp], axis=-1),
        [
            "observer: |alpha_i - alpha_0| (the leader's minimal polynomial)",
            "observer: |p_hat_i - p_0| (the leader's path)",
        ],
        ["|alpha_i - alpha_0|", "|p_hat_i - p_0| (m)"],
        log=True,
    )


def separation_figure(ds: xr.Dataset) -> Any:
    """The distance between the closest two drones against time, with the safety radius."""
    import plotly.graph_objects as go

    t = ds["time"].values.astype(float)
    ks = _subsample(t.size, MAX_POINTS)
    fig = go.Figure(
        go.Scatter(
            x=_f32(t[ks]),
            y=_f32(ds["min_separation"].values[ks]),
            mode="lines",
            line={"color": "#0072B2"},
            name="closest two drones",
        )
    )
    radius = float(ds.attrs.get("safety_radius", 0.0))
    if radius > 0:
        fig.add_hline(y=radius, line={"color": "#D55E00", "dash": "dash"})
        fig.add_annotation(
            x=float(t[-1]), y=radius, text=f"safety radius {radius:g} m", showarrow=False
        )
    fig.update_layout(
        height=300,
        title="distance between the closest two drones",
        xaxis_title="time (s)",
        yaxis_title="m",
        yaxis_type="log",
        margin={"t": 40, "b": 40},
    )
    return fig


def links_figure(ds: xr.Dataset) -> Any:
    """Per link (sender -> receiver, 0: the leader): messages delivered, lost and late,
    and the mean and largest age of the data used."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    names = [f"{int(a)}→{int(b)}" for a, b in zip(ds["link_from"].values, ds["link_to"].values)]
    fig = make_subplots(
        rows=1,
        cols=2,
        subplot_titles=["messages per link", "age of the data used (s)"],
        column_widths=[0.6, 0.4],
    )
    for var, label, color in (
        ("link_delivered", "delivered", "#009E73"),
        ("link_lost", "lost", "#D55E00"),
        ("link_late", "late", "#E69F00"),
    ):
        if var in ds:
            fig.add_trace(
                go.Bar(x=names, y=ds[var].values, name=label, marker_color=color), row=1, col=1
            )
    for var, label, color in (
        ("link_age_mean", "mean age", "#56B4E9"),
        ("link_age_max", "largest age", "#0072B2"),
    ):
        if var in ds:
            fig.add_trace(
                go.Bar(x=names, y=ds[var].values, name=label, marker_color=color), row=1, col=2
            )
    fig.update_layout(barmode="group", height=380, margin={"t": 40, "b": 40})
    fig.update_xaxes(title_text="link (sender → receiver)")
    return fig


def share_figure(
    ds: xr.Dataset, var: str, title: str, ylabel: str, share: str | None = None
) -> Any:
    """How many drones a (time, drone) flag variable marks at each sample, and per drone
    its share of the time: the variable ``share`` (drone,) where given (counted over every
    tick, not only the samples), else the flag's mean over the samples."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    t = ds["time"].values.astype(float)
    flag = np.nan_to_num(ds[var].values.astype(float))  # NaN: the drone was down
    ks = _subsample(t.size, MAX_POINTS)
    drones = [str(int(d)) for d in ds["drone"].values]
    fig = make_subplots(rows=1, cols=2, subplot_titles=[ylabel, "share of the time, per drone"])
    fig.add_trace(
        go.Scatter(x=_f32(t[ks]), y=_f32(flag.sum(axis=1)[ks]), mode="lines", name=ylabel),
        row=1,
        col=1,
    )
    fig.add_trace(
        go.Bar(
            x=drones,
            y=ds[share].values if share in ds else flag.mean(axis=0),
            name="share",
            marker_color="#CC79A7",
        ),
        row=1,
        col=2,
    )
    fig.update_xaxes(title_text="time (s)", row=1, col=1)
    fig.update_xaxes(title_text="drone", row=1, col=2)
    fig.update_yaxes(tickformat=".0%", row=1, col=2)
    fig.update_layout(title=title, height=340, showlegend=False, margin={"t": 60, "b": 40})
    return fig


# -- the page -----------------------------------------------------------------------------
