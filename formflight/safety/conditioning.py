"""The law's internal model while the safety filter changes its command (``[safety]
conditioning = "back_calculation"``): the numpy reference of
:func:`formflight.kernels.safety_condition.condition_range`.

The law is ``u_i = K_i1 x_i + K_i2 z_i`` with the internal model ``z_i' = G_i1 z_i + G_02
ê_i``: integral action of every order the leader's motion needs (per axis ``s (s^phi +
...)``, three integrators for the paper's ramp). When the filter applies ``u_f != u_i`` the
plant does not follow the law, and ``ê_i`` keeps feeding integrators whose effect never
reached it: the internal model winds up. Holding it (the clamping rule of
:func:`formflight.plants.limits.held_integration`) does not stop that under a speed
barrier, which the law's command crosses and leaves tick by tick, so that it integrates
on the ticks in between: a drone alone ends a long approach at the barrier's speed with
enough wound up to overshoot its slot by metres, and oscillates about it for good.

Conditioning (Hanus, Kinnaert & Henrotte, *Automatica* 23(6), 1987; the back-calculation
of Astrom & Hagglund with a tracking time of one tick) gives the internal model the
error that would have made the law command what was applied: after the tick's
integration, the entries of ``z_i`` that ``ê_i`` drives (the last of each axis, the column
``G_02``) are moved by ``delta = M_i^-1 (u_f - u_i)``, where the columns of ``M_i`` (3 x 3)
are ``K_i2`` on those entries. The law's next command is then its own next command moved
by what the filter took off this one: the internal model tracks the command the plant
really had. Nothing changes where the filter kept the law's command (``u_f = u_i``).

Only a command the filter held back (``|u_f| <= |u_i|``) is windup: where the filter
pushed harder than the law asked (an evasive acceleration), the plant got more than the
law wanted, and handing that to the internal model would make the law go on commanding it
(measured on ``examples/grid-50.toml``, whose law has no limit: a 1,700 m/s^2 evasion,
conditioned, sent a drone off at 220 m/s). Those drones' internal models integrate as
ever.
"""

from __future__ import annotations

import numpy as np

#: |det M| below this (in units of the largest |M| entry cubed): the drone is left as it is
SINGULAR = 1e-12


def input_columns(n: int, phi: int) -> np.ndarray:
    """(3,) the columns of ``K`` (3, n) at the entries of ``z`` (3, phi+1), stored axis by
    axis after ``x = (p, v)``, that the error drives (the last of each axis)."""
    assert n == 6 + 3 * (phi + 1)
    return 6 + np.arange(3) * (phi + 1) + phi


def condition_model(
    z: np.ndarray, K: np.ndarray, gap: np.ndarray, which: np.ndarray, law: np.ndarray
) -> None:
    """Condition the internal models ``z`` (N, 3, phi+1) in place: each drone in ``which``
    (N,) bool whose command the filter held back (``|law + gap| <= |law|``) moves its input
    entries by ``M^-1 gap`` (``law`` (N, 3) m/s^2: the law's command; ``gap`` (N, 3)
    m/s^2: the applied command less the law's; ``K`` (N, 3, 6 + 3(phi+1)) the law's
    gains; ``M`` (3, 3) the columns of ``K`` at those entries). ``M^-1`` by cofactors
    (Cramer's rule, the arithmetic of the compiled mirror); a drone whose ``M`` is
    singular (``|det M| <= SINGULAR max|M|^3``) is left as it is."""
    f = law + gap
    held = np.einsum("ni,ni->n", f, f) <= np.einsum("ni,ni->n", law, law)
    which = which & held
    idx = np.flatnonzero(which)
    if idx.size == 0:
        return
    phi = z.shape[-1] - 1
    M = K[idx][:, :, input_columns(K.shape[-1], phi)]  # (m, 3, 3)
    g = gap[idx]
    c00 = M[:, 1, 1] * M[:, 2, 2] - M[:, 1, 2] * M[:, 2, 1]
    c01 = M[:, 1, 2] * M[:, 2, 0] - M[:, 1, 0] * M[:, 2, 2]
    c02 = M[:, 1, 0] * M[:, 2, 1] - M[:, 1, 1] * M[:, 2, 0]
    det = M[:, 0, 0] * c00 + M[:, 0, 1] * c01 + M[:, 0, 2] * c02
    big = np.abs(M).max(axis=(1, 2))
    ok = np.abs(det) > SINGULAR * big * big * big
    d = np.where(ok, det, 1.0)
    # the inverse's rows are the cofactors' columns over det: delta = adj(M) g / det
    adj = np.empty_like(M)
    adj[:, 0, 0], adj[:, 1, 0], adj[:, 2, 0] = c00, c01, c02
    adj[:, 0, 1] = M[:, 0, 2] * M[:, 2, 1] - M[:, 0, 1] * M[:, 2, 2]
    adj[:, 1, 1] = M[:, 0, 0] * M[:, 2, 2] - M[:, 0, 2] * M[:, 2, 0]
    adj[:, 2, 1] = M[:, 0, 1] * M[:, 2, 0] - M[:, 0, 0] * M[:, 2, 1]
    adj[:, 0, 2] = M[:, 0, 1] * M[:, 1, 2] - M[:, 0, 2] * M[:, 1, 1]
    adj[:, 1, 2] = M[:, 0, 2] * M[:, 1, 0] - M[:, 0, 0] * M[:, 1, 2]
    adj[:, 2, 2] = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
    delta = adj[:, :, 0] * g[:, 0:1] + adj[:, :, 1] * g[:, 1:2] + adj[:, :, 2] * g[:, 2:3]
    delta = delta / d[:, None]
    keep = idx[ok]
    z[keep, :, phi] += delta[ok]
