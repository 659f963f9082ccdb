"""CAPT's separation condition, and the separation the straight-line paths actually keep.

Turpin, Michael & Kumar (2014, "CAPT: Concurrent assignment and planning of trajectories
for multiple robots", IJRR 33(1)): robots are balls of radius ``R``; every robot flies the
straight line from its start ``x_i`` to its goal ``g_i``, all in step,

    p_i(s) = x_i + s (g_i - x_i),   s = sigma(t) in [0, 1] the same for every robot,

and the goals are handed out by the assignment of least sum of squared distances
(:func:`formflight.shows.assign.assign_slots`). If every two starts and every two goals
are more than ``2 sqrt(2) R`` apart, no two robots come within ``2 R`` of each other at
any ``s``: the balls never touch, whatever the (common, monotone) time profile.

formflight's safety radius (``[safety] radius``) is a distance between two drones'
centres: it is ``2 R``, so pass ``radius = safety radius / 2``; the condition is then
a spacing above ``sqrt(2)`` safety radii.

* :func:`capt_condition` checks the premise: the least spacing of the starts and of the
  goals, each with its closest pair, against ``2 sqrt(2) R`` (a k-d tree's nearest
  neighbours, ``O(N log N)``).
* :func:`path_separation` measures the conclusion on the paths actually flown: the least
  distance of any two drones over ``s`` in [0, 1], the pair and ``s``, exactly (the
  closest approach of two points moving linearly, per pair), for the pairs a spatial
  index of the swept segments cut into slices cannot rule out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from formflight.errors import ScenarioError

from .assign import check_points

#: The premise's factor: starts and goals more than ``CAPT_FACTOR * R`` apart.
CAPT_FACTOR = 2.0 * math.sqrt(2.0)
#: The most slices :func:`path_separation` cuts the paths into (one k-d tree each).
MAX_SLICES = 512


@dataclass(frozen=True)
class CaptCondition:
    """CAPT's premise for starts and goals (N, 3) m.

    ``met``: both spacings above ``required = 2 sqrt(2) R`` m; ``start_spacing`` and
    ``goal_spacing`` in m, the least distance of two starts and of two goals (``inf``
    for one drone), ``start_pair`` and ``goal_pair`` the two drones (``i < j``; ``(-1,
    -1)`` for one drone). Two goals are those of drones ``i`` and ``j``.
    """

    met: bool
    radius: float
    required: float
    start_spacing: float
    start_pair: tuple[int, int]
    goal_spacing: float
    goal_pair: tuple[int, int]


@dataclass(frozen=True)
class PathSeparation:
    """The least separation of synchronised straight-line paths.

    ``met``: ``min_separation > required = 2 R`` m (the balls never touch);
    ``min_separation`` in m over ``s`` in [0, 1] and every pair, reached by ``pair``
    (``i < j``, ``(-1, -1)`` for one drone) at the fraction ``s`` of the transition (0 at
    the starts, 1 at the goals); ``pairs_checked``: the pair evaluations made (with
    repeats across slices), against ``N (N - 1) / 2`` for all pairs.
    """

    met: bool
    radius: float
    required: float
    min_separation: float
    pair: tuple[int, int]
    s: float
    pairs_checked: int


def _radius(radius: float) -> float:
    r = float(radius)
    if not (math.isfinite(r) and r > 0.0):
        raise ScenarioError("radius", f"must be a positive number of m, got {radius!r}")
    return r


def _pair_of(name_a: str, starts: object, goals: object) -> tuple[np.ndarray, np.ndarray]:
    x = check_points(name_a, starts)
    g = check_points("goals", goals)
    if g.shape != x.shape:
        raise ScenarioError(
            "goals", f"has {g.shape[0]} goals for {x.shape[0]} drones; give one per drone"
        )
    return x, g


def closest_pair(points: np.ndarray) -> tuple[float, tuple[int, int]]:
    """The least distance in m between two of ``points`` (N, 3) m and the pair ``(i,
    j)``, ``i < j``, by a k-d tree (``O(N log N)``); ``(inf, (-1, -1))`` for N < 2."""
    import scipy.spatial

    n = len(points)
    if n < 2:
        return math.inf, (-1, -1)
    dist, idx = scipy.spatial.cKDTree(points).query(points, k=2)
    # with repeated points a point's first neighbour may be its twin, the second itself
    other = np.where(idx[:, 0] != np.arange(n), idx[:, 0], idx[:, 1])
    near = np.where(idx[:, 0] != np.arange(n), dist[:, 0], dist[:, 1])
    i = int(np.argmin(near))
    j = int(other[i])
    return float(near[i]), (min(i, j), max(i, j))


def capt_condition(starts: np.ndarray, goals: np.ndarray, radius: float) -> CaptCondition:
    """Whether CAPT's premise holds: every two of ``starts`` (N, 3) m and every two of
    ``goals`` (N, 3) m (drone ``i`` flies to ``goals[i]``) more than ``2 sqrt(2)
    radius`` apart (``radius`` R in m, half the safety radius)."""
    r = _radius(radius)
    x, g = _pair_of("starts", starts, goals)
    need = CAPT_FACTOR * r
    ds, ps = closest_pair(x)
    dg, pg = closest_pair(g)
    return CaptCondition(bool(ds > need and dg > need), r, need, ds, ps, dg, pg)


def closest_approach(
    x: np.ndarray, d: np.ndarray, i: np.ndarray, j: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The least distance in m of drones ``i`` and ``j`` ((P,) int each) moving along
    ``x + s d`` (``x``, ``d`` (N, 3) m) over ``s`` in [0, 1], and the ``s`` of it.

    The relative position ``r(s) = dx + s dd`` is closest at ``s* = -dx.dd / |dd|^2``
    clipped to [0, 1] (``s* = 0`` for parallel paths of equal speed, ``dd = 0``).
    Returns ``dist`` (P,) m and ``s`` (P,)."""
    dx = x[j] - x[i]
    dd = d[j] - d[i]
    a = np.einsum("ij,ij->i", dd, dd)
    b = np.einsum("ij,ij->i", dx, dd)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(a > 0.0, np.clip(-b / np.where(a > 0.0, a, 1.0), 0.0, 1.0), 0.0)
    rel = dx + s[:, None] * dd
    return np.sqrt(np.einsum("ij,ij->i", rel, rel)), s


def path_separation(starts: np.ndarray, goals: np.ndarray, radius: float) -> PathSeparation:
    """The least distance of any two drones flying straight, in step, from ``starts``
    (N, 3) m to ``goals`` (N, 3) m (drone ``i`` to ``goals[i]``), against ``2 radius``.

    Exact, without all pairs: the least spacing ``D`` of the starts and of the goals
    bounds the answer. The paths are cut into ``K`` slices of ``s`` (``K = |d|_max / D``,
    at most :data:`MAX_SLICES`); in slice ``k`` drone ``i`` stays within ``|d_i| / 2K``
    of its slice's midpoint, so two drones closer than ``D`` somewhere in it have
    midpoints closer than ``D + |d|_max / K``: a k-d tree of the midpoints gives those
    pairs, and :func:`closest_approach` measures each.
    """
    import scipy.spatial

    r = _radius(radius)
    x, g = _pair_of("starts", starts, goals)
    need = 2.0 * r
    n = len(x)
    ds, ps = closest_pair(x)
    dg, pg = closest_pair(g)
    best, pair, s_best = (ds, ps, 0.0) if ds <= dg else (dg, pg, 1.0)
    if n < 2 or best == 0.0:
        return PathSeparation(bool(best > need), r, need, best, pair, s_best, 0)
    d = g - x
    length = np.sqrt(np.einsum("ij,ij->i", d, d))
    longest = float(length.max())
    k = int(min(MAX_SLICES, max(1, math.ceil(longest / best))))
    reach = best * (1.0 + 1e-9) + longest / k
    checked = 0
    for sl in range(k):
        mid = x + ((sl + 0.5) / k) * d
        pairs = scipy.spatial.cKDTree(mid).query_pairs(reach, output_type="ndarray")
        if len(pairs) == 0:
            continue
        checked += len(pairs)
        dist, s = closest_approach(x, d, pairs[:, 0], pairs[:, 1])
        m = int(np.argmin(dist))
        if dist[m] < best:
            i, j = int(pairs[m, 0]), int(pairs[m, 1])
            best, pair, s_best = float(dist[m]), (min(i, j), max(i, j)), float(s[m])
    return PathSeparation(bool(best > need), r, need, best, pair, s_best, checked)
