"""N RotorPy quadrotors stepped together by one compiled kernel (``[plant] fleet = "batched"``).

The same vehicles, controller and winds as :class:`~formflight.plants.fleet.RotorPyFleet`
(RotorPy's ``Multirotor`` equations and ``SE3Control``, the per-vehicle reference) in
:func:`formflight.kernels.quadrotor.fleet_advance`: one fused loop per vehicle, a fixed
classical RK4 at the physics step where RotorPy's ``step`` calls scipy's adaptive RK45. The
wind and motor noise are drawn from each vehicle's own stream exactly as the reference
draws them (numpy's legacy MT19937, seeded ``seed + i``, mirrored in
:mod:`formflight.kernels.mt19937`), so both paths fly the same gusts. Vehicles are
independent: ``over`` runs disjoint ranges of them in threads, bit for bit one thread's
numbers. Needs numpy and numba only (RotorPy for a named vehicle's parameters).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..kernels import mt19937
from ..kernels import quadrotor as kq
from .command_limit import CommandLimit
from .vehicle import G, VehicleSpec, WindSpec, attitude_gains, hover_speed, unflyable

#: ``over(work, n)`` runs ``work(lo, hi)`` over disjoint ranges covering ``0 .. n`` (threads;
#: ``plants.Over``)
Ranges = Callable[[Callable[[int, int], None], int], None]


def _serial(work: Callable[[int, int], None], n: int) -> None:
    work(0, n)


def vehicle_arrays(spec: VehicleSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(prm (kq.PARAMS,), geom (R, 3) m, dirs (R,), alloc (R, 4))`` of ``spec``'s vehicle:
    the kernel's parameter vector and RotorPy's rotor geometry and control allocation
    (``SE3Control.TM_to_f``, formed as RotorPy forms it)."""
    q = spec.params
    inertia = np.array(
        [
            [q["Ixx"], q["Ixy"], q["Ixz"]],
            [q["Ixy"], q["Iyy"], q["Iyz"]],
            [q["Ixz"], q["Iyz"], q["Izz"]],
        ],
        dtype=float,
    )
    kp, kd = attitude_gains(q)
    prm = np.zeros(kq.PARAMS)
    values = {
        kq.MASS: q["mass"], kq.G: G, kq.TAU: q["tau_m"], kq.SPEED_MIN: q["rotor_speed_min"],
        kq.SPEED_MAX: q["rotor_speed_max"], kq.K_ETA: q["k_eta"], kq.K_M: q["k_m"],
        kq.K_D: q["k_d"], kq.K_Z: q["k_z"], kq.K_H: q["k_h"], kq.K_FLAP: q["k_flap"],
        kq.C_DX: q["c_Dx"], kq.C_DY: q["c_Dy"], kq.C_DZ: q["c_Dz"],
        kq.NOISE: q.get("motor_noise_std", 0.0), kq.KP_ATT: kp, kq.KD_ATT: kd,
        kq.AERO: 1.0 if spec.aero else 0.0,
    }  # fmt: skip
    for index, value in values.items():
        prm[index] = float(value)
    prm[kq.J0 : kq.JINV0] = inertia.ravel()
    prm[kq.JINV0 : kq.PARAMS] = np.linalg.inv(inertia).ravel()
    pos = q["rotor_pos"]
    geom = np.array([pos[k] for k in pos], dtype=float).reshape(-1, 3)
    dirs = np.asarray(q["rotor_directions"], dtype=float)
    e3 = np.array([0, 0, 1])
    f_to_tm = np.vstack(
        (
            np.ones((1, len(dirs))),
            np.hstack([np.cross(pos[k], e3).reshape(-1, 1)[0:2] for k in pos]),
            (q["k_m"] / q["k_eta"] * dirs).reshape(1, -1),
        )
    )
    return prm, geom, dirs, np.ascontiguousarray(np.linalg.inv(f_to_tm))


def dryden_coefficients(wind: WindSpec, dt: float) -> np.ndarray:
    """(3, 6) ``C1 .. C6`` of RotorPy's Dryden filters (``DrydenWind``, ``GustModelBase.run``)
    for a step of ``dt`` s, per axis, formed in RotorPy's order of operations."""
    lz_ft = 3.281 * wind.altitude
    lx_ft = lz_ft / ((0.177 + 0.000823 * lz_ft) ** (1.2))
    out = np.empty((3, 6))
    for x, length in enumerate((lx_ft / 3.281, lx_ft / 3.281, lz_ft / 3.281)):
        big_v, sigma = 1.0, float(wind.sigma[x])
        b = 2 * np.sqrt(3) * length / big_v
        c = 2 * length / big_v
        alpha = sigma * np.sqrt(2 * length / np.pi / big_v)
        beta, delta, gamma = alpha * b, 2 * c, c * c
        out[x] = (
            1.0 + 2 * delta / dt + 4 * gamma / dt / dt,
            2.0 - 8 * gamma / dt / dt,
            1.0 - 2 * delta / dt + 4 * gamma / dt / dt,
            alpha + 2 * beta / dt,
            2 * alpha,
            alpha - 2 * beta / dt,
        )
    return out


class BatchedFleet:
    """The true plant of a batched ``[plant] model = "rotorpy"`` run: N vehicles in arrays.

    ``p_init, v_init`` (N, 3) in m and m/s; vehicles start level, at rest in rotation,
    their rotors at hover speed. :meth:`advance` flies one controller period ``control_dt``;
    ``over`` runs ranges of vehicles (threads; default one range here).
    """

    def __init__(
        self,
        spec: VehicleSpec,
        p_init: np.ndarray,
        v_init: np.ndarray,
        control_dt: float,
        over: Ranges = _serial,
    ) -> None:
        self.spec, self.over = spec, over
        self.n_sub = spec.substeps(control_dt)
        self.h = spec.physics_step
        self.prm, self.geom, self.dirs, self.alloc = vehicle_arrays(spec)
        self.limit = CommandLimit.of(spec.params) if spec.command_limit == "vehicle" else None
        n, nr = int(p_init.shape[0]), len(self.dirs)
        self.n, self.n_rotors = n, nr
        self.k_eta = float(spec.params["k_eta"])
        self.s = np.zeros((n, kq.ROTORS + nr))
        self.s[:, kq.X : kq.X + 3] = p_init
        self.s[:, kq.V : kq.V + 3] = v_init
        self.s[:, kq.Q + 3] = 1.0
        self.s[:, kq.ROTORS :] = hover_speed(spec.params)
        w = spec.wind
        self.wind = np.zeros((4, 3))
        self.coef = np.ones((3, 6))
        self.kind = kq.NO_WIND
        if w is not None:
            self.kind = {"constant": kq.CONSTANT, "sinusoid": kq.SINUSOID, "dryden": kq.DRYDEN}[
                w.kind
            ]
            self.wind[:] = w.velocity, w.amplitude, w.frequency, w.phase
            if w.kind == "dryden":
                self.coef = dryden_coefficients(w, self.h)
        self.gust = np.zeros((n, 3, 4))
        seed = 0 if w is None else w.seed
        self.key, self.pos, self.has_gauss, self.gauss = mt19937.streams(seed + np.arange(n))
        # the draws change the numbers only with gusts or motor noise
        self.draws = self.kind == kq.DRYDEN or self.prm[kq.NOISE] != 0.0
        self.saturated_steps = np.zeros(n, dtype=np.int64)
        self.steps = 0
        self._clipped = np.zeros(n, dtype=np.bool_)
        self._status = np.zeros(n, dtype=np.int8)

    def advance(self, t: float, p: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Fly every vehicle from ``t`` over one controller period with ``u`` (N, 3) held;
        ``p, v`` (N, 3) are overwritten with the new positions and velocities. Returns (N,)
        bool: whether a drone's command was limited (``command_limit``) or its motors were
        asked for more (or less) than they can give."""
        limited = None
        if self.limit is not None:
            u, limited = self.limit.apply(u)
        cmd = np.ascontiguousarray(u, dtype=float)

        def work(lo: int, hi: int) -> None:
            kq.fleet_advance(
                self.s, cmd, float(t), self.h, self.n_sub, self.prm, self.geom, self.dirs,
                self.alloc, self.kind, self.wind, self.gust, self.coef, self.draws,
                self.key, self.pos, self.has_gauss, self.gauss,
                self._clipped, self.saturated_steps, self._status, lo, hi,
            )  # fmt: skip

        self.over(work, self.n)
        if self._status.any():
            i = int(np.flatnonzero(self._status)[0])
            raise unflyable(u[i], t, i)
        self.steps += self.n_sub
        p[:] = self.s[:, kq.X : kq.X + 3]
        v[:] = self.s[:, kq.V : kq.V + 3]
        return self._clipped.copy() if limited is None else self._clipped | limited

    def sample(self) -> dict[str, np.ndarray]:
        """The vehicle states the results keep, now: ``attitude`` (N, 3) roll, pitch, yaw in
        rad; ``rotor_speeds`` (N, rotors) rad/s; ``thrust`` (N,) N; ``wind`` (N, 3) m/s."""
        from scipy.spatial.transform import Rotation

        speeds = self.s[:, kq.ROTORS :].copy()
        return {
            "attitude": Rotation.from_quat(self.s[:, kq.Q : kq.Q + 4]).as_euler("xyz"),
            "rotor_speeds": speeds,
            "thrust": self.k_eta * (speeds**2).sum(axis=1),
            "wind": self.s[:, kq.WIND : kq.WIND + 3].copy(),
        }

    @property
    def saturation_fraction(self) -> np.ndarray:
        """(N,) fraction of physics steps on which a drone's motors were at a limit."""
        return self.saturated_steps / max(self.steps, 1)

    def state(self, i: int) -> dict[str, Any]:
        """Vehicle ``i``'s state as RotorPy's dict (copies)."""
        r = self.s[i]
        return {
            "x": r[kq.X : kq.X + 3].copy(),
            "v": r[kq.V : kq.V + 3].copy(),
            "q": r[kq.Q : kq.Q + 4].copy(),
            "w": r[kq.W : kq.W + 3].copy(),
            "wind": r[kq.WIND : kq.WIND + 3].copy(),
            "rotor_speeds": r[kq.ROTORS :].copy(),
        }

    def random_state(self, i: int) -> tuple:
        """Vehicle ``i``'s stream as ``numpy.random.RandomState.get_state()`` gives it."""
        return mt19937.state_of(self.key, self.pos, self.has_gauss, self.gauss, i)
