"""One interface to the safety filter of a run: the numpy reference or the compiled mirror,
chosen once (as the gains are: ``riccati = "reference"`` picks the reference)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..kernels.safety import filter_range, sensed_neighbours
from .barrier import BarrierParams, Outcome, filter_commands

#: ``over(work, n)`` runs ``work(lo, hi)`` over disjoint ranges covering ``0 .. n`` (threads).
Over = Callable[[Callable[[int, int], None], int], None]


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

    def apply(
        self,
        p: np.ndarray,
        v: np.ndarray,
        u: np.ndarray,
        model: tuple[np.ndarray, np.ndarray, np.ndarray],
        over: Over = _serial,
    ) -> Outcome:
        """The commands to apply (N, 3) m/s^2, how much each changed (N,) m/s^2 and each
        drone's status (N,) (``barrier.KEPT``, ``CHANGED``, ``FALLBACK``, ``PULLED``), from
        the law's ``u``, the sensed positions ``p`` and velocities ``v`` and each drone's
        model ``(E, G, d)`` (``a = E v + G u + d``; :class:`~.estimate.ModelEstimate`)."""
        if not self.compiled:
            return filter_commands(p, v, u, self.params, model)
        n = p.shape[0]
        pc, vc, uc = (np.ascontiguousarray(x, dtype=float) for x in (p, v, u))
        E, G, d = (np.ascontiguousarray(x, dtype=float) for x in model)
        start, nbr = sensed_neighbours(pc, self.params.sensing)
        out = np.empty((n, 3))
        change = np.empty(n)
        status = np.empty(n, dtype=np.int64)
        prm = self.params

        def work(lo: int, hi: int) -> None:
            filter_range(
                pc, vc, uc, d, start, nbr, E, G, prm.u_max,
                prm.norm_limit, self._prm, out, change, status, lo, hi,
            )  # fmt: skip

        over(work, n)
        return Outcome(out, change, status)
