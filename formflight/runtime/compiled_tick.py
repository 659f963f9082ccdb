"""One drone's tick on the compiled backend, allocating nothing: :func:`kernels.drone_step`.

:class:`CompiledTick` holds the one-row stacks the kernel works in, allocated once per
drone (and again only when its in-neighbour count or weights change with a switching
graph): row 0 is the drone's own state, rows ``1..k`` what it heard from its ``k``
in-neighbours, a one-row CSR graph with the weights. A tick copies the drone's measured
state and what it heard into them, makes one call of the kernel bound to these argument
types (:func:`kernels.bind`: no type dispatch), and leaves the controller state advanced
in the views :attr:`alpha`, :attr:`zeta`, :attr:`z` (row 0). The arithmetic is the sampled
swarm engine's own (``kernels.swarm`` runs the same :func:`kernels.drone._innovations` and
:func:`kernels.drone.tick_row` on every row).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..core.law import ControllerModel
from ..kernels import DroneLaw, Neighbours, bind
from ..kernels._args import DroneRows, LawRows
from ..kernels.drone import drone_step


class CompiledTick:
    """Working arrays of one drone with ``k`` in-neighbours, ``phi`` leader modes.

    ``weights`` (k,) the ``a_ij`` in the drone's neighbour order; ``law`` its parameters
    (its ``formation`` (3,) float64 array is read in place at every tick).
    """

    def __init__(self, phi: int, weights: np.ndarray, law: DroneLaw) -> None:
        k = int(np.size(weights))
        m = 2 * phi + 1
        n = 6 + 3 * (phi + 1)
        self.phi, self.k = phi, k
        self.rows = DroneRows(
            np.zeros((1 + k, 3)),
            np.zeros((1 + k, 3)),
            np.zeros((1 + k, phi)),
            np.zeros((1 + k, phi, 3)),
            np.zeros((1 + k, 3, phi + 1)),
        )
        self.graph = Neighbours(
            np.array([0, k], dtype=np.int64),
            np.arange(1, k + 1, dtype=np.int64),
            np.array(weights, dtype=float).reshape(k),
            np.zeros(1),
        )
        self.alpha0, self.p0 = np.zeros(phi), np.zeros(3)
        self.law = LawRows(
            np.array([law.degree], dtype=float),
            np.array([law.mu_alpha], dtype=float),
            np.array([law.mu_zeta], dtype=float),
            # a view: a show moves the drone's slot in place (``DroneAgent.formation``)
            np.asarray(law.formation).reshape(1, 3),
        )
        self.Phi, self.Gam, self.K = np.zeros((1, m, m)), np.zeros((1, m, 2)), np.zeros((1, 3, n))
        self.u, self.ia, self.ip = np.zeros((1, 3)), np.zeros((1, phi)), np.zeros((1, 3))
        self.scratch = np.zeros((m + 2, 3))
        #: the drone's controller state: views of row 0, advanced in place by each tick
        self.alpha, self.zeta, self.z = self.rows.alpha[0], self.rows.zeta[0], self.rows.z[0]
        self._model: ControllerModel | None = None
        self._kernel: Callable[..., None] = bind(drone_step, *self._args(0.01))

    def _args(self, dt: float) -> tuple[object, ...]:
        return (
            self.Phi, self.Gam, self.K, self.rows, self.graph, self.alpha0, self.p0,
            self.law, dt, self.u, self.ia, self.ip, self.scratch,
        )  # fmt: skip

    def set_law(self, weights: np.ndarray, degree: float) -> None:
        """New weights ``a_ij`` (k,) and degree ``d_i`` (a switching graph)."""
        self.graph.w[:] = weights
        self.law.degree[0] = degree

    def use(self, model: ControllerModel) -> None:
        """``model``'s gains and discretisation into the one-row stacks the kernel reads."""
        self.Phi[0], self.Gam[0], self.K[0] = model.Phi, model.Gam, model.K
        self._model = model

    def load(self, alpha: np.ndarray, zeta: np.ndarray, z: np.ndarray) -> None:
        """Set the controller state (row 0) to ``alpha`` (phi,), ``zeta`` (phi, 3), ``z``."""
        self.alpha[:], self.zeta[:], self.z[:] = alpha, zeta, z

    def tick(
        self,
        model: ControllerModel,
        p: np.ndarray,
        v: np.ndarray,
        heard: list[tuple[np.ndarray, np.ndarray] | None],
        leader: tuple[float, np.ndarray, np.ndarray] | None,
        dt: float,
    ) -> np.ndarray:
        """One period ``dt`` from the measured ``p, v`` (3,) with ``model``'s gains.

        ``heard``: per in-neighbour ``(alpha_j, phat_j)``, or None (nothing heard: the
        drone's own values, a zero term); ``leader``: ``(a_i0, alpha_0, p_0)`` or None.
        Returns the command ``u`` (3,) (a view, overwritten by the next tick).
        """
        if model is not self._model:  # a refresh (or a new period): the one-row stacks
            self.use(model)
        rows = self.rows
        rows.p[0], rows.v[0] = p, v
        alpha, phat = rows.alpha, rows.zeta
        for r, h in enumerate(heard, start=1):
            if h is None:
                alpha[r], phat[r, 0] = alpha[0], phat[0, 0]
            else:
                alpha[r], phat[r, 0] = h
        if leader is None:
            self.graph.lead_w[0] = 0.0
        else:
            self.graph.lead_w[0], self.alpha0[:], self.p0[:] = leader
        self._kernel(
            self.Phi, self.Gam, self.K, rows, self.graph, self.alpha0, self.p0,
            self.law, dt, self.u, self.ia, self.ip, self.scratch,
        )  # fmt: skip
        return self.u[0]
