"""The barrier filter of ONE drone, from its own state and the states of the drones it
senses: what a drone process of ``formflight swarm`` runs (the sampled engine runs every
drone at once through :class:`~.filter.SafetyFilter`).

The maths is not written again: the compiled path calls
:func:`formflight.kernels.safety.filter_range` on a local swarm -- the drone and its sensed
neighbours, in ascending drone number as in the whole swarm, so that each pair's plane is
formed with the lower-numbered drone first exactly as there -- with one CSR row (the
drone's) and ``lo, hi`` the drone's place in it: with the neighbours in ascending order
(the plant's grid search gives them so, as the engine's candidates are) and the same
inputs, the command is the engine's bit for bit. The reference path (``riccati =
"reference"``) forms the drone's planes with :func:`.barrier.pair_planes` and solves them
with :func:`.barrier.filter_drone`, the numpy reference's own per-drone step (the same
numbers up to the order of the planes, which the engine's k-d tree sets).
"""

from __future__ import annotations

import numpy as np

from ..kernels.safety import FALLBACK, filter_range
from .barrier import BarrierParams, Drone, braking, filter_drone, pair_planes
from .ldp import within

#: One drone's model ``(E (3, 3), G (3, 3), d (3,))``: ``a = E v + G u + d`` (m/s^2).
Model = tuple[np.ndarray, np.ndarray, np.ndarray]

_EMPTY3 = np.zeros((0, 3))
_EMPTY = np.zeros(0)


class DroneFilter:
    """Drone ``index`` (0-based) of a run's barrier filter ``params`` (resolved over all N
    drones: the braking, radii and limits every drone assumes are the run's);
    ``compiled``: the kernels' path (else the numpy reference)."""

    def __init__(self, params: BarrierParams, index: int, compiled: bool = True) -> None:
        if not 0 <= index < params.u_max.shape[0]:
            raise ValueError(f"drone index {index} out of range 0..{params.u_max.shape[0] - 1}")
        self.params = params
        self.index = index
        self.compiled = compiled
        self.u_max = float(params.u_max[index])  # m/s^2, inf: none
        self._prm = params.vector()
        #: the reference path's parameters with this drone's limit alone (its row 0)
        self._own = BarrierParams(
            params.radius, params.sensing, params.gain, params.braking, params.stretch,
            params.margin, params.E_nom[index : index + 1], params.G_nom[index : index + 1],
            np.array([self.u_max]), params.norm_limit, params.tick, params.speed_limit,
            params.neighbour_accel,
        )  # fmt: skip

    def apply(
        self,
        p: np.ndarray,
        v: np.ndarray,
        u: np.ndarray,
        numbers: np.ndarray,
        qp: np.ndarray,
        qv: np.ndarray,
        model: Model,
    ) -> tuple[np.ndarray, float, int]:
        """``(u_applied (3,) m/s^2, |u_applied - u| m/s^2, status)`` from the drone's own
        position ``p`` (3,) m, velocity ``v`` (3,) m/s, the law's command ``u`` (3,) and
        the drones it senses: ``numbers`` (M,) 0-based, ascending, not :attr:`index`, at
        ``qp`` (M, 3) m moving at ``qv`` (M, 3) m/s (only those within the sensing radius
        count); ``model``: its own (:class:`~.estimate.ModelEstimate` of one drone).
        ``status``: ``barrier.KEPT``, ``CHANGED``, ``FALLBACK`` or ``PULLED``."""
        numbers = np.asarray(numbers, dtype=np.int64)
        if numbers.size and not (np.diff(numbers) > 0).all():
            raise ValueError("the sensed drones must be in ascending order")
        if (numbers == self.index).any():
            raise ValueError("a drone does not sense itself")
        if self.compiled:
            return self._compiled(p, v, u, numbers, qp, qv, model)
        return self._reference(p, v, u, numbers, qp, qv, model)

    def _local(
        self, p: np.ndarray, v: np.ndarray, numbers: np.ndarray, qp: np.ndarray, qv: np.ndarray
    ) -> tuple[int, np.ndarray, np.ndarray]:
        """The drone's place ``k`` among its neighbours by number, and the local swarm's
        positions and velocities (M + 1, 3) in that order."""
        k = int(np.searchsorted(numbers, self.index))
        m = numbers.size
        P, V = np.empty((m + 1, 3)), np.empty((m + 1, 3))
        P[:k], P[k], P[k + 1 :] = qp[:k], p, qp[k:]
        V[:k], V[k], V[k + 1 :] = qv[:k], v, qv[k:]
        return k, P, V

    def _compiled(
        self,
        p: np.ndarray,
        v: np.ndarray,
        u: np.ndarray,
        numbers: np.ndarray,
        qp: np.ndarray,
        qv: np.ndarray,
        model: Model,
    ) -> tuple[np.ndarray, float, int]:
        k, P, V = self._local(p, v, numbers, qp, qv)
        m1 = P.shape[0]
        U, D = np.zeros((m1, 3)), np.zeros((m1, 3))
        E, G = np.zeros((m1, 3, 3)), np.zeros((m1, 3, 3))
        U[k], D[k], E[k], G[k] = u, model[2], model[0], model[1]
        lim = np.full(m1, np.inf)
        lim[k] = self.u_max
        start = np.zeros(m1 + 1, dtype=np.int64)
        start[k + 1 :] = m1 - 1  # one row: the drone's, its neighbours all the others
        nbr = np.concatenate([np.arange(k), np.arange(k + 1, m1)]).astype(np.int64)
        out, change = np.zeros((m1, 3)), np.zeros(m1)
        status = np.zeros(m1, dtype=np.int64)
        prm = self.params
        filter_range(
            P, V, U, D, start, nbr, prm.sensing, E, G, lim, prm.norm_limit, self._prm,
            out, change, status, k, k + 1, False, _EMPTY3, _EMPTY3, _EMPTY,
        )  # fmt: skip
        return out[k].copy(), float(change[k]), int(status[k])

    def _reference(
        self,
        p: np.ndarray,
        v: np.ndarray,
        u: np.ndarray,
        numbers: np.ndarray,
        qp: np.ndarray,
        qv: np.ndarray,
        model: Model,
    ) -> tuple[np.ndarray, float, int]:
        k, P, V = self._local(p, v, numbers, qp, qv)
        others = np.concatenate([np.arange(k), np.arange(k + 1, P.shape[0])]).astype(np.int64)
        near = np.einsum("ij,ij->i", P[others] - P[k], P[others] - P[k])
        others = others[near <= self.params.sensing**2]
        # the pairs as the engine orders a drone's planes: those it is first in, then last
        after, before = others[others > k], others[others < k]
        pairs = np.concatenate(
            [
                np.stack([np.full(after.size, k), after], 1),
                np.stack([before, np.full(before.size, k)], 1),
            ]
        ).reshape(-1, 2)
        drone, mm, L = pair_planes(P, V, pairs, self.params)
        own = drone == k
        mm, L = mm[own], L[own] - mm[own] @ P[k]
        E, G, d = model
        dr = Drone(np.zeros(3), V[k], E @ V[k] + d, G, mm, L)
        safe, status = filter_drone(dr, np.asarray(u, dtype=float), 0, self._own)
        return np.asarray(safe, dtype=float), float(np.linalg.norm(safe - u)), int(status)

    def brake(self, v: np.ndarray, u: np.ndarray, model: Model) -> tuple[np.ndarray, float, int]:
        """The fallback where the drone does not know what it senses (its sensed message
        of the tick is missing): brake at the barrier's ``b`` along its velocity ``v`` (3,)
        m/s, within its limit -- the command that keeps every one of its half-spaces at
        once, whatever they are. ``(u_applied (3,), |u_applied - u|, FALLBACK)``."""
        E, G, d = model
        v = np.asarray(v, dtype=float)
        wanted = braking(v, self.params) - (E @ v + d)
        safe = within(np.linalg.solve(G, wanted), self.u_max, self.params.norm_limit)
        return np.asarray(safe, dtype=float), float(np.linalg.norm(safe - u)), FALLBACK
