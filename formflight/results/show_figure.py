"""The report's drawing of a show (``[[formation.schedule]]``): each shape's slots."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import xarray as xr

from ..shows.plan import ShowPlan

#: the most slots drawn per shape (beyond, an even subsample: the figure stays light)
MAX_SLOTS = 5000


def show_plan(ds: xr.Dataset) -> ShowPlan | None:
    """The plan stored with the run of ``ds`` (its ``scenario`` attribute), or None."""
    text = ds.attrs.get("scenario")
    if not isinstance(text, str):
        return None
    d = json.loads(text)
    if not isinstance(d, dict) or "show" not in d:
        return None
    plan = ShowPlan.from_dict(d["show"])
    return plan if plan.moving else None


def shapes_figure(ds: xr.Dataset) -> Any:
    """A 3-D figure of each shape of the show, relative to the leader (m), one at a time
    (buttons pick the shape: the starting formation, then each schedule entry, with the
    time its move starts and how long it takes); None without a show."""
    import plotly.graph_objects as go

    plan = show_plan(ds)
    if plan is None:
        return None
    slots = plan.slots  # (K+1, N, 3), drone i's slot in each shape
    n = slots.shape[1]
    keep = np.linspace(0, n - 1, min(n, MAX_SLOTS)).round().astype(int)
    names = ["start"] + [
        f"{k + 1}: t = {t:g} s, {T:g} s move"
        for k, (t, T) in enumerate(zip(plan.times, plan.transitions))
    ]
    fig = go.Figure()
    for k, name in enumerate(names):
        p = slots[k, keep].astype(np.float32)
        fig.add_trace(
            go.Scatter3d(
                x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="markers", name=name, visible=k == 0,
                marker={"size": 3, "color": keep, "colorscale": "Viridis"},
                text=[f"drone {i + 1}" for i in keep], hoverinfo="text",
            )
        )  # fmt: skip
    lo, hi = slots.min(axis=(0, 1)), slots.max(axis=(0, 1))
    pad = 0.05 * float(np.max(hi - lo) + 1.0)
    axes = {
        f"{a}axis": {"range": [float(lo[j] - pad), float(hi[j] + pad)], "title": f"{a} (m)"}
        for j, a in enumerate("xyz")
    }
    shown = [[j == k for j in range(len(names))] for k in range(len(names))]
    buttons = [
        {"label": name, "method": "update", "args": [{"visible": shown[k]}]}
        for k, name in enumerate(names)
    ]
    fig.update_layout(
        height=520,
        scene={**axes, "aspectmode": "data"},
        updatemenus=[{"buttons": buttons, "direction": "down", "x": 0.0, "y": 1.1}],
        margin={"t": 60, "b": 10, "l": 10, "r": 10},
        title=f"{len(names)} shapes, {plan.assign} assignment (colour: the drone)",
    )
    return fig
