"""The barrier against neighbours whose states arrive over lossy, late links.

With a ``[network]`` table a drone knows another's position and velocity only as they were
when its last message was sent, ``n`` ticks ago. What it can be sure of is how far the
other's stopping segment can have moved since: per tick, under any acceleration ``|a| <=
A`` (``neighbour_accel``) from a speed ``|v| <= V``, the new segment lies within

    Delta(V) = (A + b) dt (1.5 dt + (V + (A + b) dt) / b)

of the old one (its start moves by at most ``(A + b) dt^2 / 2`` from where braking would
take it, which is on the old segment, its end by ``Delta`` from braking's end, which is
inside it, and a segment lies within the larger of its ends' distances of a convex set).
Over the ``n`` ticks of the data's age and the coming tick the other's segment stays
within ``rho = (n + 1) Delta(|v_received| + A (n + 1) dt)`` of the received one
(:func:`stale_reach`).

The drone then takes the **whole** pair: the plane through its own closest point to the
received segment, normal to the gap ``D`` between them, moved toward the other by ``eps =
gain dt (D - R - rho)`` (:func:`sensed_planes`). Its next segment keeps that side; the
other's stays within ``rho`` of the received segment, which lies behind the plane through
its own closest point: the two are at least ``D - eps - rho >= R`` apart, whatever the
other does within ``A`` (its own rules included). Braking keeps the side while ``D >= R +
rho``; a pair closer than that in a drone's data makes its rules infeasible (the
fallback, counted). Without a ``[network]`` table the drones sense each other's states
as they are and share each pair's barrier half and half (:mod:`.barrier`).
"""

from __future__ import annotations

import numpy as np

from .barrier import BarrierParams, segment_gaps, stops


def stale_reach(age: np.ndarray, v_received: np.ndarray, prm: BarrierParams) -> np.ndarray:
    """m (C,): how far the stopping segments of neighbours whose states (velocities
    ``v_received`` (C, 3)) are ``age`` (C,) ticks old can be from the received ones by
    the end of the coming tick."""
    dt, b, A = prm.tick, prm.braking, prm.neighbour_accel
    ticks = np.asarray(age, dtype=float) + 1.0
    speed = np.linalg.norm(v_received, axis=-1) + A * ticks * dt
    D = A + b
    return np.asarray(ticks * D * dt * (1.5 * dt + (speed + D * dt) / b))


def sensed_planes(
    p: np.ndarray,
    v: np.ndarray,
    receiver: np.ndarray,
    qp: np.ndarray,
    qv: np.ndarray,
    rho: np.ndarray,
    prm: BarrierParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(drone (K,), m (K, 3), L (K,))``: the half-space ``m . x >= L`` each receiver's
    next segment must keep against each received neighbour within the sensing radius
    (``receiver`` (C,) drone indices, ``qp``, ``qv`` (C, 3) the received states, NaN where
    none arrived yet, ``rho`` (C,) m their :func:`stale_reach`); the drone takes the whole
    pair (the numbers of ``kernels.safety.pair_plane`` with ``share = 1``)."""
    near = np.linalg.norm(qp - p[receiver], axis=1) <= prm.sensing  # (NaN: not)
    i, qp, qv, rho = receiver[near], qp[near], qv[near], rho[near]
    sc = prm.scale
    ci, _, n, D = segment_gaps(
        p[i] * sc, stops(p[i], v[i], prm) * sc, qp * sc, stops(qp, qv, prm) * sc
    )
    eps = prm.gain * prm.tick * (D - prm.radius - rho - prm.buffer)
    return i, n * sc, np.einsum("ij,ij->i", n, ci) - eps
