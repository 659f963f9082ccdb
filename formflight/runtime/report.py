"""A distributed run's logs turned into results: the dataset, link statistics, the summary.

:func:`gather` reads back the records every node process logged
(:mod:`~formflight.runtime.records`); :func:`swarm_run` makes of them a :class:`SwarmRun`:
the result dataset (the same variables as every engine), per-link message statistics,
the communication budget and the tick lateness of every node; :func:`replay_dataset`
replays the run in one process (:func:`~formflight.runtime.lockstep.run_lockstep`) and
:func:`swarm_report` writes the text summary.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from .. import tables
from ..engines import BLOWUP_M
from ..engines.show import MovingSlots
from ..errors import FormflightError, SimulationError
from ..network import message_bytes
from ..results.dataset import dataset_attrs, make_dataset, variables_for
from ..results.metrics import format_table, summarize
from ..scenario.model import Scenario
from .agent import LeaderAgent
from .linkstats import (
    Budget,
    LinkStats,
    budgets,
    deadline_misses,
    degraded,
    format_budgets,
    format_links,
    format_network,
    link_stats,
)
from .lockstep import Incarnation, LockstepResult, Timing, run_lockstep
from .messages import PLANT_ID, Kind
from .netlayer import GraphClock, Incoming, in_neighbours, union_adjacency
from .records import (
    LEADER_DTYPE,
    RECEIPT_DTYPE,
    SENT_FIRST,
    SENT_NEXT,
    MemorySink,
    read_records,
    scenario_drone_dtype,
    scenario_plant_dtype,
)
from .safetyreport import FilterLog, filter_lines, with_filter
from .spec import RunSpec, node_name


class SwarmError(FormflightError):
    """The distributed run could not be carried out (a node failed to start, the plant died)."""


@dataclass
class Event:
    """Something the launcher did or saw, at ``t`` s of flight time; ``fault``: something
    that was not asked for (a node that stopped early or stalled): the run fails."""

    t: float  # s of flight time
    what: str
    fault: bool = False


@dataclass
class SwarmRun:
    """What :func:`~formflight.runtime.launcher.run_swarm` produced."""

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


# ---------------------------------------------------------------------------------------
# Gathering the logs


@dataclass
class Logs:
    """The logs of every node of a run, read back (``T`` ticks, ``N`` drones)."""

    #: ``x`` (T, N, 6), ``u`` (T, N, 3), ``applied`` (T, N) from the plant, ``alpha``
    #: (T, N, phi) and ``phat`` (T, N, 3) from the drones (NaN where a drone was down; the
    #: values it held where it skipped a tick), ``skipped`` (T, N) those skipped ticks,
    #: ``plant`` the plant's records
    arrays: dict[str, np.ndarray]
    timing: Timing
    recv: dict[str, np.ndarray]  # "<node>.<incarnation>" -> its receipts
    meta: dict[str, dict[str, Any]]  # "<node>.<incarnation>" -> its metadata file
    leader: np.ndarray  # the leader's records
    refreshes: int  # drone ticks with a gain refresh, over every incarnation


def _json(path: Path) -> dict[str, Any]:
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, ValueError):
        return {}


def gather(sc: Scenario, run_dir: Path, spec: RunSpec) -> Logs:
    """The logs of the whole run from the children's files, and which inputs they used."""
    n, phi = sc.n_drones, sc.phi
    T = spec.n_ticks + 1
    plant = read_records(run_dir / "plant.0.ticks", scenario_plant_dtype(sc))
    if plant.size < T or not np.array_equal(plant["tick"][:T], np.arange(T)):
        raise SwarmError(f"the plant logged {plant.size} of {T} ticks; the run did not complete")
    plant = plant[:T]
    alpha = np.full((T, n, phi), np.nan)
    phat = np.full((T, n, 3), np.nan)
    drones: dict[int, list[Incarnation]] = {}
    recv: dict[str, np.ndarray] = {}
    meta: dict[str, dict[str, Any]] = {}
    refreshes = 0
    for i in range(1, n + 1):
        dtype = scenario_drone_dtype(sc, i)
        incs = []
        m = 0
        while (run_dir / f"drone-{i}.{m}.ticks").exists():
            stem = f"drone-{i}.{m}"
            recs = read_records(run_dir / f"{stem}.ticks", dtype)
            recs = recs[recs["tick"] < T]
            if recs.size:
                incs.append(Incarnation(int(recs["tick"][0]), recs))
                alpha[recs["tick"], i - 1] = recs["alpha"]
                phat[recs["tick"], i - 1] = recs["phat"]
            recv[stem] = read_records(run_dir / f"{stem}.recv", RECEIPT_DTYPE)
            meta[stem] = _json(run_dir / f"{stem}.json")
            refreshes += int(meta[stem].get("refreshes", 0))
            m += 1
        drones[i] = incs
    recv["plant.0"] = read_records(run_dir / "plant.0.recv", RECEIPT_DTYPE)
    meta["plant.0"] = _json(run_dir / "plant.0.json")
    meta["leader.0"] = _json(run_dir / "leader.0.json")
    leader = read_records(run_dir / "leader.0.ticks", LEADER_DTYPE)
    timing = Timing(drones, plant["applied"])
    skipped = skipped_ticks(timing, T, n)
    arrays = {
        "x": plant["x"],
        "u": plant["u"],
        "applied": plant["applied"],
        "alpha": hold_skipped(alpha, skipped),
        "phat": hold_skipped(phat, skipped),
        "skipped": skipped,
        "plant": plant,
    }
    return Logs(arrays, timing, recv, meta, leader, refreshes)


def skipped_ticks(timing: Timing, T: int, n: int) -> np.ndarray:
    """(T, n): the ticks a running drone jumped over (between two ticks of one process
    lifetime); not the ticks before, between or after its lifetimes (it was down)."""
    mask = np.zeros((T, n), dtype=bool)
    for i, incs in timing.drones.items():
        for inc in incs:
            tk = inc.ticks["tick"]
            tk = tk[tk < T]
            for a, b in zip(tk[:-1], tk[1:]):
                mask[a + 1 : b, i - 1] = True
    return mask


def hold_skipped(values: np.ndarray, skipped: np.ndarray) -> np.ndarray:
    """``values`` (T, n, ...) with each skipped tick given what the drone held then: its
    value before the next tick it ran (a drone's state does not move between its ticks)."""
    out = values.copy()
    for k in np.flatnonzero(skipped.any(axis=1))[::-1]:  # backwards: runs of skipped ticks
        m = skipped[k]
        out[k, m] = out[k + 1, m]
    return out


# ---------------------------------------------------------------------------------------
# The dataset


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


# ---------------------------------------------------------------------------------------
# Link statistics


def _rejected(meta: dict[str, dict[str, Any]], node: str, sender: int) -> int:
    """Messages claiming ``sender`` that ``node`` refused, over all its incarnations."""
    total = 0
    for key, m in meta.items():
        if key.startswith(node + "."):
            total += sum(c for s, _, c in m.get("rejected_from", []) if s == sender)
    return total


def _drone_link(
    sc: Scenario, logs: Logs, i: int, kind: Kind, sender: int, sent: np.ndarray, label: str
) -> LinkStats:
    """The link ``sender -> drone i`` (graph, leader or state messages), from drone ``i``'s
    receipts and from the inputs its tick records say it used."""
    seqs, lats, windows = [], [], []
    misses = stale = 0
    for m, inc in enumerate(logs.timing.drones.get(i, [])):
        r = logs.recv.get(f"drone-{i}.{m}", np.zeros(0, RECEIPT_DTYPE))
        sel = (r["kind"] == int(kind)) & (r["sender"] == sender)
        seqs.append(r["seq"][sel])
        lats.append(r["arrival"][sel] - r["stamp"][sel])
        tk = inc.ticks["tick"]
        windows.append((int(tk[0]), int(tk[-1])))
        if kind == Kind.DRONE:
            col = in_neighbours(sc, i).index(sender)
            used = inc.ticks["nb_seq"][:, col]
            stale += int(inc.ticks["stale"][:, col].sum())
        elif kind == Kind.LEADER:
            used = inc.ticks["leader_seq"]
            stale += int(inc.ticks["stale"][:, -1].sum())
        else:
            used = inc.ticks["state_seq" if kind == Kind.STATE else "sensed_seq"]
        if sc.network is None or kind in (Kind.STATE, Kind.SENSED):
            misses += deadline_misses(tk, used, sent)
    row = link_stats(
        label,
        kind,
        sc.phi,
        sent,
        np.concatenate(seqs) if seqs else np.zeros(0),
        np.concatenate(lats) if lats else np.zeros(0),
        windows,
        _rejected(logs.meta, node_name("drone", i), sender),
        misses,  # 0 on a modelled link: its misses are counted against the model below
        stale,
        sent_known=kind != Kind.DRONE or bool(logs.timing.drones.get(sender)),
    )
    if sc.network is not None and kind not in (Kind.STATE, Kind.SENSED):
        return _network_link(sc, logs, i, kind, sender, sent, seqs, windows, row)
    return row


def _network_link(
    sc: Scenario,
    logs: Logs,
    i: int,
    kind: Kind,
    sender: int,
    sent: np.ndarray,
    seqs: list[np.ndarray],
    windows: list[tuple[int, int]],
    row: LinkStats,
) -> LinkStats:
    """``row`` with the ``[network]`` model's columns: the link's decisions replayed for
    what its sender sent (exactly the receiver's, from ``(seed, link, slot)``), the inputs
    the receiver's records say it used, what really arrived."""
    T = logs.arrays["x"].shape[0]
    n_ticks = T - 1  # the engine's send slots and deliveries are at ticks 0 .. n_ticks - 1
    graphs = GraphClock(sc)
    src = (kind, sender, sender)
    link = Incoming(sc, src, sender, i, graphs)
    sent = np.unique(np.asarray(sent, dtype=np.int64))
    sent = sent[(sent < n_ticks) & np.array([link.active(int(s)) for s in sent], dtype=bool)]
    dec = [link.decision(int(s)) for s in sent]
    lost = np.array([d[0] for d in dec], dtype=bool)
    due = sent + np.array([d[1] for d in dec], dtype=np.int64)
    got = np.unique(np.concatenate(seqs)) if seqs else np.zeros(0, dtype=np.int64)
    inside = np.zeros(sent.shape, dtype=bool)
    for lo, hi in windows:
        inside |= (sent >= lo) & (sent <= hi)
    ok = ~lost
    received = np.isin(sent, got)
    delivered = ok & received & (due <= n_ticks - 1)
    misses, used_all, ages = 0, [], []
    order = np.argsort(due[ok], kind="stable")
    due_ok = due[ok][order]
    newest = np.concatenate([[-1], np.maximum.accumulate(sent[ok][order])])  # by due tick
    for inc in logs.timing.drones.get(i, []):
        tk = inc.ticks["tick"]
        keep = tk < n_ticks
        col = in_neighbours(sc, i).index(sender) if kind == Kind.DRONE else None
        used = inc.ticks["nb_seq"][:, col] if col is not None else inc.ticks["leader_seq"]
        tk, used = tk[keep], used[keep]
        used_all.append(used)
        ideal = newest[np.searchsorted(due_ok, tk, side="right")]  # what the model delivered
        misses += int(np.count_nonzero(used < ideal))
        act = np.array([link.active(int(k)) for k in tk], dtype=bool) & (used >= 0)
        ages.append((tk - used)[act] / sc.simulation.rate_hz)
    used_set = np.unique(np.concatenate(used_all)) if used_all else np.zeros(0)
    age = np.concatenate(ages) if ages else np.zeros(0)
    return replace(
        row,
        lost=int(np.count_nonzero(ok & inside & ~received)),
        deadline_misses=misses,
        net_sent=int(sent.size),
        model_lost=int(np.count_nonzero(lost)),
        delayed=int(np.count_nonzero(ok & (due > sent))),
        delivered=int(np.count_nonzero(delivered)),
        late=int(np.count_nonzero(delivered & ~np.isin(sent, used_set))),
        age_mean_ms=float(age.mean() * 1e3) if age.size else float("nan"),
        age_max_ms=float(age.max() * 1e3) if age.size else float("nan"),
    )


def _control_link(sc: Scenario, logs: Logs, i: int, sent: np.ndarray) -> LinkStats:
    """The link ``drone i -> plant``, from the plant's receipts and the controls it applied."""
    T = logs.arrays["x"].shape[0]
    r = logs.recv["plant.0"]
    sel = (r["kind"] == int(Kind.CONTROL)) & (r["sender"] == i)
    misses = deadline_misses(np.arange(T), logs.arrays["applied"][:, i - 1], sent)
    return link_stats(
        f"{i}->plant",
        Kind.CONTROL,
        sc.phi,
        sent,
        r["seq"][sel],
        r["arrival"][sel] - r["stamp"][sel],
        [(0, T - 1)],
        _rejected(logs.meta, "plant", i),
        misses,
        0,
        sent_known=bool(logs.timing.drones.get(i)),
    )


def compute_links(sc: Scenario, logs: Logs) -> tuple[list[LinkStats], dict[int, int]]:
    """Per-link statistics (graph links, leader links, on-board plant links), and the
    number of graph messages each drone sent."""
    n = sc.n_drones
    T = logs.arrays["x"].shape[0]
    sent_control: dict[int, np.ndarray] = {}  # drone i's control for tick k has seq k ...
    sent_drone: dict[int, np.ndarray] = {}  # ... its estimates k + 1 (those it sent)
    for i in range(1, n + 1):
        incs = logs.timing.drones.get(i, [])
        ticks = [inc.ticks["tick"] for inc in incs]
        sent_control[i] = np.concatenate(ticks) if ticks else np.zeros(0, dtype=np.int64)
        est = [inc.ticks["tick"][(inc.ticks["sent"] & SENT_NEXT) > 0] + 1 for inc in incs]
        est += [inc.ticks["tick"][(inc.ticks["sent"] & SENT_FIRST) > 0] * 0 for inc in incs]
        sent_drone[i] = np.sort(np.concatenate(est)) if est else np.zeros(0, dtype=np.int64)
    lead_sent = logs.leader["seq"][logs.leader["sent"]]
    A = union_adjacency(sc)
    rows: list[LinkStats] = []
    for i in range(1, n + 1):
        if A[i, 0]:
            rows.append(_drone_link(sc, logs, i, Kind.LEADER, 0, lead_sent, f"leader->{i}"))
        for j in in_neighbours(sc, i):
            rows.append(_drone_link(sc, logs, i, Kind.DRONE, j, sent_drone[j], f"{j}->{i}"))
    for i in range(1, n + 1):
        rows.append(_drone_link(sc, logs, i, Kind.STATE, PLANT_ID, np.arange(T), f"plant->{i}"))
    if sc.safety.filter is not None:  # what each drone senses (numbers: per sensed drone)
        for i in range(1, n + 1):
            rows.append(
                _drone_link(sc, logs, i, Kind.SENSED, PLANT_ID, np.arange(T), f"plant->{i}")
            )
    rows += [_control_link(sc, logs, i, sent_control[i]) for i in range(1, n + 1)]
    return rows, {i: int(sent_drone[i].size) for i in range(1, n + 1)}


# ---------------------------------------------------------------------------------------
# The run and its summary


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
        sc, "distributed", wall, gain_refreshes=logs.refreshes, call="runtime.launcher.run_swarm"
    )
    attrs.update(
        transport=(
            f"zenoh (clients of the routers {', '.join(spec.routers)}, scouting/gossip/shm off)"
            if spec.routers
            else "zenoh (peer, loopback tcp, scouting/gossip/shm off)"
        ),
        session=f"{spec.session:016x}",
        processes=f"leader, plant, {sc.n_drones} drones",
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


def compare_positions(swarm: xr.Dataset, other: xr.Dataset) -> np.ndarray:
    """``max_t |p_swarm - p_other|`` per drone (m)."""
    d = np.linalg.norm(swarm["p"].values - other["p"].values, axis=-1)
    return np.asarray(np.nanmax(d, axis=0))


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
        "",
    ]
    sums = [replace(summarize(ds), name="distributed (zenoh)")]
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
        role, _, idx = name.partition("-")
        if role == "leader":
            dtype = LEADER_DTYPE
        elif role == "plant":
            dtype = scenario_plant_dtype(sc)
        else:
            dtype = scenario_drone_dtype(sc, int(idx))
        ticks, accepted, refused = [], 0, 0
        m = 0
        while (run_dir / f"{name}.{m}.ticks").exists():
            ticks.append(read_records(run_dir / f"{name}.{m}.ticks", dtype))
            if (run_dir / f"{name}.{m}.recv").exists():
                accepted += read_records(run_dir / f"{name}.{m}.recv", RECEIPT_DTYPE).size
            refused += sum(_json(run_dir / f"{name}.{m}.json").get("rejected", {}).values())
            m += 1
        if ticks:
            recs = np.concatenate(ticks)
            late[name] = recs["late"]
            if role == "drone":
                skipped[name] = int((recs["elapsed"] - 1).sum())
        lines.append(f"  {name:<10} {m} process(es), {accepted} accepted, {refused} refused")
    head = "messages (the recorder has the per-link table):"
    return "\n".join([lateness_table(late, skipped, dt), head, *lines])
