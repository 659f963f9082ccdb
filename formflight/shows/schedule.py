"""A show's slot schedule: every drone's formation offset ``p_f(t)`` and its derivatives.

A schedule is a sequence of shapes. Shape 0 is the formation flown from ``t = 0``; entry
``k = 1..K`` starts at ``times[k-1]`` and carries every slot from shape ``k-1`` to shape
``k`` over ``transitions[k-1]`` seconds along the quintic profile

    h(s) = 10 s^3 - 15 s^4 + 6 s^5,   s = (t - t_k) / T_k in [0, 1],

so that ``p_f = p_{k-1} + h(s) (p_k - p_{k-1})``. The quintic is the lowest-degree
polynomial with ``h(0) = 0, h(1) = 1`` and zero first and second derivatives at both ends:
the slot's position, velocity and acceleration are continuous (C2), so the feedforward of
``p_f''`` the law adds (:func:`feedforward`) never jumps. A C3 (septic) profile would also
make the jerk continuous, at the price of higher peaks (2.19 D/T and 7.51 D/T^2 against
the quintic's 1.875 D/T and 5.77 D/T^2 for a displacement ``D``): the command's
continuity is what a drone's actuators need, and the lower peak acceleration is what
``u_max`` bounds, so the quintic it is.

Everything is evaluated for all drones at once (arrays over the drone axis).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: max over s of |h'(s)|, attained at s = 1/2: the peak slot speed is this times D / T
PEAK_SPEED = 1.875
#: max over s of |h''(s)| = 10 / sqrt(3), at s = (3 -+ sqrt 3) / 6: peak acceleration D / T^2
PEAK_ACCEL = 10.0 / np.sqrt(3.0)


def quintic(s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``h(s), h'(s), h''(s)`` of the quintic profile, ``s`` clipped to [0, 1]."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    s2 = s * s
    h = s2 * s * (10.0 + s * (-15.0 + 6.0 * s))
    h1 = s2 * (30.0 + s * (-60.0 + 30.0 * s))
    h2 = s * (60.0 + s * (-180.0 + 120.0 * s))
    return h, h1, h2


@dataclass(frozen=True, eq=False)
class SlotSchedule:
    """Each drone's slots over a show.

    ``slots`` (K+1, N, 3) m: drone ``i``'s slot in shape ``k`` (already assigned);
    ``times`` (K,) s: when entry ``k`` (1..K) starts moving; ``transitions`` (K,) s: how
    long it takes (> 0). Entry ``k`` ends at ``times[k-1] + transitions[k-1]``, no later
    than the next entry starts (:func:`schedule_error` says why a schedule is not valid).
    """

    times: np.ndarray
    transitions: np.ndarray
    slots: np.ndarray

    @property
    def n_entries(self) -> int:
        return int(self.times.size)

    def entry(self, t: float) -> int:
        """The entry in force at ``t`` s: 0 before the first starts, else the last ``k``
        (1..K) with ``times[k-1] <= t``."""
        return int(np.searchsorted(self.times, t, side="right"))

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``p_f, p_f', p_f''`` (N, 3) each (m, m/s, m/s^2) of every drone at ``t`` s."""
        k = self.entry(t)
        n = self.slots.shape[1]
        if k == 0:
            return self.slots[0].copy(), np.zeros((n, 3)), np.zeros((n, 3))
        T = float(self.transitions[k - 1])
        s = (t - float(self.times[k - 1])) / T
        if s >= 1.0:
            return self.slots[k].copy(), np.zeros((n, 3)), np.zeros((n, 3))
        h, h1, h2 = quintic(s)
        d = self.slots[k] - self.slots[k - 1]
        return self.slots[k - 1] + h * d, (h1 / T) * d, (h2 / (T * T)) * d

    def peaks(self) -> tuple[np.ndarray, np.ndarray]:
        """Per entry (K,): the largest slot speed (m/s) and acceleration (m/s^2) of its
        transition over all drones, exactly (``PEAK_SPEED D / T``, ``PEAK_ACCEL D / T^2``
        with ``D`` the longest slot move)."""
        d = np.linalg.norm(np.diff(self.slots, axis=0), axis=-1).max(axis=-1, initial=0.0)
        T = self.transitions
        return PEAK_SPEED * d / T, PEAK_ACCEL * d / (T * T)


def schedule_error(
    times: np.ndarray, transitions: np.ndarray, duration: float | None = None
) -> tuple[int, str, str] | None:
    """The first problem of a schedule's timing, as ``(entry index 0..K-1, field,
    message)``, or None: times finite and >= 0, increasing, transitions finite and > 0,
    each transition over before the next entry starts and, with ``duration`` s, the
    last entry starting within the flight (a transition may run past its end)."""
    for k, (t, T) in enumerate(zip(times, transitions)):
        if not np.isfinite(t) or t < 0:
            return k, "t", f"is {t}; give a time >= 0 s"
        if not np.isfinite(T) or T <= 0:
            return k, "transition", f"is {T}; give a duration > 0 s"
        if k > 0 and t <= times[k - 1]:
            return k, "t", f"is {t} s, not after the previous entry's {times[k - 1]} s"
        if k > 0 and times[k - 1] + transitions[k - 1] > t:
            end = times[k - 1] + transitions[k - 1]
            return (
                k,
                "t",
                f"is {t} s, but the previous entry's transition runs to {end:g} s; start "
                "this entry later or shorten that transition",
            )
    if duration is not None and len(times) and times[-1] > duration:
        return len(times) - 1, "t", f"is {times[-1]} s, after the flight ends ({duration} s)"
    return None


def feedforward(
    pf: np.ndarray,
    pf_dot: np.ndarray,
    pf_ddot: np.ndarray,
    pf_start: np.ndarray,
    E_nom: np.ndarray,
    Gamma_nom: np.ndarray,
    K: np.ndarray | None,
    model_at: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """(N, 3) m/s^2 (command units): what a moving slot adds to each drone's command.

    ``u_ff = Gamma^o^-1 (p_f'' - E^o p_f') - K_1 (p_f - p_f(0), p_f')``: the first term
    drives the nominal model along the slot's own motion, the second moves the state
    feedback's reference with the slot, so that ``x - (p_f - p_f(0), p_f')`` flies the
    constant-formation closed loop exactly under the nominal model (docs/theory.md,
    "Formations that change in flight"). ``K`` (N, 3, n) the drones' current gains, or
    None for the first term alone. ``E_nom, Gamma_nom`` (N, 3, 3); the rest (N, 3).
    ``model_at``: the ``(p_f', p_f'')`` the first term takes instead (a sampled law holds
    the command over a period: those of the period's middle, O(dt^2) against O(dt)).
    """
    d1, d2 = (pf_dot, pf_ddot) if model_at is None else model_at
    rhs = d2 - np.einsum("nij,nj->ni", E_nom, d1)
    u = np.linalg.solve(Gamma_nom, rhs[..., None])[..., 0]
    if K is not None:
        u -= np.einsum("nij,nj->ni", K[:, :, :3], pf - pf_start)
        u -= np.einsum("nij,nj->ni", K[:, :, 3:6], pf_dot)
    return u
