"""``formflight check`` for a show (``[[formation.schedule]]``): per schedule entry, the
slots' spacing against the safety radius, the largest slot speed and acceleration of its
transition against the drones' limits, and the CAPT condition of its straight moves."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.separation import closest_pairs
from ..plants.command_limit import vehicle_reach
from ..shows.capt import CaptCondition, PathSeparation, capt_condition, path_separation
from ..shows.plan import ShowPlan
from ..shows.schedule import PEAK_ACCEL, PEAK_SPEED
from .safety_checks import Line
from .spec import ScenarioSpec

SHOW_SLOTS = "show: each shape's slots apart by twice the safety radius"
SHOW_ACCEL = "show: slot accelerations of the transitions within u_max"
SHOW_SPEED = "show: slot speeds of the transitions"
SHOW_END = "show: every schedule entry starts within the flight"
SHOW_CAPT = "show: CAPT separation of the straight moves (Turpin, Michael & Kumar 2014)"
SHOW_ENTRIES = "show: each schedule entry"
#: the entries the per-entry line lists at most (the worst of all are the lines above)
MAX_ENTRIES = 20


def show_conditions(spec: ScenarioSpec) -> list[Line]:
    """The show's report lines (none without a schedule): a shape whose closest slots are
    nearer than ``2 R`` is refused with the filter on (it would hold the drones short of
    them) and warned of without it; a transition asking a drone's slot for more
    acceleration than its ``u_max`` (a vehicle's: what its command limit lets through
    in every direction) warns; the speeds are stated; the CAPT line says
    whether every move's starts and goals are spaced as Turpin, Michael & Kumar's theorem
    asks for its straight paths to keep the radius (``sqrt 2`` radii: the radius is
    between centres, ``2 R`` of the theorem's balls), and how close the drones' slots
    actually come on the way (all slots move in step along one profile: those paths)."""
    plan = spec.show
    if plan is None or not plan.moving:
        return []
    slots = plan.slots
    out: list[Line] = []
    radius = float(spec.safety.radius)
    if radius > 0.0:
        out.append(_spacing(slots, radius, spec.safety.filter is not None))
    reach = vehicle_reach(spec.vehicle)
    out += _profile(plan, spec.actuation.u_max, reach)
    out.append(_within(plan, spec.settings.duration))
    moves = _moves(slots, radius) if radius > 0.0 else []
    if moves:
        out.append(_capt(moves, radius))
    out.append(_entries(plan, moves, _limit(spec.actuation.u_max, reach, slots.shape[1])))
    return out


Move = tuple[CaptCondition, PathSeparation]


def _moves(slots: np.ndarray, radius: float) -> list[Move]:
    """Per schedule entry: CAPT's premise and the separation of its straight moves, with
    the theorem's ball radius ``radius / 2`` (:mod:`shows.capt`)."""
    return [
        (
            capt_condition(slots[k - 1], slots[k], radius / 2.0),
            path_separation(slots[k - 1], slots[k], radius / 2.0),
        )
        for k in range(1, slots.shape[0])
    ]


def _limit(u_max: Any, reach: float | None, n: int) -> np.ndarray | None:
    """(N,) m/s^2: each drone's acceleration limit, ``u_max`` or else a vehicle's reach;
    None without either."""
    if u_max is not None and np.isfinite(np.asarray(u_max, dtype=float)).any():
        return np.broadcast_to(np.asarray(u_max, dtype=float), (n,))
    return None if reach is None else np.full(n, reach)


def _entries(plan: ShowPlan, moves: list[Move], limit: np.ndarray | None) -> Line:
    """One row per schedule entry (the first ``MAX_ENTRIES``): its shape's closest slots,
    the largest slot speed and acceleration of its transition (and its share of the
    limit), CAPT's premise and how close its moves come, with the pair."""
    dist, pair = closest_pairs(plan.slots)
    move = np.linalg.norm(np.diff(plan.slots, axis=0), axis=-1)  # (K, N) m
    T = plan.transitions[:, None]
    speed, accel = PEAK_SPEED * move / T, PEAK_ACCEL * move / (T * T)
    rows = []
    for k in range(min(plan.n_entries, MAX_ENTRIES)):
        i, j = (int(x) + 1 for x in pair[k + 1])
        row = (
            f"{_name(k + 1)}: slots {dist[k + 1]:.3g} m apart (drones {i}, {j}), "
            f"{speed[k].max():.3g} m/s, {accel[k].max():.3g} m/s^2"
        )
        if limit is not None:
            row += f" ({float(np.max(accel[k] / limit)):.0%} of the limit)"
        if moves:
            premise, sep = moves[k]
            a, b = (int(x) + 1 for x in sep.pair)
            row += (
                f", CAPT {'met' if premise.met else 'not met'}, moves {sep.min_separation:.3g} "
                f"m apart at closest (drones {a}, {b})"
            )
        rows.append(row)
    if plan.n_entries > MAX_ENTRIES:
        rows.append(f"... {plan.n_entries - MAX_ENTRIES} more entries")
    return ("info", SHOW_ENTRIES, True, "\n".join(rows), [])


def _within(plan: ShowPlan, duration: float) -> Line:
    late = np.flatnonzero(plan.times > duration)
    ok = late.size == 0
    detail = (
        f"the last starts at {plan.times[-1]:g} s of {duration:g} s"
        if ok
        else f"{_name(int(late[0]) + 1)} starts at {plan.times[late[0]]:g} s, after the "
        f"flight ends ({duration:g} s): {late.size} entr{'y' if late.size == 1 else 'ies'} "
        "never flown (lengthen simulation.duration)"
    )
    return ("sufficient", SHOW_END, ok, detail, [])


def _name(k: int) -> str:
    return "the starting formation" if k == 0 else f"formation.schedule[{k - 1}]"


def _spacing(slots: np.ndarray, radius: float, filtered: bool) -> Line:
    dist, pair = closest_pairs(slots)  # (K+1,): each shape's closest slots
    k = int(np.nanargmin(dist))
    i, j = (int(x) + 1 for x in pair[k])
    ok = bool(np.nanmin(dist) >= 2.0 * radius)
    detail = (
        f"closest slots of any shape: {_name(k)}, drones {i} and {j}, {dist[k]:.4g} m "
        f"against 2 x {radius:g} m"
        + ("" if ok else ": spread that shape (scale) or lower the radius")
    )
    return ("standing" if filtered else "sufficient", SHOW_SLOTS, ok, detail, [] if ok else [i, j])


def _profile(plan: ShowPlan, u_max: Any, reach: float | None = None) -> list[Line]:
    """The transitions' peaks per drone: ``PEAK_SPEED D_i / T``, ``PEAK_ACCEL D_i / T^2``,
    the accelerations against ``u_max`` (N,) or else a vehicle's ``reach`` (m/s^2,
    :func:`plants.command_limit.vehicle_reach`; None: no limit)."""
    move = np.linalg.norm(np.diff(plan.slots, axis=0), axis=-1)  # (K, N) m
    T = plan.transitions[:, None]
    speed, accel = PEAK_SPEED * move / T, PEAK_ACCEL * move / (T * T)
    k, i = np.unravel_index(int(np.argmax(speed)), speed.shape)
    lines: list[Line] = [
        (
            "info",
            SHOW_SPEED,
            True,
            f"largest: {speed[k, i]:.3g} m/s, drone {i + 1} in {_name(int(k) + 1)} "
            f"({move[k, i]:.3g} m in {plan.transitions[k]:g} s)",
            [],
        )
    ]
    ka, ia = np.unravel_index(int(np.argmax(accel)), accel.shape)
    top = f"{accel[ka, ia]:.3g} m/s^2, drone {ia + 1} in {_name(int(ka) + 1)}"
    unlimited = u_max is None or not np.isfinite(np.asarray(u_max, dtype=float)).any()
    if unlimited and reach is None:
        lines.append(("info", SHOW_ACCEL, True, f"largest: {top} (no u_max set)", []))
        return lines
    whose = "its u_max" if not unlimited else "the vehicle's command limit in every direction"
    limit = np.broadcast_to(np.asarray(reach if unlimited else u_max, dtype=float), accel.shape[1:])
    over = accel > limit[None]
    bad = sorted({int(x) + 1 for x in np.flatnonzero(over.any(axis=0))})
    ok = not bad
    share = float(np.max(accel / limit[None]))
    detail = f"largest: {top}, {share:.0%} of {whose}" + (
        ""
        if ok
        else f"; {len(bad)} drone(s) beyond: lengthen those transitions (the law needs "
        "headroom beyond the slot's own acceleration to close its errors)"
    )
    lines.append(("sufficient", SHOW_ACCEL, ok, detail, bad[:20]))
    return lines


def _capt(moves: list[Move], radius: float) -> Line:
    """Every move's CAPT premise and the separation its slots keep (:func:`_moves`), the
    worst move named."""
    met_all = all(premise.met for premise, _ in moves)
    where = 1 + int(np.argmin([sep.min_separation for _, sep in moves]))
    worst = moves[where - 1][1]
    i, j = (int(x) + 1 for x in worst.pair)
    keeps = bool(worst.met)
    detail = (
        ("every move's" if met_all else "not every move's")
        + f" starts and goals spaced over sqrt 2 x {radius:g} m; the slots come closest "
        f"in {_name(where)}: drones {i} and {j}, {worst.min_separation:.4g} m at s = "
        f"{worst.s:.3g} of its move, against {radius:g} m"
        + ("" if keeps else ': the filter must keep them apart (assign = "optimal"?)')
    )
    return ("sufficient", SHOW_CAPT, keeps, detail, [] if keeps else [i, j])
