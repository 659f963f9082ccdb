"""N RotorPy quadrotors flown by the formation law's acceleration commands.

RotorPy's :class:`~rotorpy.vehicles.multirotor.Multirotor` steps one vehicle per call and
keeps no state of its own, so one object steps every drone from its own state dict. The
law's command ``u_i`` (m/s^2, held over a controller period) becomes motor speeds once a
physics step: through RotorPy's SE3 controller (``cmd_motor_speeds``: its position and
velocity errors are zero, so it asks for the force ``m (u_i + g e_3)`` and turns it into
an attitude and motor speeds) or through the vehicle's own ``cmd_acc`` abstraction. The
heading is held at yaw 0. RotorPy's winds and motor noise draw from numpy's global
random state; each drone's draws come from its own seeded state, swapped in around its
step, so runs repeat exactly and the caller's global state is left as it was.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from .command_limit import CommandLimit
from .vehicle import G, VehicleSpec, WindSpec, flyable, hover_speed, unflyable

Integrator = Literal["RK45", "RK4"]


def _wind(spec: WindSpec | None, dt: float) -> Any:
    if spec is None:
        from rotorpy.wind.default_winds import NoWind

        return NoWind()
    if spec.kind == "constant":
        from rotorpy.wind.default_winds import ConstantWind

        return ConstantWind(*spec.velocity)
    if spec.kind == "sinusoid":
        from rotorpy.wind.default_winds import SinusoidWind

        return SinusoidWind(spec.amplitude, spec.frequency, spec.phase)
    from rotorpy.wind.dryden_winds import DrydenGust  # needs torch (imported by RotorPy)

    return DrydenGust(dt=dt, avg_wind=spec.velocity, sig_wind=spec.sigma, altitude=spec.altitude)


def _swap(state: Any) -> Any:
    """Install ``state`` as numpy's global random state; returns the one it replaced.

    RotorPy's gusts and motor noise draw from the global (legacy) state, so that is the
    state a drone's seeded stream must be while RotorPy steps it."""
    old = np.random.get_state()  # noqa: NPY002
    np.random.set_state(state)  # noqa: NPY002
    return old


class RotorPyFleet:
    """The true plant of a ``[plant] model = "rotorpy"`` run: N vehicles' RotorPy states.

    ``p_init, v_init`` (N, 3) in m and m/s; vehicles start level, at rest in rotation,
    their rotors at hover speed. :meth:`advance` flies one controller period ``control_dt``.
    ``integrator``: ``"RK45"`` is RotorPy's own ``Multirotor.step`` (scipy's adaptive
    ``solve_ivp``); ``"RK4"`` steps RotorPy's same equations (``_s_dot_fn``) by one classical
    RK4 step per physics step, as the batched fleet does (the pair tests' reference).
    """

    def __init__(
        self,
        spec: VehicleSpec,
        p_init: np.ndarray,
        v_init: np.ndarray,
        control_dt: float,
        integrator: Integrator = "RK45",
    ) -> None:
        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.vehicles.multirotor import Multirotor

        self.spec = spec
        self.integrator = integrator
        self.n_sub = spec.substeps(control_dt)
        self.h = spec.physics_step
        params = spec.params
        self.n, self.n_rotors = int(p_init.shape[0]), int(params["num_rotors"])
        self.k_eta = float(params["k_eta"])
        self.speed_min = float(params["rotor_speed_min"])
        self.speed_max = float(params["rotor_speed_max"])
        self.body = Multirotor(params, control_abstraction="cmd_motor_speeds", aero=spec.aero)
        self.alloc = (
            Multirotor(params, control_abstraction="cmd_acc", aero=spec.aero)
            if spec.command == "cmd_acc"
            else None
        )
        self.se3 = SE3Control(params) if spec.command == "cmd_motor_speeds" else None
        self.limit = CommandLimit.of(params) if spec.command_limit == "vehicle" else None
        w_h = hover_speed(params)
        self.states = [
            {
                "x": np.array(p_init[i], dtype=float),
                "v": np.array(v_init[i], dtype=float),
                "q": np.array([0.0, 0.0, 0.0, 1.0]),
                "w": np.zeros(3),
                "wind": np.zeros(3),
                "rotor_speeds": np.full(self.n_rotors, w_h),
            }
            for i in range(self.n)
        ]
        seed = 0 if spec.wind is None else spec.wind.seed
        self._rng = [np.random.RandomState(seed + i).get_state() for i in range(self.n)]
        self.winds = []
        for i in range(self.n):
            saved = _swap(self._rng[i])
            try:
                self.winds.append(_wind(spec.wind, self.h))
            finally:
                self._rng[i] = _swap(saved)
        self.saturated_steps = np.zeros(self.n, dtype=np.int64)
        self.steps = 0

    def _command(self, t: float, state: dict[str, Any], u: np.ndarray) -> np.ndarray:
        """Motor speeds (rad/s) asked for by the acceleration ``u`` (3,), before limits."""
        if self.se3 is not None:
            flat = {
                "x": state["x"],
                "x_dot": state["v"],
                "x_ddot": u,
                "x_dddot": np.zeros(3),
                "x_ddddot": np.zeros(3),
                "yaw": 0.0,
                "yaw_dot": 0.0,
            }
            return np.asarray(self.se3.update(t, state, flat)["cmd_motor_speeds"], dtype=float)
        assert self.alloc is not None
        acc = u + np.array([0.0, 0.0, G])  # RotorPy's cmd_acc is the mass-normalised thrust
        return np.asarray(self.alloc.get_cmd_motor_speeds(state, {"cmd_acc": acc}), dtype=float)

    def _step(self, state: dict[str, Any], cmd: np.ndarray) -> dict[str, Any]:
        """One physics step of one vehicle under the motor command ``cmd`` (R,) rad/s."""
        body = self.body
        if self.integrator == "RK45":
            return body.step(state, {"cmd_motor_speeds": cmd}, self.h)
        c = np.clip(cmd, body.rotor_speed_min, body.rotor_speed_max)
        y0, h = body._pack_state(state), self.h
        k1 = body._s_dot_fn(0.0, y0, c)
        k2 = body._s_dot_fn(0.0, y0 + (h / 2.0) * k1, c)
        k3 = body._s_dot_fn(0.0, y0 + (h / 2.0) * k2, c)
        k4 = body._s_dot_fn(0.0, y0 + h * k3, c)
        out = body._unpack_state(y0 + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4))
        out["q"] = out["q"] / np.linalg.norm(out["q"])  # then as Multirotor.step does
        noise = np.random.normal(scale=np.abs(body.motor_noise), size=(body.num_rotors,))  # noqa: NPY002
        out["rotor_speeds"] = np.clip(
            out["rotor_speeds"] + noise, body.rotor_speed_min, body.rotor_speed_max
        )
        return out

    def advance(self, t: float, p: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Fly every vehicle from ``t`` over one controller period with ``u`` (N, 3) held;
        ``p, v`` (N, 3) are overwritten with the new positions and velocities. Returns (N,)
        bool: whether a drone's command was limited (``command_limit``) or its motors were
        asked for more (or less) than they can give."""
        clipped = np.zeros(self.n, dtype=bool)
        if self.limit is not None:
            u, clipped = self.limit.apply(u)
        for k in range(self.n_sub):
            tk = t + k * self.h
            for i in range(self.n):
                s = self.states[i]
                if not flyable(u[i]):
                    raise unflyable(u[i], t, i)
                saved = _swap(self._rng[i])
                try:
                    s["wind"] = np.asarray(self.winds[i].update(tk, s["x"]), dtype=float)
                    cmd = self._command(tk, s, u[i])
                    self.states[i] = self._step(s, cmd)
                finally:
                    self._rng[i] = _swap(saved)
                if not (cmd >= self.speed_min).all() or not (cmd <= self.speed_max).all():
                    clipped[i] = True
                    self.saturated_steps[i] += 1
        self.steps += self.n_sub
        for i, s in enumerate(self.states):
            p[i], v[i] = s["x"], s["v"]
        return clipped

    def sample(self) -> dict[str, np.ndarray]:
        """The vehicle states the results keep, now: ``attitude`` (N, 3) roll, pitch, yaw in
        rad; ``rotor_speeds`` (N, rotors) rad/s; ``thrust`` (N,) N; ``wind`` (N, 3) m/s."""
        from scipy.spatial.transform import Rotation

        q = np.array([s["q"] for s in self.states])
        speeds = np.array([s["rotor_speeds"] for s in self.states])
        return {
            "attitude": Rotation.from_quat(q).as_euler("xyz"),
            "rotor_speeds": speeds,
            "thrust": self.k_eta * (speeds**2).sum(axis=1),
            "wind": np.array([s["wind"] for s in self.states]),
        }

    @property
    def saturation_fraction(self) -> np.ndarray:
        """(N,) fraction of physics steps on which a drone's motors were at a limit."""
        return self.saturated_steps / max(self.steps, 1)
