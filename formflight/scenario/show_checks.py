"""``formflight check`` for a show (``[[formation.schedule]]``): per schedule entry, the
slots' spacing against the safety radius, the largest slot speed and acceleration of its
transition against the drones' limits, and the CAPT condition of its straight moves."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.separation import closest_pairs
from ..shows.capt import capt_condition, path_separation
from ..shows.plan import ShowPlan
from ..shows.schedule import PEAK_ACCEL, PEAK_SPEED
from .safety_checks import Line
from .spec import ScenarioSpec

SHOW_SLOTS = "show: each shape's slots apart by twice the safety radius"
SHOW_ACCEL = "show: slot accelerations of the transitions within u_max"
SHOW_SPEED = "show: slot speeds of the transitions"
SHOW_END = "show: every schedule entry starts within the flight"
SHOW_CAPT = "show: CAPT separation of the straight moves (Turpin, Michael & Kumar 2014)"


def show_conditions(spec: ScenarioSpec) -> list[Line]:
    """The show's report lines (none without a schedule): a shape whose closest slots are
    nearer than ``2 R`` is refused with the filter on (it would hold the drones short of
    them) and warned of without it; a transition asking a drone's slot for more
    acceleration than its ``u_max`` warns; the speeds are stated; the CAPT line says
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
    out += _profile(plan, spec.actuation.u_max)
    out.append(_within(plan, spec.settings.duration))
    if radius > 0.0:
        out.append(_capt(slots, radius))
    return out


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


def _profile(plan: ShowPlan, u_max: Any) -> list[Line]:
    """The transitions' peaks per drone: ``PEAK_SPEED D_i / T``, ``PEAK_ACCEL D_i / T^2``."""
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
    if u_max is None or not np.isfinite(np.asarray(u_max, dtype=float)).any():
        lines.append(("info", SHOW_ACCEL, True, f"largest: {top} (no u_max set)", []))
        return lines
    limit = np.broadcast_to(np.asarray(u_max, dtype=float), accel.shape[1:])
    over = accel > limit[None]
    bad = sorted({int(x) + 1 for x in np.flatnonzero(over.any(axis=0))})
    ok = not bad
    share = float(np.max(accel / limit[None]))
    detail = f"largest: {top}, {share:.0%} of its u_max" + (
        ""
        if ok
        else f"; {len(bad)} drone(s) beyond: lengthen those transitions (the law needs "
        "headroom beyond the slot's own acceleration to close its errors)"
    )
    lines.append(("sufficient", SHOW_ACCEL, ok, detail, bad[:20]))
    return lines


def _capt(slots: np.ndarray, radius: float) -> Line:
    """Every move's CAPT premise and the separation its slots keep (:mod:`shows.capt`,
    with the theorem's ball radius ``radius / 2``), the worst move named."""
    met_all, worst, where = True, None, 0
    for k in range(1, slots.shape[0]):
        premise = capt_condition(slots[k - 1], slots[k], radius / 2.0)
        met_all &= bool(premise.met)
        sep = path_separation(slots[k - 1], slots[k], radius / 2.0)
        if worst is None or sep.min_separation < worst.min_separation:
            worst, where = sep, k
    assert worst is not None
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
