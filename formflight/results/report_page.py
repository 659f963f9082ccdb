"""``formflight report``: one self-contained HTML page of a run from its result dataset
alone: the header table (scenario, mode, graph, the summary of
:func:`~formflight.results.metrics.summarize`) and the figures of
:mod:`~formflight.results.interactive`, with plotly.js inlined once (no network)."""

from __future__ import annotations

import html
from typing import Any

import numpy as np
import xarray as xr

from . import describe
from .interactive import (
    MAX_DRAWN,
    MAX_EDGES_LISTED,
    errors_figure,
    links_figure,
    observer_figure,
    paths_figure,
    separation_figure,
    share_figure,
)
from .metrics import Summary, summarize, tail_error
from .show_figure import shapes_figure


def _number(x: float, unit: str = "", fmt: str = ".4g") -> str:
    return "-" if not np.isfinite(x) else f"{x:{fmt}}{unit}"


def summary_rows(ds: xr.Dataset, s: Summary) -> list[tuple[str, str]]:
    """The header's (name, value) rows."""
    n = ds.sizes["drone"]
    mode = str(ds.attrs.get("mode", "?"))
    if mode == "continuous":
        how = f"continuous ({ds.attrs.get('integrator', '?')}, rtol {ds.attrs.get('rtol', '?')})"
    else:
        how = f"{mode} (controller at {_number(float(ds.attrs.get('rate_hz', np.nan)))} Hz)"
    if "transport" in ds.attrs:
        how += f", swarm over {ds.attrs['transport']}"
    src, dst, _ = describe.graph_edges(ds)
    listed = ", ".join(f"{a}→{b}" for a, b in zip(src[:MAX_EDGES_LISTED], dst[:MAX_EDGES_LISTED]))
    more = f", ... ({src.size - MAX_EDGES_LISTED} more)" if src.size > MAX_EDGES_LISTED else ""
    c = s.closest
    schedule = describe.graph_schedule(ds)
    rows = [
        ("scenario", s.name),
        ("mode", how),
        ("drones", f"{n}" + (f" ({MAX_DRAWN} drawn)" if n > MAX_DRAWN else "")),
        ("duration", f"{float(ds['time'].values[-1]):g} s ({ds.sizes['time']} samples)"),
        ("graph", f"{src.size} edges (0: the leader; sender→receiver): {listed}{more}"),
        *(
            [
                (
                    "graph switching",
                    f"{len(schedule) - 1} switch{'es' if len(schedule) > 2 else ''}, at "
                    + ", ".join(f"{start:g}" for start, *_ in schedule[1:21])
                    + (" ..." if len(schedule) > 21 else "")
                    + " s (the slider shows the graph in force)",
                )
            ]
            if len(schedule) > 1
            else []
        ),
        ("peak max_i |e_i|", _number(s.peak_error, " m")),
        ("final max_i |e_i|", _number(s.final_error, " m", ".3e")),
        ("tail max_i |e_i| (RMS, last 20 %)", _number(tail_error(ds), " m", ".3g")),
        (
            "settling (< 0.1 m)",
            "never" if np.isnan(s.settling_time) else f"{s.settling_time:.2f} s",
        ),
        ("swing max / mean", f"{_number(s.swing_max)} / {_number(s.swing_mean)} m"),
        (
            "min separation",
            "-"
            if np.isnan(c.distance)
            else f"{c.distance:.4g} m (drones {c.pair[0]}-{c.pair[1]} at t = {c.time:.2f} s)",
        ),
    ]
    if np.isfinite(s.delivered):
        rows.append(
            (
                "network",
                f"{_number(s.messages_per_s)} messages/s and {_number(s.bytes_per_s)} B/s per "
                f"drone, {s.delivered:.1%} delivered",
            )
        )
    if np.isfinite(s.saturation):
        rows.append(("saturation", f"{s.saturation:.1%} of the time (the most of any drone)"))
    if np.isfinite(s.filter_active):
        rows.append(
            (
                "safety filter",
                f"changed a command during {s.filter_active:.3g} s, by up to "
                f"{_number(s.filter_change, ' m/s^2')}; {int(s.filter_infeasible)} infeasible "
                "drone-ticks",
            )
        )
    for key in ("failures", "events"):
        value = ds.attrs.get(key)
        if isinstance(value, str) and value not in ("", "[]"):
            rows.append((key, value))
    rows.append(("formflight", str(ds.attrs.get("formflight_version", "?"))))
    return rows


_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1200px;
       color: #222; padding: 0 1em; }
h1 { font-size: 1.5em; margin-bottom: 0.3em; }
h2 { font-size: 1.15em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
table.summary td { padding: 2px 12px 2px 0; vertical-align: top; }
table.summary td:first-child { color: #555; white-space: nowrap; }
p.note { color: #555; font-size: 0.9em; }
"""


def report_html(ds: xr.Dataset) -> str:
    """The whole report of ``ds`` as one HTML document (plotly.js inlined: works offline)."""
    s = summarize(ds)
    sections: list[tuple[str, str, Any]] = [
        (
            "Paths",
            "Drag the slider or press play: drones with their trails up to that time, the "
            "leader, and the communication graph's edges (sender to receiver). Drag to rotate.",
            paths_figure(ds),
        ),
        ("Tracking errors", "", errors_figure(ds)),
        (
            "Observer convergence",
            "How far each drone's estimate of the leader is from the truth (log scale).",
            observer_figure(ds),
        ),
        ("Separation", "", separation_figure(ds)),
    ]
    shapes = shapes_figure(ds)
    if shapes is not None:
        sections.insert(1, ("Shapes", "The show's shapes, one at a time (the menu).", shapes))
    if "link_from" in ds:
        sections.append(("Links", "The network model's per-link statistics.", links_figure(ds)))
    if "skipped" in ds:
        sections.append(
            (
                "Skipped ticks",
                "Ticks a running drone process missed (it held its values).",
                share_figure(ds, "skipped", "skipped ticks", "drones that skipped the tick"),
            )
        )
    if "saturated" in ds:
        sections.append(
            (
                "Saturation",
                "Commands beyond an actuator limit.",
                share_figure(
                    ds, "saturated", "actuator saturation", "drones at a limit", "saturation"
                ),
            )
        )
    if "filter_active" in ds:
        sections.append(
            (
                "Safety filter",
                "Where the filter changed the law's command: the drones it acted on (their "
                "shares of each sample period, summed) and each drone's share of the time.",
                share_figure(ds, "filter_active", "safety filter", "drones acted on",
                              "filter_time"),
            )
        )  # fmt: skip
    parts = []
    for i, (title, note, fig) in enumerate(sections):
        body = fig.to_html(
            full_html=False,
            include_plotlyjs=i == 0,  # inlined once, in the first figure
            config={"displaylogo": False, "responsive": True},
            auto_play=False,
        )
        para = f'<p class="note">{html.escape(note)}</p>' if note else ""
        parts.append(f"<h2>{html.escape(title)}</h2>{para}{body}")
    rows = "".join(
        f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>"
        for k, v in summary_rows(ds, s)
    )
    title = html.escape(f"formflight report: {s.name}")
    return (
        "<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
        f"<title>{title}</title><style>{_STYLE}</style></head><body>"
        f"<h1>{title}</h1><table class='summary'>{rows}</table>"
        + "".join(parts)
        + "</body></html>\n"
    )
