"""One interface to the safety filter of a run: the numpy reference or the compiled mirror,
chosen once (as the gains are: ``riccati = "reference"`` picks the reference).

The compiled filter keeps, between ticks, each drone's candidates: the drones within the
sensing radius plus a skin (:data:`SKIN` of it) when the lists were made. It makes them
again only once some drone has moved more than 0.45 of the skin from the swarm's
mean motion since (a pair's distance then changed by at most 0.9 of the skin: every pair
within the sensing radius now is among the candidates), so a tick costs a pass over the
candidates instead of a search of the grid; which drones a drone senses is unchanged.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..kernels.safety import filter_range, moved_apart, needs_model, sensed_neighbours
from .barrier import BarrierParams, Outcome, filter_commands
from .stale import sensed_planes

#: ``over(work, n)`` runs ``work(lo, hi)`` over disjoint ranges covering ``0 .. n`` (threads).
Over = Callable[[Callable[[int, int], None], int], None]


#: The candidates' skin as a share of the sensing radius.
SKIN = 0.5


def _serial(work: Callable[[int, int], None], n: int) -> None:
    work(0, n)


class SafetyFilter:
    """The barrier filter of one run over N drones (:mod:`formflight.safety.barrier`).

    :meth:`apply` turns the law's commands into the ones to apply from the states the
    drones sense; ``compiled`` picks :mod:`formflight.kernels.safety` (the same numbers to
    the least-distance solver's accuracy) over the numpy and scipy reference.
    """

    def __init__(self, params: BarrierParams, compiled: bool = True) -> None:
        self.params = params
        self.compiled = compiled
        self._prm = params.vector()
        self._made_at: np.ndarray | None = None  # positions when the candidates were made
        self._candidates = (np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64))
        self.rebuilds = 0  # how often they were made

    def candidates(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each drone's candidates ``(start (N+1,), nbr)`` for positions ``p`` (N, 3): drone
        ``i``'s are ``nbr[start[i]:start[i+1]]`` (0-based, ascending), a superset of the
        drones within the sensing radius; valid until the next call."""
        skin = SKIN * self.params.sensing
        ref = self._made_at
        if ref is None or ref.shape != p.shape or not moved_apart(p, ref) <= 0.45 * skin:
            self._candidates = sensed_neighbours(p, self.params.sensing + skin)
            self._made_at = p.copy()
            self.rebuilds += 1
        return self._candidates

    def needs(self, p: np.ndarray, linked: bool, over: Over = _serial) -> np.ndarray:
        """(N,) bool: the drones whose compiled filter reads their model at positions ``p``
        (N, 3) (``linked``: with received states): those with a candidate within the
        sensing radius, or all with a speed barrier or over links; the others keep the
        law's command whatever their model (:func:`~formflight.kernels.safety.needs_model`)."""
        pc = np.ascontiguousarray(p, dtype=float)
        start, nbr = self.candidates(pc)
        need = np.empty(pc.shape[0], dtype=np.bool_)
        always = linked or bool(np.isfinite(self.params.speed_limit))
        sensing = self.params.sensing
        over(lambda lo, hi: needs_model(pc, start, nbr, sensing, always, need, lo, hi), pc.shape[0])
        return need

    def apply(
        self,
        p: np.ndarray,
        v: np.ndarray,
        u: np.ndarray,
        model: tuple[np.ndarray, np.ndarray, np.ndarray],
        over: Over = _serial,
        received: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> Outcome:
        """The commands to apply (N, 3) m/s^2, how much each changed (N,) m/s^2 and each
        drone's status (N,) (``barrier.KEPT``, ``CHANGED``, ``FALLBACK``, ``PULLED``), from
        the law's ``u``, the sensed positions ``p`` and velocities ``v`` and each drone's
        model ``(E, G, d)`` (``a = E v + G u + d``; :class:`~.estimate.ModelEstimate`).
        ``received``: the neighbours' states as the links delivered them, ``(qp, qv, rho)``
        (C, 3), (C, 3), (C,) aligned with :meth:`candidates` at ``p`` (NaN where nothing
        arrived; ``rho``: :func:`~.stale.stale_reach`), each drone then taking the whole
        pair (:mod:`.stale`) and braking where no command keeps its rules; else the drones
        sense each other as they are."""
        n = p.shape[0]
        pc, vc, uc = (np.ascontiguousarray(x, dtype=float) for x in (p, v, u))
        if not self.compiled:
            planes = None
            if received is not None:
                receiver = np.repeat(np.arange(n), np.diff(self.candidates(pc)[0]))
                planes = sensed_planes(pc, vc, receiver, *received, self.params)
            return filter_commands(p, v, u, self.params, model, planes, received is not None)
        start, nbr = self.candidates(pc)
        E, G, d = (np.ascontiguousarray(x, dtype=float) for x in model)
        linked = received is not None
        if received is None:
            qp = qv = np.zeros((0, 3))
            qr = np.zeros(0)
        else:
            qp, qv, qr = (np.ascontiguousarray(x, dtype=float) for x in received)
        out = np.empty((n, 3))
        change = np.empty(n)
        status = np.empty(n, dtype=np.int64)
        prm = self.params

        def work(lo: int, hi: int) -> None:
            filter_range(
                pc, vc, uc, d, start, nbr, prm.sensing, E, G, prm.u_max,
                prm.norm_limit, self._prm, out, change, status, lo, hi, linked, qp, qv, qr,
            )  # fmt: skip

        over(work, n)
        return Outcome(out, change, status)
