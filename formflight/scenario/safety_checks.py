"""``formflight check`` for the safety filter: the formation it must let the drones reach,
and whether the drones sense each other early enough to brake."""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy.linalg import expm

from ..core.separation import closest_pairs
from ..plants.command_limit import vehicle_reach
from ..safety import BarrierParams
from .spec import ScenarioSpec

#: The names of the filter's lines in the report.
FILTER_SLOTS = "formation slots apart by twice the safety radius (safety filter)"
FILTER_SENSING = "braking distance within the sensing radius (safety filter)"
FILTER_SPEED = "the leader slower than max_speed (safety filter)"
FILTER_BOUND = "the drones' speeds bounded by a speed barrier (safety filter)"
#: Times at which the leader's speed is sampled over the run.
SPEED_SAMPLES = 400


def leader_speed(spec: ScenarioSpec) -> float:
    """The leader's largest speed (m/s) over the run, sampled at :data:`SPEED_SAMPLES`
    times."""
    S0, W0, r0 = (np.asarray(x, dtype=float) for x in (spec.S0, spec.W0, spec.r0))
    t = np.linspace(0.0, spec.settings.duration, SPEED_SAMPLES)
    step = expm(S0 * (t[1] - t[0])) if t.size > 1 else np.eye(S0.shape[0])
    r, best = r0.copy(), 0.0
    for _ in t:
        best = max(best, float(np.linalg.norm(W0 @ S0 @ r)))
        r = step @ r
    return best


#: ``(grade, name, ok, detail, drones)``: a report line's fields
Line = tuple[Literal["standing", "sufficient", "info"], str, bool, str, list[int]]


def filter_conditions(spec: ScenarioSpec) -> list[Line]:
    """``(grade, name, ok, detail, drones)`` of the filter's lines (none without it):
    slots closer than ``2 R`` in the keep-out metric are refused (standing: the barrier
    would stay active at the formation and hold the drones short of it); a braking
    distance of two drones meeting head on at the leader's largest speed beyond the sensing
    radius warns, and so does a ``max_speed`` the leader reaches (the formation could not
    follow it)."""
    filt = spec.safety.filter
    if filt is None:
        return []
    radius = spec.safety.radius
    prm = BarrierParams.resolve(
        filt, radius, np.broadcast_to(spec.E_nom, (spec.n_drones, 3, 3)),
        np.broadcast_to(spec.Gamma_nom, (spec.n_drones, 3, 3)), spec.actuation.u_max,
        spec.actuation.kind == "norm", 1.0 / spec.settings.rate_hz, vehicle_reach(spec.vehicle),
    )  # fmt: skip
    out: list[Line] = []
    scaled = np.asarray(spec.formation, dtype=float) * prm.scale
    dist, pair = closest_pairs(scaled[None])
    if np.isfinite(dist[0]):
        i, j = (int(x) + 1 for x in pair[0])
        ok = bool(dist[0] >= 2.0 * radius)
        shape = "" if prm.stretch == 1.0 else f" (keep-out stretched {prm.stretch:g}x in z)"
        detail = (
            f"closest slots: drones {i} and {j}, {dist[0]:.4g} m{shape} against 2 x "
            f"{radius:g} m" + ("" if ok else ": move the slots apart or lower the radius")
        )
        out.append(("standing", FILTER_SLOTS, ok, detail, [] if ok else [i, j]))
    top = leader_speed(spec)
    tick = prm.tick
    stop = 2.0 * top * (2.0 * tick + top / (2.0 * prm.braking))  # both segments, one tick
    ok = bool(radius + stop <= prm.sensing / prm.stretch)
    detail = (
        f"two drones meeting head on at {top:.3g} m/s each (the leader's top speed) need "
        f"{stop:.3g} m to stop braking {prm.braking:g} m/s^2 each, beyond the radius "
        f"{radius:g} m: {radius + stop:.3g} m against the sensing radius {prm.sensing:g} m"
        + ("" if ok else " (raise safety.sensing_radius or safety.braking)")
        + f'; max_speed = "auto" would be {prm.speed:.3g} m/s'
    )
    out.append(("sufficient", FILTER_SENSING, ok, detail, []))
    out.append(speed_bound(prm))
    if np.isfinite(prm.speed_limit):
        ok = bool(top < prm.speed_limit)
        detail = (
            f"the leader's top speed {top:.3g} m/s against max_speed {prm.speed_limit:.3g} m/s"
            + (
                f": {prm.speed_limit - top:.3g} m/s left to close the formation errors"
                if ok
                else ": the drones cannot keep up with their slots (raise safety.max_speed, "
                'or safety.sensing_radius for "auto")'
            )
        )
        out.append(("sufficient", FILTER_SPEED, ok, detail, []))
    return out


def speed_bound(prm: BarrierParams) -> Line:
    """The line for the guarantee's premise that no pair is first sensed inside its
    barrier: only a speed barrier bounds the drones' speeds (the law's transient is not
    bounded by the leader's speed), so without ``max_speed`` a pair may meet faster than
    braking stops it within the sensing radius (measured: examples/grid-50.toml's
    unlimited law, its messages over lossy links, flies drones at 90 m/s into a 5 m sensing
    radius, and the fallback lets a pair to 0.78 m of a 1 m radius). Without one the line
    says so (information, not a failure: the flight may never be that fast); a
    ``max_speed`` above ``"auto"`` fails it."""
    if np.isfinite(prm.speed_limit):
        ok = bool(prm.speed_limit <= prm.speed * (1 + 1e-9))
        detail = (
            f"max_speed {prm.speed_limit:.3g} m/s against the {prm.speed:.3g} m/s at which a "
            "pair first sensed head on still stops apart"
            + ("" if ok else ' (lower it, or set max_speed = "auto")')
        )
        return ("sufficient", FILTER_BOUND, ok, detail, [])
    detail = (
        "no safety.max_speed: nothing keeps the drones below the "
        f"{prm.speed:.3g} m/s at which a pair first sensed head on still stops apart; a pair "
        'met faster is not covered by the filter\'s guarantee (max_speed = "auto" covers it)'
    )
    return ("info", FILTER_BOUND, True, detail, [])
