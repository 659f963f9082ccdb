"""Uncertain second-order drones ``p' = v, v' = E v + Gamma u`` (paper eq. (3)).

``E = E^o + dE`` and ``Gamma = Gamma^o + dGamma``: the controller only ever sees the nominal
matrices ``E^o, Gamma^o``; the simulated plant uses the true ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ScenarioError
from .assumptions import finite_array, rank_deficient, rank_error


def _stack(name: str, value: object, n: int) -> np.ndarray:
    """A (n, 3, 3) stack from a (3, 3) matrix, a (n, 3, 3) stack, a scalar or n scalars."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(name, f"must be numbers ({exc})") from None
    if arr.ndim == 0:
        arr = np.broadcast_to(arr * np.eye(3), (n, 3, 3))
    elif arr.shape == (n,):
        arr = arr[:, None, None] * np.eye(3)
    elif arr.shape == (3, 3):
        arr = np.broadcast_to(arr, (n, 3, 3))
    if arr.shape != (n, 3, 3):
        raise ScenarioError(
            name,
            f"must be a scalar, a 3x3 matrix, {n} scalars or {n} 3x3 matrices; "
            f"got shape {arr.shape}",
        )
    return finite_array(name, arr, (n, 3, 3))


@dataclass(frozen=True, eq=False)
class Plant:
    """Nominal and true parameters of N drones; every array has shape (N, 3, 3)."""

    E_nom: np.ndarray
    Gamma_nom: np.ndarray
    dE: np.ndarray
    dGamma: np.ndarray

    def __post_init__(self) -> None:
        n = _count(self.E_nom, self.Gamma_nom, self.dE, self.dGamma)
        for name in ("E_nom", "Gamma_nom", "dE", "dGamma"):
            object.__setattr__(self, name, _stack(f"drones.{name}", getattr(self, name), n))
        bad = rank_deficient(self.Gamma_nom)
        if bad:
            raise rank_error(self.Gamma_nom, bad, f"drones.Gamma_nom[{bad[0] - 1}]")

    @property
    def n_drones(self) -> int:
        return int(self.E_nom.shape[0])

    @property
    def E(self) -> np.ndarray:
        """True damping ``E_i = E_i^o + dE_i``, (N, 3, 3)."""
        return self.E_nom + self.dE

    @property
    def Gamma(self) -> np.ndarray:
        """True input gain ``Gamma_i = Gamma_i^o + dGamma_i``, (N, 3, 3)."""
        return self.Gamma_nom + self.dGamma

    def scaled(self, s: float) -> Plant:
        """The same nominal plant with its uncertainty scaled by ``s``."""
        return Plant(self.E_nom, self.Gamma_nom, s * self.dE, s * self.dGamma)

    def permuted(self, perm: np.ndarray) -> Plant:
        return Plant(self.E_nom[perm], self.Gamma_nom[perm], self.dE[perm], self.dGamma[perm])


def _count(*values: object) -> int:
    for v in values:
        arr = np.asarray(v, dtype=object)
        if arr.ndim in (1, 3):
            return int(arr.shape[0])
    return 1


def state_matrices(E: np.ndarray, Gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``A = [[0, I3], [0, E]]`` (..., 6, 6) and ``B = [[0], [Gamma]]`` (..., 6, 3)."""
    batch = E.shape[:-2]
    A = np.zeros((*batch, 6, 6))
    A[..., :3, 3:] = np.eye(3)
    A[..., 3:, 3:] = E
    B = np.zeros((*batch, 6, 3))
    B[..., 3:, :] = Gamma
    return A, B


def plant_rates(
    v: np.ndarray, u: np.ndarray, E: np.ndarray, Gamma: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(p', v') = (v, E v + Gamma u)``; ``v, u`` (..., 3) in m/s and m/s^2 units."""
    return v, np.einsum("...ij,...j->...i", E, v) + np.einsum("...ij,...j->...i", Gamma, u)
