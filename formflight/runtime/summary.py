"""The text summary of a distributed run: its table beside the engine and the replay, the
links, the budget, the tick lateness, the events and faults; a helper's local report; the
one line that names a run's faults."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import xarray as xr

from .. import tables
from ..results.metrics import format_table, summarize
from ..scenario.model import Scenario
from .linkstats import (
    format_budgets,
    format_links,
    format_network,
)
from .readback import read_json
from .records import (
    LEADER_DTYPE,
    RECEIPT_DTYPE,
    read_records,
    scenario_drone_dtype,
    scenario_plant_dtype,
)
from .report import SwarmRun, compare_positions
from .safetyreport import filter_lines
from .spec import node_role


def fault_line(run: SwarmRun) -> str | None:
    """One line naming every fault of the run and the tracking error it ended with."""
    faults = [f"{e.what} (t = {e.t:.2f} s)" for e in run.events if e.fault]
    faults += [f for f in run.failures if not any(f.startswith(e.what) for e in run.events)]
    if not faults:
        return None
    e = run.dataset["e"].values
    end = float(np.nanmax(np.linalg.norm(e[-1], axis=-1))) if e.size else float("nan")
    return (
        f"{len(faults)} swarm fault(s): "
        + "; ".join(f.splitlines()[0] for f in faults)
        + f"; max |e| at the end {end:.3g} m"
    )


def lateness_table(late: dict[str, np.ndarray], skipped: dict[str, int], dt: float) -> str:
    """Tick start lateness per node (ms) and the ticks each drone skipped; ``dt`` in s."""
    columns = [
        ("node", "<10"),
        ("ticks", ">6d"),
        ("late p50 ms", ">11.3f"),
        ("p99 ms", ">8.3f"),
        ("max ms", ">8.2f"),
        ("> 1 period", ">10d"),
        ("skipped", ">7"),
    ]
    rows = []
    for name in sorted(late, key=lambda s: (s != "leader", s != "plant", s)):
        x = np.asarray(late[name]) * 1e3
        if x.size == 0:
            continue
        skip = str(skipped[name]) if name in skipped else "-"
        p50, p99 = np.percentile(x, 50), np.percentile(x, 99)
        rows.append((name, x.size, p50, p99, x.max(), int(np.count_nonzero(x > dt * 1e3)), skip))
    return tables.format_table(columns, rows)


def _per_drone(values: np.ndarray) -> str:
    return ", ".join(f"{i + 1}: {x:.3g}" for i, x in enumerate(values))


def _comparisons(
    ds: xr.Dataset, engine: xr.Dataset | None, replayed: xr.Dataset | None
) -> list[str]:
    """The position differences from the engine and from the replay, per drone."""
    parts = []
    if engine is not None:
        d = compare_positions(ds, engine)
        fin = np.linalg.norm(ds["p"].values[-1] - engine["p"].values[-1], axis=-1)
        parts.append("max over time of |p_distributed - p_engine| per drone (m): " + _per_drone(d))
        parts.append("at the end (m): " + _per_drone(fin))
    if replayed is not None:
        d = compare_positions(ds, replayed)
        parts.append(
            "max over time of |p_distributed - p_replay| per drone (m): "
            + _per_drone(d)
            + "  (replay = one process, each node fed exactly the messages it used)"
        )
    return parts


def _faults(run: SwarmRun) -> list[str]:
    """Rejected messages, the launcher's events, unexpected failures, kept logs."""
    parts = []
    if run.rejected:
        parts.append("rejected messages (counted and logged, never used):")
        for node, reasons in sorted(run.rejected.items()):
            parts.append(f"  {node}: " + ", ".join(f"{r} {c}" for r, c in sorted(reasons.items())))
    else:
        parts.append("rejected messages: none")
    parts.append("events:" if run.events else "events: none")
    parts += [f"  t = {e.t:7.3f} s  {'FAULT: ' if e.fault else ''}{e.what}" for e in run.events]
    if run.failures:
        parts.append("UNEXPECTED PROCESS FAILURES:")
        parts += [f"  {f}" for f in run.failures]
    if run.run_dir is not None:
        parts.append(f"raw logs kept in {run.run_dir}")
    return parts


def _wall_note(sc: Scenario, wall: float, engine: bool, replay: bool) -> str:
    """What the table's ``wall s`` holds: for the distributed run, the flight in real time
    and the rest; for the engine, its computation; the replay is not timed."""
    flight = sc.simulation.duration
    text = (
        f"wall s of the distributed run: {wall:.2f} = {flight:.2f} s of flight in real time "
        f"+ {max(wall - flight, 0.0):.2f} s starting its {sc.n_drones + 2} processes, "
        "waiting until every node was up, and stopping them"
    )
    if engine:
        text += "; of the sampled-data engine: its computation alone"
    if replay:
        text += "; the lockstep replay is not timed (0)"
    return text


def swarm_report(
    sc: Scenario,
    run: SwarmRun,
    engine: xr.Dataset | None = None,
    replayed: xr.Dataset | None = None,
) -> str:
    """The text summary: tracking, comparison with the engine, links, budgets, faults."""
    ds = run.dataset
    s = sc.simulation
    parts = [
        f"{sc.name}: {sc.n_drones} drone processes + leader + plant, {s.rate_hz:g} Hz, "
        f"{s.duration:g} s of flight; swarm key {run.key_source}",
    ]
    if "drone_loops" in ds.attrs:  # the drone processes' loops, by incarnation
        parts.append(f"drone processes' loops: {ds.attrs['drone_loops']}")
    parts += [""]
    sums = [replace(summarize(ds), name=f"distributed ({run.transport})")]
    if engine is not None:
        sums.append(replace(summarize(engine), name="sampled-data engine"))
    if replayed is not None:
        sums.append(replace(summarize(replayed), name="lockstep replay"))
    parts += [
        format_table(sums),
        _wall_note(sc, sums[0].wall_time, engine is not None, replayed is not None),
        "",
    ]
    parts += _comparisons(ds, engine, replayed)
    if "saturation" in ds:
        line = "fraction of the time at an actuator limit per drone: "
        line += _per_drone(ds["saturation"].values)
        if engine is not None and "saturation" in engine:
            line += "  (engine: " + _per_drone(engine["saturation"].values) + ")"
        parts.append(line)
    parts += filter_lines(ds, engine)
    misses = sum(r.deadline_misses or 0 for r in run.links)
    unknown = sum(r.received is None or r.sent is None for r in run.links)
    parts.append(
        f"deadline misses over all links: {misses} (an older message was used)"
        + (f"; {unknown} link(s) unknown (-): a node's logs are missing" if unknown else "")
    )
    parts += ["", "per-link message statistics:", format_links(run.links), ""]
    if sc.network is not None:
        a = ds.attrs
        parts += [
            "the [network] model per link (lost: by the model; transport lost: sent, kept by "
            "the model, never arrived; miss: ticks an older message was used than the model "
            "had delivered; age: of the data used):",
            format_network(run.links),
            f"communication cost: {a['network_messages_per_s_per_drone']:.2f} messages/s per "
            f"drone, {a['network_bytes_per_s_per_drone']:.0f} B/s "
            f"({a['network_message_bytes']} B per signed message on the wire)",
            "",
        ]
    parts += ["communication per drone:", format_budgets(run.budgets), ""]
    parts += [
        "tick start lateness (skipped: ticks a drone jumped over after losing the CPU):",
        lateness_table(run.tick_lateness, run.skipped, 1.0 / s.rate_hz),
        "",
    ]
    if run.routing is not None:
        parts += [run.routing, ""]
    return "\n".join(parts + _faults(run))


def local_report(sc: Scenario, run_dir: Path, names: list[str]) -> str:
    """The statistics of some nodes of a run from their logs in ``run_dir`` (what a launcher
    that does not record the run prints): tick lateness, messages accepted and refused."""
    late: dict[str, np.ndarray] = {}
    skipped: dict[str, int] = {}
    lines = []
    dt = 1.0 / sc.simulation.rate_hz
    for name in names:
        role, idx = node_role(name)
        if role == "leader":
            dtype = LEADER_DTYPE
        elif role == "plant":
            dtype = scenario_plant_dtype(sc)
        else:
            assert idx is not None
            dtype = scenario_drone_dtype(sc, idx)
        ticks, accepted, refused = [], 0, 0
        m = 0
        while (run_dir / f"{name}.{m}.ticks").exists():
            ticks.append(read_records(run_dir / f"{name}.{m}.ticks", dtype))
            if (run_dir / f"{name}.{m}.recv").exists():
                accepted += read_records(run_dir / f"{name}.{m}.recv", RECEIPT_DTYPE).size
            refused += sum(read_json(run_dir / f"{name}.{m}.json").get("rejected", {}).values())
            m += 1
        if ticks:
            recs = np.concatenate(ticks)
            late[name] = recs["late"]
            if role == "drone":
                skipped[name] = int((recs["elapsed"] - 1).sum())
        lines.append(f"  {name:<10} {m} process(es), {accepted} accepted, {refused} refused")
    head = "messages (the recorder has the per-link table):"
    return "\n".join([lateness_table(late, skipped, dt), head, *lines])
