"""A distributed run's logs turned into results.

:func:`~formflight.runtime.readback.gather` reads back the records every node process
logged; :func:`swarm_run` makes of them a :class:`SwarmRun`: the result dataset (the same
variables as every engine), per-link message statistics
(:mod:`~formflight.runtime.linkcount`), the communication budget and the tick lateness
of every node; :func:`replay_dataset` replays the run in one process
(:func:`~formflight.runtime.lockstep.run_lockstep`);
:func:`~formflight.runtime.summary.swarm_report` writes the text summary.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from ..engines import BLOWUP_M
from ..engines.show import MovingSlots
from ..errors import SimulationError
from ..network import message_bytes
from ..results.dataset import dataset_attrs, make_dataset, variables_for
from ..scenario.model import Scenario
from .agent import LeaderAgent
from .events import Event as Event
from .events import SwarmError as SwarmError
from .linkcount import compute_links
from .linkstats import (
    Budget,
    LinkStats,
    budgets,
    degraded,
)
from .lockstep import LockstepResult, Timing, run_lockstep
from .netlayer import union_adjacency
from .readback import Logs, hold_skipped, skipped_ticks
from .records import (
    SENT_FIRST,
    SENT_NEXT,
    MemorySink,
)
from .safetyreport import FilterLog, with_filter
from .spec import RunSpec


@dataclass
class SwarmRun:
    """What :func:`~formflight.runtime.flight.run_swarm` produced."""

    dataset: xr.Dataset
    links: list[LinkStats]
    budgets: list[Budget]
    events: list[Event]
    timing: Timing
    failures: list[str]  # unexpected process failures
    key_source: str
    wall: float
    rejected: dict[str, dict[str, int]]  # node -> reason -> count
    tick_lateness: dict[str, np.ndarray]  # node -> start lateness (s) of each tick
    skipped: dict[str, int]  # drone -> ticks skipped to catch up after losing the CPU
    run_dir: Path | None = None
    routing: str | None = None  # across machines: what the routers showed each node declared
    transport: str = "zenoh"  # how the messages travelled (RunSpec.transport)


def leader_path(sc: Scenario, n_ticks: int) -> np.ndarray:
    """``p0(t_k)`` for k = 0..n_ticks, computed as the leader process computes it."""
    lead = LeaderAgent(sc)
    dt = 1.0 / sc.simulation.rate_hz
    return np.array([lead.p0(k, dt) for k in range(n_ticks + 1)])


def swarm_dataset(
    sc: Scenario,
    arrays: dict[str, np.ndarray],
    p0: np.ndarray,
    attrs: dict[str, object],
    flog: FilterLog | None = None,
) -> xr.Dataset:
    """The result dataset (same variables as every engine) at the scenario's sample times;
    ``flog``: what the drones' safety filters did (``u`` is then the law's command, as the
    engine records it; the plant applied the filtered one)."""
    s = sc.simulation
    t = s.times
    n_ticks = p0.shape[0] - 1
    k = np.minimum(np.round(t * s.rate_hz).astype(int), n_ticks)
    p = arrays["x"][k, :, :3]
    out = {
        "p": p,
        "v": arrays["x"][k, :, 3:],
        "e": p - p0[k, None, :] - np.asarray(sc.formation)[None],
        "u": arrays["u"][k],
        "p_hat": arrays["phat"][k],
        "alpha": arrays["alpha"][k],
        "p0": p0[k],
    }
    if sc.show is not None and sc.show.moving:  # a show: the offsets of each sample time
        out["p_f"], out["slot"] = MovingSlots(sc).over(t)
        out["e"] = p - p0[k, None, :] - out["p_f"]
    if flog is not None:
        out["u"] = flog.law_commands(arrays["u"], k)
        out.update(flog.samples(k))
    plant = arrays["plant"]
    extra = [name for name in variables_for(sc, internal=False) if name not in out]
    for name in extra:  # the plant's own (actuator limits, RotorPy vehicles)
        out[name] = plant[name if name != "saturated" else "clipped"][k].astype(float)
    ds = make_dataset(sc, t, out, attrs)
    if flog is not None:
        ds = with_filter(ds, flog, sc)
    if extra:  # as the sampled engine: the time at a limit, over the whole run
        frac = np.asarray(plant["saturation"][-1], dtype=float)
        ds["saturation"] = (
            ("drone",),
            frac,
            {"long_name": "fraction of the time at an actuator limit", "units": "1"},
        )
        ds.attrs["saturation_max"] = float(frac.max())
    ds["skipped"] = (
        ("time", "drone"),
        arrays["skipped"][k].astype(np.int8),
        {
            "long_name": "tick skipped by a running drone (alpha, p_hat: the values it held)",
            "units": "1",
            "flag_values": np.array([0, 1], dtype=np.int8),
            "flag_meanings": "ticked_or_down skipped",
        },
    )
    return ds


def ensure_finite(ds: xr.Dataset) -> None:
    """Raise :class:`SimulationError` if a position is not finite or beyond ``BLOWUP_M``."""
    p = ds["p"].values
    if not np.isfinite(p).all() or np.abs(p).max() > BLOWUP_M:
        raise SimulationError("the distributed run blew up")


def replay_dataset(sc: Scenario, run: SwarmRun) -> xr.Dataset:
    """The lockstep replay of the run with the inputs every node used (one process)."""
    n_ticks = int(run.dataset.attrs["ticks"]) - 1
    res = run_lockstep(
        sc,
        n_ticks,
        timing=run.timing,
        stale_after=int(run.dataset.attrs["stale_after_ticks"]),
        hold=int(run.dataset.attrs["hold_ticks"]),
    )
    return lockstep_dataset(sc, res, run.timing)


def lockstep_dataset(sc: Scenario, res: LockstepResult, timing: Timing | None = None) -> xr.Dataset:
    """The result dataset of a lockstep run (``timing``: the recorded run it replayed)."""
    n_ticks = res.x.shape[0] - 1
    if timing is None:
        skipped = np.zeros((n_ticks + 1, sc.n_drones), dtype=bool)
    else:
        skipped = skipped_ticks(timing, n_ticks + 1, sc.n_drones)
    assert res.plant_records is not None
    arrays = {
        "x": res.x,
        "u": res.u,
        "alpha": hold_skipped(res.alpha, skipped),
        "phat": hold_skipped(res.phat, skipped),
        "skipped": skipped,
        "plant": res.plant_records,
    }
    p0 = leader_path(sc, n_ticks)
    attrs = dataset_attrs(sc, "replay" if timing is not None else "lockstep", 0.0)
    flog = None
    if sc.safety.filter is not None:
        records = {}
        for i, node in res.drones.items():
            assert isinstance(node.ticks, MemorySink)
            records[i] = [node.ticks.array()]
        flog = FilterLog.from_records(sc, records, n_ticks)
    return swarm_dataset(sc, arrays, p0, attrs, flog)


def drone_loops(meta: dict[str, dict[str, Any]]) -> str:
    """How the drone processes flew (their metadata's ``loop``): how many incarnations the
    compiled period (:mod:`.lean`), how many the Python loop (:mod:`.loops`), how many
    left no metadata (killed)."""
    loops = [m.get("loop") for k, m in meta.items() if k.startswith("drone-")]
    lean, python = loops.count("lean"), loops.count("python")
    text = f"{lean} compiled (runtime.lean), {python} Python (runtime.loops)"
    unknown = len(loops) - lean - python
    if unknown:  # its metadata is written at its end: a killed process leaves none
        text += f", {unknown} not known (killed before its end)"
    return text


def swarm_run(
    sc: Scenario,
    spec: RunSpec,
    logs: Logs,
    events: list[Event],
    failures: list[str],
    key_source: str,
    wall: float,
    run_dir: Path | None,
) -> SwarmRun:
    """The :class:`SwarmRun` of a flight from its logs and what the launcher saw."""
    T = spec.n_ticks + 1
    p0 = leader_path(sc, spec.n_ticks)
    links, sent_counts = compute_links(sc, logs)
    events = list(events)
    failures = list(failures)
    named = {
        m for e in events if e.fault for m in re.findall(r"\b(?:leader|plant|drone-\d+)\b", e.what)
    }
    for t, what, fault in degraded(links, T, 1.0 / sc.simulation.rate_hz, named):
        events.append(Event(t, what, fault))
        if fault:
            failures.append(what)
    events.sort(key=lambda e: e.t)
    A = union_adjacency(sc)
    out_degree = {j: int(np.count_nonzero(A[1:, j])) for j in range(1, sc.n_drones + 1)}
    bud = budgets(sent_counts, out_degree, sc.phi, sc.leader.q, sc.simulation.duration)
    rejected = {k: dict(m.get("rejected", {})) for k, m in logs.meta.items() if m.get("rejected")}
    late = {"plant": logs.arrays["plant"]["late"], "leader": logs.leader["late"]}
    skipped = {}
    for i, incs in logs.timing.drones.items():
        if incs:
            late[f"drone-{i}"] = np.concatenate([inc.ticks["late"] for inc in incs])
            skipped[f"drone-{i}"] = int(sum((inc.ticks["elapsed"] - 1).sum() for inc in incs))
    attrs = dataset_attrs(
        sc, "distributed", wall, gain_refreshes=logs.refreshes, call="runtime.flight.run_swarm"
    )
    attrs.update(
        transport=(
            "udp (datagrams on loopback, one socket a node)"
            if spec.transport == "udp"
            else f"zenoh (clients of the routers {', '.join(spec.routers)}, "
            "scouting/gossip/shm off)"
            if spec.routers
            else "zenoh (peer, loopback tcp, scouting/gossip/shm off)"
        ),
        session=f"{spec.session:016x}",
        processes=f"leader, plant, {sc.n_drones} drones",
        drone_loops=drone_loops(logs.meta),
        stale_after_ticks=spec.stale_after,
        hold_ticks=spec.hold,
        events=json.dumps([[round(e.t, 4), e.what, e.fault] for e in events]),
        failures=json.dumps(failures),
        ticks=T,
    )
    flog = None
    if sc.safety.filter is not None:
        records = {i: [inc.ticks for inc in incs] for i, incs in logs.timing.drones.items()}
        flog = FilterLog.from_records(sc, records, spec.n_ticks)
    ds = swarm_dataset(sc, logs.arrays, p0, attrs, flog)
    if sc.network is not None:
        ds = _network_results(sc, ds, links, logs, spec.n_ticks)
    return SwarmRun(
        ds,
        links,
        bud,
        events,
        logs.timing,
        failures,
        key_source,
        wall,
        rejected,
        late,
        skipped,
        run_dir,
        transport=spec.transport,
    )


def _network_results(
    sc: Scenario, ds: xr.Dataset, links: list[LinkStats], logs: Logs, n_ticks: int
) -> xr.Dataset:
    """The engine's network variables and attributes (:meth:`engines.links.NetworkLayer.
    results`) from what the swarm did: messages each drone sent at the send slots of ticks
    ``0 .. n_ticks - 1`` (the engine's), the per-link counts."""
    mb = message_bytes(sc.phi)
    duration = max(sc.simulation.duration, 1e-300)
    count = np.zeros(sc.n_drones)
    for i, incs in logs.timing.drones.items():
        for inc in incs:
            tk, bits = inc.ticks["tick"], inc.ticks["sent"]
            count[i - 1] += np.count_nonzero(((bits & SENT_NEXT) > 0) & (tk + 1 < n_ticks))
            count[i - 1] += np.count_nonzero((bits & SENT_FIRST) > 0)
    rate = count / duration
    net = [r for r in links if r.net_sent is not None]
    sent = sum(r.net_sent or 0 for r in net)
    ds = ds.assign(
        messages_per_s=(
            ("drone",),
            rate,
            {"long_name": "messages each drone sent", "units": "s-1"},
        ),
        bytes_per_s=(
            ("drone",),
            rate * mb,
            {
                "long_name": "bytes each drone sent (signed messages on the wire)",
                "units": "byte s-1",
            },
        ),
    )
    ds.attrs.update(
        network=json.dumps(sc.network.to_dict()) if sc.network is not None else "",
        network_message_bytes=mb,
        network_messages_per_s_per_drone=float(rate.mean()) if rate.size else 0.0,
        network_bytes_per_s_per_drone=float(rate.mean() * mb) if rate.size else 0.0,
        network_sent=sent,
        network_lost=sum(r.model_lost or 0 for r in net),
        network_transport_lost=sum(r.lost or 0 for r in net),
        network_late=sum(r.late or 0 for r in net),
        network_delivered_ratio=float(sum(r.delivered or 0 for r in net) / sent) if sent else 1.0,
    )
    return ds


def compare_positions(swarm: xr.Dataset, other: xr.Dataset) -> np.ndarray:
    """``max_t |p_swarm - p_other|`` per drone (m)."""
    d = np.linalg.norm(swarm["p"].values - other["p"].values, axis=-1)
    return np.asarray(np.nanmax(d, axis=0))
