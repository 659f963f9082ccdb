"""The per-drone control law over stacked arrays: the plain numpy reference.

Every function takes one drone or a stack of drones on leading axes. The compiled
backend (:mod:`formflight.kernels`) runs the same law one drone at a time and is tested
against these functions; the gains come from :class:`formflight.gains.GainSolver`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .controller import control
from .internal_model import internal_model_matrix, internal_model_rate
from .observer import estimate, observer_matrix, observer_rates
from .zoh import zoh


class Rates(NamedTuple):
    """Output of :func:`drone_rates`: the control and the controller-state derivatives."""

    u: np.ndarray  # (..., 3) control input
    alpha_dot: np.ndarray  # (..., phi)
    zeta_dot: np.ndarray  # (..., phi, 3)
    z_dot: np.ndarray  # (..., 3, phi+1)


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
    ``K`` (..., 3, 6 + 3(phi+1)); innovations as in :func:`core.observer.observer_rates`.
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


def gains_moved(alpha: np.ndarray, ref: np.ndarray, tol: float) -> np.ndarray:
    """Whether each drone's ``alpha`` (..., phi) moved from ``ref`` (..., phi), the ``alpha``
    its gains were formed at, by more than ``tol`` relative to ``max(1, max|ref|)``
    (``tol = 0``: any change); shape ``alpha.shape[:-1]``. The sampled-data law re-forms a
    drone's gains where this holds."""
    if tol == 0.0:
        return np.any(alpha != ref, axis=-1)
    scale = np.maximum(1.0, np.abs(ref).max(axis=-1))
    return np.abs(alpha - ref).max(axis=-1) > tol * scale
