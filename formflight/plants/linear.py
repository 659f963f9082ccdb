"""The paper's drones ``p' = v, v' = E v + Gamma u`` as a plant stepped outside the kernels.

The compiled sampled tick integrates these drones itself (their exact zero-order hold);
this mirror of it runs when the command must first pass the actuator limits, and in the
swarm's plant process.
"""

from __future__ import annotations

import numpy as np

from ..core.plant import Plant, state_matrices
from ..core.zoh import zoh
from .limits import Actuation


class LinearPlant:
    """Exact one-period steps of the true double integrators, the command clipped first."""

    def __init__(self, plant: Plant, actuation: Actuation, control_dt: float) -> None:
        A, B = state_matrices(plant.E, plant.Gamma)
        self.Phi, self.Gam = zoh(A, B, control_dt)  # (N, 6, 6), (N, 6, 3)
        self.actuation = actuation
        n = plant.n_drones
        self.saturated_steps = np.zeros(n, dtype=np.int64)
        self.steps = 0

    def advance(self, t: float, p: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``p, v`` (N, 3) one period on under ``u`` (N, 3) held (clipped to the limits),
        in place; returns (N,) bool, the drones whose command was clipped."""
        u_applied, clipped = self.actuation.saturate(u)
        x = np.concatenate([p, v], axis=1)
        x = np.einsum("nij,nj->ni", self.Phi, x) + np.einsum("nij,nj->ni", self.Gam, u_applied)
        p[:], v[:] = x[:, :3], x[:, 3:]
        self.saturated_steps += clipped
        self.steps += 1
        return clipped

    def sample(self) -> dict[str, np.ndarray]:
        """Nothing beyond ``p, v``: a double integrator has no other state."""
        return {}

    @property
    def saturation_fraction(self) -> np.ndarray:
        """(N,) fraction of controller periods on which a drone's command was clipped."""
        return self.saturated_steps / max(self.steps, 1)
