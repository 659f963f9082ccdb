"""The per-drone control law, written once.

Every function takes one drone or a stack of drones on leading axes. The swarm engines call
them for all drones at once; the per-agent runtime calls the very same functions for one
drone, with innovations formed from its inbox instead of from the whole graph.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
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
from .discrete import zoh
from .errors import RiccatiError
from .internal_model import internal_model_matrix, internal_model_rate
from .observer import (
    estimate,
    observer_care,
    observer_gain,
    observer_matrix,
    observer_rates,
    observer_riccati,
)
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

    ``E_nom, Gamma_nom`` (N, 3, 3) and ``kappa`` (N,) for N drones (or (3, 3) and () for
    one). The fast path keeps the last solutions to warm-start the next call
    (:class:`riccati.ChordCare`); results do not depend on that history beyond rounding,
    since every solution is iterated to a relative Riccati residual of 1e-13.
    """

    E_nom: np.ndarray
    Gamma_nom: np.ndarray
    kappa: np.ndarray
    method: RiccatiMethod = "fast"
    _observer: ChordCare = field(default_factory=lambda: ChordCare("observer"), repr=False)
    _controller: ChordCare = field(default_factory=lambda: ChordCare("controller"), repr=False)

    @cached_property
    def _scalars(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(e_i, gamma_i)`` when every ``E_i^o = e_i I3`` and ``Gamma_i^o = gamma_i I3``."""
        e, g = _isotropic(np.asarray(self.E_nom)), _isotropic(np.asarray(self.Gamma_nom))
        return None if e is None or g is None else (e, g)

    def __call__(
        self, alpha: np.ndarray, index: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``L`` (..., phi) and ``K`` (..., 3, 6 + 3(phi+1)) for ``alpha`` (..., phi).

        ``alpha``'s leading shape is that of the parameters (or ends with it); with
        ``index`` (M,), ``alpha`` (M, phi) holds only the drones ``index``.
        """
        lead, phi = alpha.shape[:-1], alpha.shape[-1]

        def per_drone(x: np.ndarray, tail: tuple[int, ...]) -> np.ndarray:
            x = np.asarray(x, dtype=float)
            if index is not None:
                return x[index].reshape(-1, *tail)
            return np.broadcast_to(x, (*lead, *tail)).reshape(-1, *tail)

        a = alpha.reshape(-1, phi)
        kappa = per_drone(self.kappa, ())
        if self.method == "reference":
            E, G = per_drone(self.E_nom, (3, 3)), per_drone(self.Gamma_nom, (3, 3))
            try:
                L = observer_gain(observer_riccati(a, "scipy"))
                Lam, Bbar = controller_riccati(a, E, G, "scipy")
            except RiccatiError as exc:  # report the drone, not the position in the stack
                at = exc.index[0] if index is None else int(index[exc.index[0]])
                raise RiccatiError(str(exc), (at,)) from None
            K = feedback_gain(Lam, Bbar, kappa)
        else:
            size = None if index is None else int(np.asarray(self.kappa).reshape(-1).size)
            A_obs, B_obs, Q_obs, R_obs = observer_care(a)
            L = observer_gain(self._observer(A_obs, B_obs, Q_obs, R_obs, index, size))
            if self._scalars is not None:
                e, g = (per_drone(x, ()) for x in self._scalars)
                ax, bx = axis_system(a, e, g)
                lam = self._controller(ax, bx, np.eye(ax.shape[-1]), np.eye(1), index, size)
                K = expand_axis_gain(axis_gain(lam, bx, kappa))
            else:
                E, G = per_drone(self.E_nom, (3, 3)), per_drone(self.Gamma_nom, (3, 3))
                Abar, Bbar = augmented_system(a, E, G)
                Lam = self._controller(Abar, Bbar, np.eye(Abar.shape[-1]), np.eye(3), index, size)
                K = feedback_gain(Lam, Bbar, kappa)
        return L.reshape(*lead, phi), K.reshape(*lead, *K.shape[-2:])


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


class ControllerModel(NamedTuple):
    """One controller period of the per-drone law, frozen at ``alpha`` (sampled-data mode).

    Per axis ``a`` the controller state ``s_a = (zeta[:, a], z[a, :])`` (m = 2 phi + 1)
    moves as ``s_a+ = Phi s_a + Gam (c_a, w_a)`` over one period with the inputs held:
    ``c = sum_j a_ij phat_j + a_i0 p0`` (what the neighbours said) and ``w = p_i - p_fi``
    (the measured position).
    """

    alpha: np.ndarray  # (..., phi) alpha the model was formed at
    L: np.ndarray  # (..., phi)
    K: np.ndarray  # (..., 3, 6 + 3(phi+1))
    Phi: np.ndarray  # (..., m, m)
    Gam: np.ndarray  # (..., m, 2)


def controller_model(
    alpha: np.ndarray,
    L: np.ndarray,
    K: np.ndarray,
    degree: np.ndarray | float,
    mu_zeta: np.ndarray | float,
    dt: float,
) -> ControllerModel:
    """Exact zero-order-hold discretisation of the observer and internal model of each drone.

    With ``d_i = sum_j a_ij + a_i0`` (``degree``) and the neighbours' values held, the
    continuous law of :func:`drone_rates` reads, per axis,
    ``zeta_a' = (S_i - mu_z d_i L_i e_1^T) zeta_a + mu_z L_i c_a`` and
    ``z_a' = g_i1 z_a - e_{phi+1} e_1^T zeta_a + e_{phi+1} w_a``.
    """
    phi = alpha.shape[-1]
    m = 2 * phi + 1
    lead = alpha.shape[:-1]
    d = np.broadcast_to(np.asarray(degree, dtype=float), lead)
    mz = np.broadcast_to(np.asarray(mu_zeta, dtype=float), lead)
    F = np.zeros((*lead, m, m))
    F[..., :phi, :phi] = observer_matrix(alpha)
    F[..., :phi, 0] -= (mz * d)[..., None] * L
    F[..., phi:, phi:] = internal_model_matrix(alpha)
    F[..., m - 1, 0] -= 1.0
    G = np.zeros((*lead, m, 2))
    G[..., :phi, 0] = mz[..., None] * L
    G[..., m - 1, 1] = 1.0
    Phi, Gam = zoh(F, G, dt)
    return ControllerModel(np.array(alpha, dtype=float), L, K, Phi, Gam)


def controller_tick(
    model: ControllerModel,
    alpha: np.ndarray,
    zeta: np.ndarray,
    z: np.ndarray,
    p: np.ndarray,
    p_formation: np.ndarray,
    alpha_innovation: np.ndarray,
    phat_innovation: np.ndarray,
    degree: np.ndarray | float,
    mu_alpha: np.ndarray | float,
    dt: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Advance ``(alpha_i, zeta_i, z_i)`` over one period with the inputs held.

    Innovations are those of :func:`drone_rates`, formed at the tick from the inbox. The
    ``alpha`` consensus ``alpha' = mu_a (b - d alpha)`` is integrated exactly; the rest
    by ``model`` (:func:`controller_model`). Shapes as in :func:`drone_rates`.
    """
    d = np.asarray(degree, dtype=float)[..., None]
    mu_a = np.asarray(mu_alpha, dtype=float)[..., None]
    decay = np.exp(-mu_a * d * dt)
    # alpha' = mu_a (b - d alpha) with b = innovation + d alpha held: exact solution
    with np.errstate(divide="ignore", invalid="ignore"):
        step = np.where(d > 0, (1.0 - decay) / d, mu_a * dt)
    alpha_next = alpha + step * alpha_innovation
    phi = alpha.shape[-1]
    phat = estimate(zeta)
    c = phat_innovation + d * phat  # sum_j a_ij phat_j + a_i0 p0
    w = p - p_formation
    s = np.concatenate([zeta, np.swapaxes(z, -1, -2)], axis=-2)  # (..., m, 3)
    u_in = np.stack([c, w], axis=-2)  # (..., 2, 3)
    s_next = model.Phi @ s + model.Gam @ u_in
    return alpha_next, s_next[..., :phi, :], np.swapaxes(s_next[..., phi:, :], -1, -2)
