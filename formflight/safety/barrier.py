"""The barrier safety filter, plain numpy and scipy: the reference its compiled mirror
(:mod:`formflight.kernels.safety`) is held to.

Drone ``i`` keeps away from every drone ``j`` it senses (within the sensing radius). With
``d = S (p_i - p_j)``, ``w = S (v_i - v_j)`` (``S = diag(1, 1, 1/stretch)``: the keep-out
ellipsoid made a sphere), ``D = |d|``, ``n = d / D`` and ``Ddot = n . w``, the pair's
barrier is the braking barrier of a double integrator (Wang, Ames & Egerstedt, IEEE T-RO
2017)::

    h = sqrt(4 b (D - R)) + Ddot

``h >= 0`` says the two can still stop before ``D = R`` braking with ``b`` each. Its
derivative is ``dh/dt = b Ddot / sqrt(b (D - R)) + (|w|^2 - Ddot^2) / D + n . S (a_i - a_j)``;
keeping ``dh/dt >= -gamma h`` keeps ``h >= 0``. Each drone takes half of the pair's
requirement, ``n . S a_i >= c / 2 + eps`` with
``c = -gamma h - b Ddot / sqrt(b (D - R)) - (|w|^2 - Ddot^2) / D`` (``eps``: the
acceleration the nominal model may be wrong by), and its acceleration is the nominal
model's ``a_i = E_i^o v_i + Gamma_i^o u_i``: one half-space in ``u_i`` per sensed drone.
Inside the radius (``D <= R``) the half-space asks for ``n . S a_i >= b``: apart at the
braking acceleration.

The filter returns the law's command where it keeps every half-space (after the actuator
limit the plant applies); otherwise the command closest to the law's that keeps them and
the limit: a least-distance problem solved exactly as a non-negative least-squares problem
(Lawson & Hanson, *Solving Least Squares Problems*, ch. 23; scipy's ``nnls`` here), the
norm limit by tangent cuts of the ball. Where no command keeps them all it brakes
by the least it can (:func:`relaxed`), and says so.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.optimize import nnls
from scipy.spatial import cKDTree

from .spec import BRAKING_SHARE, DEFAULT_BRAKING, DEFAULT_SENSING, BarrierFilter

#: At most so many tangent cuts of the norm limit's ball per drone and tick; a point still
#: beyond the ball after them is scaled onto it (by a fraction that the cuts make small).
NORM_CUTS = 16
#: A solution is within the limit when ``|u| <= u_max (1 + LIMIT_RTOL)``.
LIMIT_RTOL = 1e-9
#: A least-distance solution keeps a half-space ``a . u <= r`` when
#: ``a . u - r <= FEASIBLE_TOL (1 + |r| + |a||u|)`` (rows are unit vectors).
FEASIBLE_TOL = 1e-9
#: The least-distance problem is infeasible when the NNLS residual's last component is
#: within this of 0 (it is -1 at lambda = 0 and reaches 0 only for an infeasible problem).
INFEASIBLE_TOL = 1e-12

#: Bisection steps of :func:`relaxed` (its slack to a 2^-RELAX_STEPS fraction).
RELAX_STEPS = 30

#: The model-error estimate is a first-order filter of the measured error with this weight
#: per tick: the estimate is fed back through the command, so a true input gain ``k``
#: times the nominal one makes it converge as ``|1 - ERROR_WEIGHT k|^ticks``, for every
#: ``0 < k < 2 / ERROR_WEIGHT`` (10x the nominal gain); 1 (the raw measurement) would
#: oscillate without decay at twice the nominal gain, the paper's uncertainty.
ERROR_WEIGHT = 0.2

#: Status of a drone's command after the filter.
KEPT, CHANGED, FALLBACK = 0, 1, 2


@dataclass(frozen=True, eq=False)
class BarrierParams:
    """The filter of one run, resolved: scalars in m, s; arrays over the N drones.

    ``E_nom``, ``G_nom`` (N, 3, 3): the nominal model; ``u_max`` (N,) m/s^2, ``inf``
    without a limit; ``norm_limit``: the limit is on the command's norm (else each axis).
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

    @classmethod
    def resolve(
        cls,
        spec: BarrierFilter,
        radius: float,
        E_nom: np.ndarray,
        G_nom: np.ndarray,
        u_max: np.ndarray | None,
        norm_limit: bool,
    ) -> BarrierParams:
        """The defaults of ``spec`` filled in from the scenario's radius and limits."""
        n = E_nom.shape[0]
        lim = np.full(n, np.inf) if u_max is None else np.asarray(u_max, dtype=float)
        finite = lim[np.isfinite(lim)]
        if spec.braking is not None:
            braking = spec.braking
        elif finite.size:
            braking = BRAKING_SHARE * float(finite.min())
        else:
            braking = DEFAULT_BRAKING
        sensing = spec.sensing_radius or DEFAULT_SENSING * radius
        G = np.ascontiguousarray(G_nom, dtype=float)
        return cls(
            float(radius), float(sensing), spec.gain, float(braking), spec.vertical_stretch,
            spec.accel_margin, np.ascontiguousarray(E_nom, dtype=float), G,
            np.ascontiguousarray(lim), bool(norm_limit),
        )  # fmt: skip

    @property
    def scale(self) -> np.ndarray:
        """(3,) the diagonal of ``S``: the keep-out ellipsoid as a sphere of radius R."""
        return np.array([1.0, 1.0, 1.0 / self.stretch])


class Outcome(NamedTuple):
    """The filter's answer for every drone (N, ...)."""

    u: np.ndarray  # (N, 3) the command to apply, m/s^2
    change: np.ndarray  # (N,) |u - u_law|, m/s^2
    status: np.ndarray  # (N,) int: KEPT, CHANGED or FALLBACK


def sensed_pairs(p: np.ndarray, sensing: float) -> np.ndarray:
    """(P, 2) every pair ``i < j`` of drones within ``sensing`` m of each other."""
    pairs = cKDTree(p).query_pairs(sensing, output_type="ndarray")
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def pair_rows(
    p: np.ndarray, v: np.ndarray, pairs: np.ndarray, prm: BarrierParams, dist: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The half-spaces ``a . u_k <= r`` of both drones of each pair: ``(drone (2P,),
    a (2P, 3) unit rows, r (2P,))``, the first drone's rows first. ``dist`` (N, 3): each
    drone's measured model error (m/s^2), added to its nominal acceleration."""
    i, j = pairs[:, 0], pairs[:, 1]
    s = prm.scale
    d = (p[i] - p[j]) * s
    w = (v[i] - v[j]) * s
    D = np.linalg.norm(d, axis=1)
    n = np.where((D > 0.0)[:, None], d, [1.0, 0.0, 0.0]) / np.where(D > 0.0, D, 1.0)[:, None]
    Ddot = np.einsum("ij,ij->i", n, w)
    gap = D - prm.radius
    outside = gap > 0.0
    root = np.sqrt(prm.braking * np.where(outside, gap, 1.0))
    h = 2.0 * root + Ddot
    bend = (np.einsum("ij,ij->i", w, w) - Ddot**2) / np.where(outside, D, 1.0)
    c = np.where(outside, -prm.gain * h - prm.braking * Ddot / root - bend, 2.0 * prm.braking)
    need = 0.5 * c + prm.margin  # n . S a_k >= need, with n pointing away from the other
    drone = np.concatenate([i, j])
    ns = np.concatenate([n, -n]) * s  # S n for each end (S symmetric)
    # -(S n) . (E v + G u + dist) <= -need  <=>  -(G^T S n) . u <= (S n) . (E v + dist) - need
    a = -np.einsum("kji,kj->ki", prm.G_nom[drone], ns)
    drift = np.einsum("kij,kj->ki", prm.E_nom[drone], v[drone]) + dist[drone]
    r = np.einsum("ki,ki->k", ns, drift) - np.concatenate([need, need])
    norm = np.linalg.norm(a, axis=1)
    return drone, a / norm[:, None], r / norm


def least_distance(u0: np.ndarray, a: np.ndarray, r: np.ndarray) -> np.ndarray | None:
    """The ``u`` closest to ``u0`` (3,) with ``a u <= r`` (``a`` (m, 3) unit rows), or None
    when no ``u`` keeps them all: Lawson and Hanson's least-distance programming through
    scipy's NNLS."""
    h = a @ u0 - r  # x = u - u0: min |x| subject to -a x >= h
    if not (h > 0.0).any():
        return u0.copy()
    E = np.vstack([-a.T, h[None, :]])
    f = np.array([0.0, 0.0, 0.0, 1.0])
    lam, _ = nnls(E, f, maxiter=50 * (a.shape[0] + 4))
    res = E @ lam - f
    if -res[3] < INFEASIBLE_TOL:
        return None
    u = u0 - res[:3] / res[3]
    if (a @ u - r > FEASIBLE_TOL * (1.0 + np.abs(r) + np.linalg.norm(u))).any():
        return None
    return u


def limit_rows(u_max: float) -> tuple[np.ndarray, np.ndarray]:
    """The six half-spaces of an axis limit ``|u_k| <= u_max``."""
    eye = np.eye(3)
    return np.vstack([eye, -eye]), np.full(6, u_max)


def within(u: np.ndarray, u_max: float, norm_limit: bool) -> np.ndarray:
    """``u`` (3,) clipped to the limit as the plant clips it."""
    if not np.isfinite(u_max):
        return u
    if norm_limit:
        m = float(np.linalg.norm(u))
        return u * (u_max / m) if m > u_max else u
    return np.clip(u, -u_max, u_max)


def clip_commands(u: np.ndarray, prm: BarrierParams) -> np.ndarray:
    """(N, 3): the commands ``u`` (N, 3) clipped to each drone's limit as the plant clips
    them (what it applies)."""
    lim = prm.u_max[:, None]
    if prm.norm_limit:
        m = np.linalg.norm(u, axis=1, keepdims=True)
        return np.asarray(u * np.where(m > lim, lim / np.where(m > 0.0, m, 1.0), 1.0))
    return np.clip(u, -lim, lim)


def solve_drone(
    u0: np.ndarray, a: np.ndarray, r: np.ndarray, u_max: float, norm_limit: bool
) -> np.ndarray | None:
    """The command closest to ``u0`` (3,) that keeps the half-spaces ``a u <= r`` and the
    limit (None: none does). The norm limit is met by at most :data:`NORM_CUTS` tangent cuts
    of its ball at the solution found so far."""
    if np.isfinite(u_max) and not norm_limit:
        la, lr = limit_rows(u_max)
        a, r = np.vstack([a, la]), np.concatenate([r, lr])
    for _ in range(NORM_CUTS + 1):
        u = least_distance(u0, a, r)
        if u is None or not (norm_limit and np.isfinite(u_max)):
            return u
        m = float(np.linalg.norm(u))
        if m <= u_max * (1.0 + LIMIT_RTOL):
            return u
        a, r = np.vstack([a, u / m]), np.append(r, u_max)
    assert u is not None
    return np.asarray(u * (u_max / m))  # (the last cut's point, onto the ball)


def model_error(
    estimate: np.ndarray,
    v_now: np.ndarray,
    v_before: np.ndarray,
    u_before: np.ndarray,
    prm: BarrierParams,
    dt: float,
) -> np.ndarray:
    """(N, 3) m/s^2: the new estimate of how far each drone's acceleration is from its
    nominal model's, from the last ``estimate`` and the last period (measured velocities
    ``v_before`` -> ``v_now`` under the applied command ``u_before``, (N, 3)), weighted
    :data:`ERROR_WEIGHT`. The barrier adds it to the nominal acceleration."""
    nominal = np.einsum("nij,nj->ni", prm.E_nom, v_before)
    nominal += np.einsum("nij,nj->ni", prm.G_nom, u_before)
    measured = (v_now - v_before) / dt - nominal
    return np.asarray(estimate + ERROR_WEIGHT * (measured - estimate))


def relaxed(
    u0: np.ndarray, a: np.ndarray, r: np.ndarray, u_max: float, norm_limit: bool
) -> np.ndarray:
    """The fallback of a drone whose half-spaces no command keeps within its limit: the
    command closest to ``u0`` among those that break them by the least common slack
    ``t`` (``a u <= r + t``, the limit kept), ``t`` found by bisection between 0 and what
    the law's command (clipped) breaks them by."""
    applied = within(u0, u_max, norm_limit)
    lo, hi = 0.0, max(float((a @ applied - r).max()), 0.0)
    for _ in range(RELAX_STEPS):
        mid = 0.5 * (lo + hi)
        if solve_drone(u0, a, r + mid, u_max, norm_limit) is None:
            lo = mid
        else:
            hi = mid
    u = solve_drone(u0, a, r + hi, u_max, norm_limit)
    return within(applied if u is None else u, u_max, norm_limit)


def filter_commands(
    p: np.ndarray, v: np.ndarray, u: np.ndarray, prm: BarrierParams, dist: np.ndarray
) -> Outcome:
    """Every drone's filtered command from the law's ``u`` (N, 3), the positions ``p`` and
    velocities ``v`` (N, 3) the drones sense and each drone's measured model error
    ``dist`` (N, 3) m/s^2 (:func:`model_error`): the reference path, one drone at a time."""
    n = p.shape[0]
    out, change = u.copy(), np.zeros(n)
    status = np.zeros(n, dtype=np.int64)
    pairs = sensed_pairs(p, prm.sensing)
    if pairs.size == 0:
        return Outcome(out, change, status)
    drone, a, r = pair_rows(p, v, pairs, prm, dist)
    order = np.argsort(drone, kind="stable")
    drone, a, r = drone[order], a[order], r[order]
    bounds = np.searchsorted(drone, np.arange(n + 1))
    for k in range(n):
        lo, hi = bounds[k], bounds[k + 1]
        if lo == hi:
            continue
        applied = within(u[k], prm.u_max[k], prm.norm_limit)
        if (a[lo:hi] @ applied <= r[lo:hi]).all():
            continue
        safe = solve_drone(u[k], a[lo:hi], r[lo:hi], prm.u_max[k], prm.norm_limit)
        if safe is None:
            safe = relaxed(u[k], a[lo:hi], r[lo:hi], prm.u_max[k], prm.norm_limit)
            status[k] = FALLBACK
        else:
            status[k] = CHANGED
        out[k] = safe
        change[k] = float(np.linalg.norm(safe - u[k]))
    return Outcome(out, change, status)
