"""The least-distance problems of the safety filter, plain numpy and scipy: the command
closest to the law's that keeps a drone's half-spaces and its actuator limit (Lawson &
Hanson's least-distance programming through scipy's NNLS; the norm limit by tangent cuts
of its ball) and the relaxed fallback where none does. The reference
:mod:`formflight.kernels.safety` mirrors."""

from __future__ import annotations

import numpy as np

#: At most so many tangent cuts of the norm limit's ball per drone and tick; a point still
#: beyond the ball after them is scaled onto it (by a fraction that the cuts make small).
NORM_CUTS = 16
#: A solution is within the limit when ``|u| <= u_max (1 + LIMIT_RTOL)``.
LIMIT_RTOL = 1e-6
#: A least-distance solution keeps a half-space ``a . u <= r`` when
#: ``a . u - r <= FEASIBLE_TOL (1 + |r| + |a||u|)`` (rows are unit vectors).
FEASIBLE_TOL = 1e-9
#: The least-distance problem is infeasible when the NNLS residual's last component is
#: within this of 0 (it is -1 at lambda = 0 and reaches 0 only for an infeasible problem).
INFEASIBLE_TOL = 1e-12

#: Bisection steps of :func:`relaxed` (its slack to a 2^-RELAX_STEPS fraction).
RELAX_STEPS = 30


def least_distance(u0: np.ndarray, a: np.ndarray, r: np.ndarray) -> np.ndarray | None:
    """The ``u`` closest to ``u0`` (3,) with ``a u <= r`` (``a`` (m, 3) unit rows), or None
    when no ``u`` keeps them all: Lawson and Hanson's least-distance programming through
    scipy's NNLS."""
    h = a @ u0 - r  # x = u - u0: min |x| subject to -a x >= h
    if not (h > 0.0).any():
        return u0.copy()
    E = np.vstack([-a.T, h[None, :]])
    f = np.array([0.0, 0.0, 0.0, 1.0])
    from scipy.optimize import nnls  # 0.2 s of imports: only for a filtered run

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


def solve_drone(
    u0: np.ndarray, a: np.ndarray, r: np.ndarray, u_max: float, norm_limit: bool
) -> np.ndarray | None:
    """The command closest to ``u0`` (3,) that keeps the half-spaces ``a u <= r`` and the
    limit (None: none does). The norm limit is met by at most :data:`NORM_CUTS` tangent cuts
    of its ball at the solution found so far (a point within ``LIMIT_RTOL`` of the ball
    goes onto it: closer cuts would be nearly parallel to each other)."""
    if np.isfinite(u_max) and not norm_limit:
        la, lr = limit_rows(u_max)
        a, r = np.vstack([a, la]), np.concatenate([r, lr])
    for _ in range(NORM_CUTS + 1):
        u = least_distance(u0, a, r)
        if u is None or not (norm_limit and np.isfinite(u_max)):
            return u
        m = float(np.linalg.norm(u))
        if m <= u_max * (1.0 + LIMIT_RTOL):
            return u if m <= u_max else np.asarray(u * (u_max / m))
        a, r = np.vstack([a, u / m]), np.append(r, u_max)
    assert u is not None
    return np.asarray(u * (u_max / m))  # (the last cut's point, onto the ball)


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
