"""What each drone learns of its own dynamics in flight, for its safety filter.

The barrier needs the acceleration a command will give. The nominal model
``a = E^o v + Gamma^o u`` may be far off (the paper's true input gain is twice the nominal
one: a 50 m/s^2 command then misses by 50 m/s^2), and an additive correction measured a
tick late lags every change of the command. So each drone fits, from its own measured
velocities, the error of its nominal model as a linear function of what it knows:

    a - (E^o v + Gamma^o u)  =  Theta^T [v; Gamma^o u; 1]      (Theta: 7 x 3)

by recursive least squares with a random-walk prior (a Kalman filter on ``Theta``: a
model that drifts, as a quadrotor's effective one does, is followed; directions the
flight does not excite stay near the nominal model). The corrected model,
``E = E^o + Theta_v^T``, ``Gamma = (I + Theta_u^T) Gamma^o``, ``d = Theta_1``, is exact for a
linear plant once the flight has excited it, and it is what the filter predicts with.
All drones at once, numpy: O(N) a tick; ``compiled`` runs the same numbers through
:mod:`formflight.kernels.safety_estimate` (one fused loop per drone, over threads).
"""

from __future__ import annotations

import numpy as np

from ..kernels.safety_estimate import estimate_model, estimate_update
from .filter import Over, _serial

#: Prior variance of each parameter (the nominal model's error is of order 1).
PRIOR = 1.0
#: Random-walk variance per tick (how fast the fitted model may drift).
DRIFT = 1e-6
#: Variance of one acceleration measurement, (m/s^2)^2.
NOISE = 1e-6
#: A drone's fitted input gain is used only while its condition number (Frobenius norm:
#: cheap in closed form, within 3x of the 2-norm one) is below this
#: (and its determinant has the nominal one's sign); else the nominal model is.
MAX_CONDITION = 1e3
#: ``need`` of every drone (no mask) for :func:`~formflight.kernels.safety_estimate.estimate_model`
_EVERY = np.zeros(0, dtype=np.bool_)


class ModelEstimate:
    """The fitted model of N drones (``E_nom``, ``G_nom`` (N, 3, 3); ``tick`` s);
    ``compiled``: the kernels' mirror, its drone ranges run by ``over``."""

    def __init__(
        self,
        E_nom: np.ndarray,
        G_nom: np.ndarray,
        tick: float,
        compiled: bool = False,
        over: Over = _serial,
    ) -> None:
        n = E_nom.shape[0]
        self.E_nom = np.ascontiguousarray(E_nom, dtype=float)
        self.G_nom = np.ascontiguousarray(G_nom, dtype=float)
        self.tick, self.compiled, self.over = tick, compiled, over
        self.theta = np.zeros((n, 7, 3))
        self.P = np.broadcast_to(PRIOR * np.eye(7), (n, 7, 7)).copy()
        self.largest_miss = 0.0  # m/s^2: the largest |measured - predicted| of the run
        self._miss = np.zeros(n)
        self._model = (np.empty((n, 3, 3)), np.empty((n, 3, 3)), np.empty((n, 3)))

    def _regressor(self, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        gu = np.einsum("nij,nj->ni", self.G_nom, u)
        return np.concatenate([v, gu, np.ones((v.shape[0], 1))], axis=1)

    def update(self, v_now: np.ndarray, v_before: np.ndarray, u_before: np.ndarray) -> None:
        """One tick's measurement: velocities ``v_before -> v_now`` (N, 3) under the
        applied command ``u_before`` (N, 3)."""
        if self.compiled:
            vn, vb, ub = (np.ascontiguousarray(x, dtype=float) for x in (v_now, v_before, u_before))

            def work(lo: int, hi: int) -> None:
                estimate_update(self.theta, self.P, vn, vb, ub, self.E_nom, self.G_nom,
                                self.tick, DRIFT, NOISE, self._miss, lo, hi)  # fmt: skip

            self.over(work, self.theta.shape[0])
            self.largest_miss = max(self.largest_miss, float(self._miss.max(initial=0.0)))
            return
        phi = self._regressor(v_before, u_before)  # (N, 7)
        nominal = np.einsum("nij,nj->ni", self.E_nom, v_before) + phi[:, 3:6]
        y = (v_now - v_before) / self.tick - nominal  # (N, 3) the nominal model's error
        miss = y - np.einsum("nk,nka->na", phi, self.theta)
        self.largest_miss = max(self.largest_miss, float(np.linalg.norm(miss, axis=1).max()))
        P = self.P + DRIFT * np.eye(7)
        Pphi = np.einsum("nij,nj->ni", P, phi)
        gain = Pphi / (NOISE + np.einsum("ni,ni->n", phi, Pphi))[:, None]
        self.theta += np.einsum("nk,na->nka", gain, miss)
        self.P = P - np.einsum("ni,nj->nij", gain, Pphi)

    def model(self, need: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(E, G, d)`` (N, 3, 3), (N, 3, 3), (N, 3): the fitted ``a = E v + G u + d``
        (compiled: arrays this estimate reuses, valid until its next call, and with
        ``need`` (N,) bool only those drones' entries are formed)."""
        if self.compiled:
            E, G, d = self._model
            mask = _EVERY if need is None else np.ascontiguousarray(need, dtype=np.bool_)

            def work(lo: int, hi: int) -> None:
                estimate_model(
                    self.theta, self.E_nom, self.G_nom, MAX_CONDITION, E, G, d, lo, hi, mask
                )

            self.over(work, self.theta.shape[0])
            return self._model
        tv, tu, t1 = self.theta[:, 0:3], self.theta[:, 3:6], self.theta[:, 6]
        E = self.E_nom + np.swapaxes(tv, 1, 2)
        G = self.G_nom + np.einsum("nji,njk->nik", tu, self.G_nom)
        ok = np.linalg.cond(G, "fro") < MAX_CONDITION
        ok &= np.sign(np.linalg.det(G)) == np.sign(np.linalg.det(self.G_nom))
        G = np.where(ok[:, None, None], G, self.G_nom)
        return np.ascontiguousarray(E), np.ascontiguousarray(G), np.ascontiguousarray(t1)
