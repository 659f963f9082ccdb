"""The per-drone control law, written once.

Every function takes one drone or a stack of drones on leading axes. The swarm engines call
them for all drones at once; the per-agent runtime calls the very same functions for one
drone, with innovations formed from its inbox instead of from the whole graph.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from .controller import (
    augmented_system,
    axis_gain,
    axis_system,
    control,
    controller_riccati,
    expand_axis_gain,
    feedback_gain,
)
from .internal_model import internal_model_rate
from .observer import estimate, observer_care, observer_gain, observer_rates, observer_riccati
from .riccati import ChordCare

#: ``"reference"``: scipy's solver per drone on the full 21x21 equation (the plain path);
#: ``"fast"``: batched Hamiltonian solves, with the exact 3 x (7x7) split when it applies.
RiccatiMethod = Literal["reference", "fast"]


class Rates(NamedTuple):
    """Output of :func:`drone_rates`: the control and the controller-state derivatives."""

    u: np.ndarray  # (..., 3) control input
    alpha_dot: np.ndarray  # (..., phi)
    zeta_dot: np.ndarray  # (..., phi, 3)
    z_dot: np.ndarray  # (..., 3, phi+1)


def _isotropic(M: np.ndarray) -> np.ndarray | None:
    """Scalars ``c`` with ``M = c I3`` for every matrix of the stack, else ``None``."""
    c = M[..., 0, 0]
    return c if np.array_equal(M, c[..., None, None] * np.eye(3)) else None


@dataclass(frozen=True, eq=False)
class GainSolver:
    """Computes ``(L_i, K_i)`` from ``alpha_i`` for fixed nominal parameters.

    ``E_nom, Gamma_nom`` (..., 3, 3), ``kappa`` (...): one drone or a stack. The fast path
    keeps the last solutions to warm-start the next call (:class:`riccati.ChordCare`);
    results do not depend on that history beyond rounding, since every solution is
    iterated to a relative Riccati residual of 1e-13.
    """

    E_nom: np.ndarray
    Gamma_nom: np.ndarray
    kappa: np.ndarray
    method: RiccatiMethod = "fast"
    _observer: ChordCare = field(default_factory=lambda: ChordCare("observer"), repr=False)
    _controller: ChordCare = field(default_factory=lambda: ChordCare("controller"), repr=False)

    def __call__(self, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``L`` (..., phi) and ``K`` (..., 3, 6 + 3(phi+1)) for ``alpha`` (..., phi)."""
        if self.method == "reference":
            L = observer_gain(observer_riccati(alpha, "scipy"))
            Lam, Bbar = controller_riccati(alpha, self.E_nom, self.Gamma_nom, "scipy")
            return L, feedback_gain(Lam, Bbar, self.kappa)
        A_obs, B_obs, Q_obs, R_obs = observer_care(alpha)
        L = observer_gain(self._observer(A_obs, B_obs, Q_obs, R_obs))
        e, g = _isotropic(self.E_nom), _isotropic(self.Gamma_nom)
        if e is not None and g is not None:
            a, b = axis_system(alpha, e, g)
            lam = self._controller(a, b, np.eye(a.shape[-1]), np.eye(1))
            return L, expand_axis_gain(axis_gain(lam, b, self.kappa))
        Abar, Bbar = augmented_system(alpha, self.E_nom, self.Gamma_nom)
        Lam = self._controller(Abar, Bbar, np.eye(Abar.shape[-1]), np.eye(3))
        return L, feedback_gain(Lam, Bbar, self.kappa)


def drone_rates(
    p: np.ndarray,
    v: np.ndarray,
    alpha: np.ndarray,
    zeta: np.ndarray,
    z: np.ndarray,
    alpha_innovation: np.ndarray,
    phat_innovation: np.ndarray,
    L: np.ndarray,
    K: np.ndarray,
    p_formation: np.ndarray,
    mu_alpha: np.ndarray | float,
    mu_zeta: np.ndarray | float,
) -> Rates:
    """The whole per-drone law: control (eq. (18)) and observer/internal-model rates.

    Shapes (leading ``...`` = one drone or a stack): ``p, v, p_formation`` (..., 3),
    ``alpha`` (..., phi), ``zeta`` (..., phi, 3), ``z`` (..., 3, phi+1), ``L`` (..., phi),
    ``K`` (..., 3, 6 + 3(phi+1)); innovations as in :func:`observer.observer_rates`.
    """
    u = control(K, p, v, z)
    alpha_dot, zeta_dot = observer_rates(
        alpha, zeta, L, alpha_innovation, phat_innovation, mu_alpha, mu_zeta
    )
    e_hat = p - estimate(zeta) - p_formation  # ehat_i = p_i - phat_i - p_fi
    z_dot = internal_model_rate(alpha, z, e_hat)
    return Rates(u, alpha_dot, zeta_dot, z_dot)
