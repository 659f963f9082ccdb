"""The barrier safety filter, plain numpy and scipy: the reference its compiled mirror
(:mod:`formflight.kernels.safety`) is held to.

Each drone's **stopping segment** runs from where it is to where it would stop if it held
its command for one tick and then braked at ``b`` along its velocity:
``[p, p + v (tau + |v| / 2b)]`` (``tau``: one controller tick). Two drones are safe while
their segments, in the space ``S = diag(1, 1, 1/stretch)`` where the keep-out ellipsoid is
a sphere of radius ``R``, are more than ``R`` apart: braking, neither can then reach the
other. The pair's barrier is ``h = |c_i - c_j| - R`` with ``c_i``, ``c_j`` the closest
points of the two segments (Ericson's segment-segment test).

The condition is kept **per tick, exactly**: the plane through ``c_i`` normal to
``n = (c_i - c_j) / |c_i - c_j|`` separates the segments; drone ``i`` keeps its next
tick's segment on its side of that plane moved toward ``j`` by ``eps = gain dt h / 2``,
and drone ``j`` likewise, so that next tick ``h' >= (1 - gain dt) h`` whatever each does
within its own rule: each drone takes half of each pair, with nothing but its own state,
its nominal model and the sensed drones' positions and velocities. A drone that brakes
keeps its new segment inside its old one, so **braking keeps every one of its half-spaces
at once**: the rules of a drone are never contradictory while ``h >= 0`` and braking fits
in its actuator limit (the filter's feasibility does not depend on how crowded it is).

The new segment's start ``p + v dt + a dt^2 / 2`` is linear in the acceleration ``a``; its
end is not (``|v'|`` in the braking distance) and is linearised at the braking
acceleration, where it is exact, then checked exactly: a solution the linearisation let
through is pulled back toward braking until it holds. With ``max_speed`` a speed barrier
``|v| <= max_speed`` keeps every drone slow enough that a pair first sensed head on can
still brake apart (``"auto"``: :attr:`BarrierParams.speed`); without it, that is the
flight's to keep (``formflight check`` compares). ``a = E v + G u + d`` is the drone's
own model: the nominal one corrected by what it measured in flight (:mod:`.estimate`),
kept against an error of ``accel_margin``.

The filter returns the law's command where it keeps every half-space (after the actuator
limit the plant applies); otherwise the command closest to the law's that keeps them and
the limit (:mod:`.ldp`). Where none does (a pair already inside, or braking beyond the
limit) it breaks them by the least common slack (:func:`~.ldp.relaxed`), and says so.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from .ldp import FEASIBLE_TOL, relaxed, solve_drone, within
from .ldp import INFEASIBLE_TOL as INFEASIBLE_TOL
from .ldp import LIMIT_RTOL as LIMIT_RTOL
from .ldp import NORM_CUTS as NORM_CUTS
from .ldp import RELAX_STEPS as RELAX_STEPS
from .ldp import least_distance as least_distance
from .ldp import limit_rows as limit_rows
from .spec import BRAKING_SHARE, DEFAULT_BRAKING, DEFAULT_SENSING, NEIGHBOUR_SHARE, BarrierFilter

#: A segment shorter than ``sqrt(SEGMENT_EPS)`` m is a point.
SEGMENT_EPS = 1e-18
#: Bisection steps pulling a linearised solution back toward braking.
PULL_STEPS = 30

#: Status of a drone's command after the filter: the law's, the closest safe one, the least
#: slack where none is safe, the closest one pulled back toward braking (a bisection's end).
KEPT, CHANGED, FALLBACK, PULLED = 0, 1, 2, 3


@dataclass(frozen=True, eq=False)
class BarrierParams:
    """The filter of one run, resolved: scalars in m, s; arrays over the N drones.

    ``E_nom``, ``G_nom`` (N, 3, 3): the nominal model; ``u_max`` (N,) m/s^2, ``inf``
    without a limit; ``norm_limit``: the limit is on the command's norm (else each axis);
    ``tick``: the controller period, s.
    """

    radius: float
    sensing: float
    gain: float
    braking: float
    stretch: float
    margin: float
    E_nom: np.ndarray
    G_nom: np.ndarray
    u_max: np.ndarray
    norm_limit: bool
    tick: float
    speed_limit: float = np.inf
    #: m/s^2: the acceleration a drone assumes of the drones it senses over lossy links
    neighbour_accel: float = np.inf

    @classmethod
    def resolve(
        cls,
        spec: BarrierFilter,
        radius: float,
        E_nom: np.ndarray,
        G_nom: np.ndarray,
        u_max: np.ndarray | None,
        norm_limit: bool,
        tick: float,
        reach: float | None = None,
    ) -> BarrierParams:
        """The defaults of ``spec`` filled in from the scenario's radius, limits and
        controller period ``tick`` (s); ``reach``: m/s^2 every drone can accelerate in
        every direction where its limit is not ``u_max`` (a vehicle's command limit,
        :attr:`plants.CommandLimit.braking`)."""
        n = E_nom.shape[0]
        lim = np.full(n, np.inf) if u_max is None else np.asarray(u_max, dtype=float)
        finite = lim[np.isfinite(lim)]
        if spec.braking is not None:
            braking = spec.braking
        elif finite.size:
            braking = BRAKING_SHARE * float(finite.min())
        elif reach is not None:
            braking = BRAKING_SHARE * reach
        else:
            braking = DEFAULT_BRAKING
        sensing = spec.sensing_radius or DEFAULT_SENSING * radius
        G = np.ascontiguousarray(G_nom, dtype=float)
        prm = cls(
            float(radius), float(sensing), spec.gain, float(braking), spec.vertical_stretch,
            spec.accel_margin, np.ascontiguousarray(E_nom, dtype=float), G,
            np.ascontiguousarray(lim), bool(norm_limit), float(tick),
        )  # fmt: skip
        if spec.neighbour_accel is not None:
            prm = replace(prm, neighbour_accel=float(spec.neighbour_accel))
        elif finite.size == n:
            gain = float(np.linalg.norm(G, ord=2, axis=(1, 2)).max(initial=0.0))
            prm = replace(prm, neighbour_accel=NEIGHBOUR_SHARE * gain * float(lim.max()))
        if spec.max_speed is None:
            return prm
        top = prm.speed if spec.max_speed == "auto" else float(spec.max_speed)
        return replace(prm, speed_limit=top)

    @property
    def scale(self) -> np.ndarray:
        """(3,) the diagonal of ``S``: the keep-out ellipsoid as a sphere of radius R."""
        return np.array([1.0, 1.0, 1.0 / self.stretch])

    @property
    def speed(self) -> float:
        """m/s: the largest speed at which two drones first sensed head on (one tick after
        they were beyond the sensing radius) still have stopping segments ``R`` apart:
        ``speed^2 / b + 2 (tau + dt) speed = sensing / stretch - R`` (``max_speed =
        "auto"``)."""
        gap = max(self.sensing / self.stretch - self.radius, 0.0)
        lead = self.braking * 2.0 * self.tick  # b (tau + dt), tau = dt
        return float(-lead + np.sqrt(lead * lead + self.braking * gap))

    @property
    def buffer(self) -> float:
        """m: what the barrier keeps beyond the radius so that the solver's tolerance, which
        each tick may cost ``2 FEASIBLE_TOL (1 + sensing)`` of ``h`` and which the barrier's
        ``(1 - gain dt)`` contraction sums to ``1 / (gain dt)`` times that, never shows
        below ``R`` (a micron at the defaults)."""
        return 4.0 * FEASIBLE_TOL * (1.0 + self.sensing) / (self.gain * self.tick)

    def vector(self) -> np.ndarray:
        """The scalars the compiled mirror takes: radius, gain, braking, stretch, margin,
        tick, speed limit, buffer."""
        return np.array([self.radius, self.gain, self.braking, self.stretch, self.margin,
                         self.tick, self.speed_limit, self.buffer])  # fmt: skip


class Outcome(NamedTuple):
    """The filter's answer for every drone (N, ...)."""

    u: np.ndarray  # (N, 3) the command to apply, m/s^2
    change: np.ndarray  # (N,) |u - u_law|, m/s^2
    status: np.ndarray  # (N,) int: KEPT, CHANGED or FALLBACK


def sensed_pairs(p: np.ndarray, sensing: float) -> np.ndarray:
    """(P, 2) every pair ``i < j`` of drones within ``sensing`` m of each other."""
    from scipy.spatial import cKDTree

    pairs = cKDTree(p).query_pairs(sensing, output_type="ndarray")
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def closest_points(
    P1: np.ndarray, Q1: np.ndarray, P2: np.ndarray, Q2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(s, t)`` (K,) in [0, 1]: the closest points ``P1 + s (Q1 - P1)`` and
    ``P2 + t (Q2 - P2)`` of each pair of segments (K, 3) (Ericson, *Real-Time Collision
    Detection*, 5.1.9; a segment without length is a point)."""
    d1, d2, r = Q1 - P1, Q2 - P2, P1 - P2
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    line1, line2 = a > SEGMENT_EPS, e > SEGMENT_EPS
    a1, e1 = np.where(line1, a, 1.0), np.where(line2, e, 1.0)
    denom = a * e - b * b
    skew = denom > SEGMENT_EPS * a * e
    s = np.where(skew, np.clip((b * f - c * e) / np.where(skew, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / e1
    s = np.where(t < 0.0, np.clip(-c / a1, 0.0, 1.0), s)
    s = np.where(t > 1.0, np.clip((b - c) / a1, 0.0, 1.0), s)
    t = np.clip(t, 0.0, 1.0)
    s = np.where(line2, s, np.clip(-c / a1, 0.0, 1.0))  # the second a point: t = 0
    t = np.where(line2, t, 0.0)
    t = np.where(line1, t, np.where(line2, np.clip(f / e1, 0.0, 1.0), 0.0))
    s = np.where(line1, s, 0.0)  # the first a point: s = 0
    return s, t


def stops(p: np.ndarray, v: np.ndarray, prm: BarrierParams) -> np.ndarray:
    """(..., 3): the far ends of the stopping segments of drones at ``p`` moving at ``v``."""
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    return p + v * (prm.tick + speed / (2.0 * prm.braking))


def segment_gaps(
    P1: np.ndarray, Q1: np.ndarray, P2: np.ndarray, Q2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(c1, c2, n, D)`` of each pair of (scaled) segments ``[P1, Q1]``, ``[P2, Q2]``
    (K, 3): their closest points, the unit normal from the second toward the first (along
    the drones' offset, or x, where they touch) and the distance between them (K,)."""
    s, t = closest_points(P1, Q1, P2, Q2)
    c1 = P1 + s[:, None] * (Q1 - P1)
    c2 = P2 + t[:, None] * (Q2 - P2)
    d = c1 - c2
    D = np.linalg.norm(d, axis=1)
    off = P1 - P2  # (segments that touch: apart along the drones' offset, or along x)
    off = np.where((np.linalg.norm(off, axis=1) > 0.0)[:, None], off, [1.0, 0.0, 0.0])
    d = np.where((D > 0.0)[:, None], d, off)
    return c1, c2, d / np.linalg.norm(d, axis=1, keepdims=True), D


def pair_planes(
    p: np.ndarray, v: np.ndarray, pairs: np.ndarray, prm: BarrierParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each pair's two half-spaces ``m . x >= L`` that the drone's next stopping segment
    must keep: ``(drone (2P,), m (2P, 3), L (2P,))``, the first drones' first. ``m = S n``
    (``n`` the unit normal in the scaled space, pointing away from the other drone)."""
    i, j = pairs[:, 0], pairs[:, 1]
    sc = prm.scale
    stop = stops(p, v, prm)
    ci, cj, n, D = segment_gaps(p[i] * sc, stop[i] * sc, p[j] * sc, stop[j] * sc)
    eps = 0.5 * prm.gain * prm.tick * (D - prm.radius - prm.buffer)
    drone = np.concatenate([i, j])
    m = np.concatenate([n, -n]) * sc
    L = np.concatenate([np.einsum("ij,ij->i", n, ci) - eps, -np.einsum("ij,ij->i", n, cj) - eps])
    return drone, m, L


def braking(v: np.ndarray, prm: BarrierParams) -> np.ndarray:
    """(..., 3) m/s^2: braking at ``b`` along the velocity, or to rest within the tick."""
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    size = np.minimum(prm.braking, speed / prm.tick)
    return np.asarray(-v * (size / np.where(speed > 0.0, speed, 1.0)))


class Drone(NamedTuple):
    """One drone's rules at a tick: its half-spaces ``m . x >= L`` (M, 3), (M,), with ``x``
    from ``p`` (the reference measures from the drone itself: ``p = 0``)."""

    p: np.ndarray
    v: np.ndarray
    drift: np.ndarray  # E v + d of the drone's model, m/s^2
    G: np.ndarray
    m: np.ndarray
    L: np.ndarray


def holds(dr: Drone, u: np.ndarray, prm: BarrierParams) -> bool:
    """Whether command ``u`` keeps every rule of drone ``dr`` exactly (the next segment's
    two ends on its side of every plane, the speed barrier), against ``accel_margin``."""
    dt, b, eps = prm.tick, prm.braking, prm.margin
    a = dr.drift + dr.G @ u
    start = dr.p + dr.v * dt + 0.5 * dt * dt * a
    v1 = dr.v + a * dt
    end = start + v1 * (dt + np.linalg.norm(v1) / (2.0 * b))
    mn = np.linalg.norm(dr.m, axis=1)
    tol = FEASIBLE_TOL * (1.0 + np.abs(dr.L))
    reach = dt * (1.5 * dt + np.linalg.norm(v1) / b) * eps  # how far the margin moves the end
    ok = (dr.m @ start - 0.5 * dt * dt * eps * mn >= dr.L - tol).all()
    ok = ok and (dr.m @ end - reach * mn >= dr.L - tol).all()
    if not np.isfinite(prm.speed_limit):
        return bool(ok)
    sp2 = float(dr.v @ dr.v)
    top = 0.5 * prm.gain * (prm.speed_limit**2 - sp2) - eps * np.sqrt(sp2)
    return bool(ok and dr.v @ a <= top + FEASIBLE_TOL * (1.0 + abs(top)))


def drone_rows(
    dr: Drone, prm: BarrierParams, reach: float = np.inf
) -> tuple[np.ndarray, np.ndarray]:
    """Drone ``dr``'s rules as half-spaces ``a . u <= r`` in its command (unit rows): the
    start of its next segment, its end linearised at braking, the speed barrier (with a
    ``max_speed``); those that no command within ``reach`` of 0 can break (``r >=
    reach``: beyond the actuator limit) are left out."""
    dt, b, eps = prm.tick, prm.braking, prm.margin
    a_b = braking(dr.v, prm)
    v1 = dr.v + a_b * dt
    sp = float(np.linalg.norm(v1))
    J = sp * np.eye(3) + (np.outer(v1, v1) / sp if sp > 0.0 else 0.0)
    Js = (1.5 * dt * dt) * np.eye(3) + (dt / (2.0 * b)) * J  # d(end)/da at braking
    start_b = dr.p + dr.v * dt + 0.5 * dt * dt * a_b
    end_b = start_b + v1 * (dt + sp / (2.0 * b))
    base = dr.p + dr.v * dt + 0.5 * dt * dt * dr.drift
    mn = np.linalg.norm(dr.m, axis=1)
    w = dr.m @ Js  # (M, 3): rows of Js^T m
    rows = [-(0.5 * dt * dt) * (dr.m @ dr.G), -(w @ dr.G)]
    rhs = [
        dr.m @ base - dr.L - 0.5 * dt * dt * eps * mn,
        dr.m @ end_b + w @ (dr.drift - a_b) - dr.L - np.linalg.norm(w, axis=1) * eps,
    ]
    sp2 = float(dr.v @ dr.v)
    if np.isfinite(prm.speed_limit) and sp2 > 0.0:  # v . a <= gain (limit^2 - |v|^2) / 2
        rows.append((dr.G.T @ dr.v)[None, :])
        top = 0.5 * prm.gain * (prm.speed_limit**2 - sp2) - eps * np.sqrt(sp2)
        rhs.append(np.array([top - dr.v @ dr.drift]))
    a, r = np.vstack(rows), np.concatenate(rhs)
    norm = np.linalg.norm(a, axis=1)
    keep = (norm > 0.0) & (r < reach * norm)
    return a[keep] / norm[keep, None], r[keep] / norm[keep]


def pull_back(dr: Drone, u: np.ndarray, u_brake: np.ndarray, prm: BarrierParams) -> np.ndarray:
    """The point of the segment from ``u_brake`` (which :func:`holds`) to ``u`` nearest
    ``u`` that holds, by bisection."""
    lo, hi = 0.0, 1.0
    for _ in range(PULL_STEPS):
        mid = 0.5 * (lo + hi)
        if holds(dr, u_brake + mid * (u - u_brake), prm):
            lo = mid
        else:
            hi = mid
    return np.asarray(u_brake + lo * (u - u_brake))


def filter_drone(
    dr: Drone, u: np.ndarray, k: int, prm: BarrierParams, brake: bool = False
) -> tuple[np.ndarray, int]:
    """Drone ``k``'s command and status from the law's ``u`` (3,); ``brake`` (against stale
    neighbours): where no command keeps every rule, brake (within the limit) instead of
    the least slack, and a kept command is the limited one (what the others assume)."""
    lim = float(prm.u_max[k])
    applied = within(u, lim, prm.norm_limit)
    if holds(dr, applied, prm):
        return (applied if brake else u), KEPT
    reach = lim * (1.0 if prm.norm_limit else np.sqrt(3.0)) * (1.0 + 2.0 * LIMIT_RTOL)
    a, r = drone_rows(dr, prm, reach)
    safe = solve_drone(u, a, r, lim, prm.norm_limit)
    if safe is not None and holds(dr, safe, prm):
        return safe, CHANGED
    u_brake = np.linalg.solve(dr.G, braking(dr.v, prm) - dr.drift)
    inside = bool((within(u_brake, lim, prm.norm_limit) == u_brake).all())
    if inside and holds(dr, u_brake, prm):  # toward the solution, or the law's command
        toward = within(u, lim, prm.norm_limit) if safe is None else safe
        return pull_back(dr, toward, u_brake, prm), PULLED
    if safe is not None:
        return safe, CHANGED
    if brake:
        return within(u_brake, lim, prm.norm_limit), FALLBACK
    return relaxed(u, a, r, lim, prm.norm_limit), FALLBACK


def filter_commands(
    p: np.ndarray,
    v: np.ndarray,
    u: np.ndarray,
    prm: BarrierParams,
    model: tuple[np.ndarray, np.ndarray, np.ndarray],
    planes: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    brake: bool = False,
) -> Outcome:
    """Every drone's filtered command from the law's ``u`` (N, 3), the positions ``p`` and
    velocities ``v`` (N, 3) the drones sense and each drone's model ``(E, G, d)`` ((N, 3, 3),
    (N, 3, 3), (N, 3): ``a = E v + G u + d``, :class:`~.estimate.ModelEstimate`): the
    reference path, one drone at a time. ``planes``: the drones' half-spaces ``(drone, m,
    L)`` (:func:`~.stale.sensed_planes`), else those of :func:`pair_planes` between the
    drones within the sensing radius; ``brake``: the fallback brakes (:func:`filter_drone`)."""
    E, G, d = model
    n = p.shape[0]
    out, change = u.copy(), np.zeros(n)
    status = np.zeros(n, dtype=np.int64)
    if planes is None:
        planes = pair_planes(p, v, sensed_pairs(p, prm.sensing), prm)
    drone, m, L = planes
    order = np.argsort(drone, kind="stable")
    drone, m, L = drone[order], m[order], L[order]
    bounds = np.searchsorted(drone, np.arange(n + 1))
    L = L - np.einsum("ki,ki->k", m, p[drone])  # each drone's planes from where it is
    drift = np.einsum("nij,nj->ni", E, v) + d
    here = np.zeros(3)
    for k in range(n):
        lo, hi = bounds[k], bounds[k + 1]
        dr = Drone(here, v[k], drift[k], G[k], m[lo:hi], L[lo:hi])
        safe, status[k] = filter_drone(dr, u[k], k, prm, brake)
        out[k] = safe
        change[k] = float(np.linalg.norm(safe - u[k]))
    return Outcome(out, change, status)
