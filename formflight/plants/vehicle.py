"""What a RotorPy plant is: the vehicle's parameters, the command interface, the step, the wind.

:class:`VehicleSpec` is the ``[plant]`` table of a scenario (``model = "rotorpy"``),
validated once; :func:`nominal_model` is the defended choice of ``E_nom, Gamma_nom`` the
law is given for a vehicle when the file names none (docs/quadrotors.md).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np

from ..errors import ScenarioError, SimulationError, quoted

Command = Literal["cmd_acc", "cmd_motor_speeds"]
WindKind = Literal["constant", "sinusoid", "dryden"]
#: how the vehicles are stepped: ``rotorpy`` one at a time through RotorPy's own classes
#: (the reference), ``batched`` all together in the compiled kernel, ``auto`` batched
#: from :data:`BATCHED_FROM` vehicles on
Fleet = Literal["auto", "rotorpy", "batched"]
#: the law's command as it is (``none``), or within what the vehicle flies (``vehicle``:
#: :class:`~formflight.plants.command_limit.CommandLimit`)
Limit = Literal["none", "vehicle"]
COMMANDS: tuple[str, ...] = get_args(Command)
WIND_KINDS: tuple[str, ...] = get_args(WindKind)
FLEETS: tuple[str, ...] = get_args(Fleet)
LIMITS: tuple[str, ...] = get_args(Limit)
#: ``fleet = "auto"`` steps this many vehicles or more in the batched kernel (fewer go
#: through RotorPy itself, at ~1.3 ms a vehicle-step: 10 Crazyflies at 500 Hz ~6 s per
#: second of flight against ~3 ms batched; docs/quadrotors.md)
BATCHED_FROM = 10
#: RotorPy's parameter sets a file may name, and the modules that hold them.
VEHICLES: dict[str, str] = {
    "crazyflie": "rotorpy.vehicles.crazyflie_params",
    "hummingbird": "rotorpy.vehicles.hummingbird_params",
}
#: The keys a vehicle's parameters must have (RotorPy's ``quad_params``).
REQUIRED_PARAMS = (
    "mass", "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz", "num_rotors", "rotor_pos",
    "rotor_directions", "k_eta", "k_m", "tau_m", "rotor_speed_min", "rotor_speed_max",
)  # fmt: skip
#: Optional keys RotorPy reads with a default of 0 (the SE3 controller needs them set).
ZERO_DEFAULTS = ("c_Dx", "c_Dy", "c_Dz", "k_d", "k_z", "k_h", "k_flap")
#: The attitude gains of a vehicle file without them: RotorPy's ``SE3Control`` defaults
#: (its ``Multirotor`` gives ``cmd_acc`` 3000 and 360 instead; set here, both commands fly
#: the same attitude loop)
ATTITUDE_DEFAULTS = {"kp_att": 310.0, "kd_att": 57.0}
#: Standard gravity as RotorPy uses it, m/s^2.
G = 9.81
#: Longest physics step, s (RotorPy's motor and attitude loops need far less).
MAX_PHYSICS_STEP = 0.05


def named_params(name: str) -> dict[str, Any]:
    """RotorPy's own parameter set ``name`` (a key of :data:`VEHICLES`), a fresh copy."""
    if name not in VEHICLES:
        raise ScenarioError(
            "plant.vehicle", f"unknown {quoted(name)}; use one of {', '.join(VEHICLES)} or a file"
        )
    module = importlib.import_module(VEHICLES[name])
    return dict(module.quad_params)


def _vector(field_name: str, value: object) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(field_name, f"must be numbers, got {quoted(value)}") from None
    if arr.shape == ():
        arr = np.full(3, float(arr))
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise ScenarioError(field_name, f"must be a finite [x, y, z] or a number, got {arr}")
    return arr


def checked_params(params: dict[str, Any], source: str) -> dict[str, Any]:
    """``params`` completed and checked as RotorPy needs them; ``source`` names them in errors."""
    missing = [k for k in REQUIRED_PARAMS if k not in params]
    if missing:
        raise ScenarioError("plant.vehicle", f"{source} lacks {', '.join(missing)}")
    out = dict(params)
    for k in ZERO_DEFAULTS:
        out.setdefault(k, 0.0)
    for k, gain in ATTITUDE_DEFAULTS.items():
        out.setdefault(k, gain)
    n = out["num_rotors"]
    if not isinstance(n, int) or n < 4:
        raise ScenarioError("plant.vehicle", f"{source}: num_rotors must be an integer >= 4")
    pos = out["rotor_pos"]
    if not isinstance(pos, dict) or len(pos) != n:
        raise ScenarioError("plant.vehicle", f"{source}: rotor_pos needs {n} named [x, y, z]")
    out["rotor_pos"] = {k: _vector(f"plant.vehicle rotor_pos.{k}", v) for k, v in pos.items()}
    out["rotor_directions"] = np.array(out["rotor_directions"], dtype=float)
    if out["rotor_directions"].shape != (n,):
        raise ScenarioError("plant.vehicle", f"{source}: rotor_directions needs {n} values")
    for k in ("mass", "k_eta", "k_m", "tau_m", "rotor_speed_max", "Ixx", "Iyy", "Izz"):
        if not float(out[k]) > 0:
            raise ScenarioError("plant.vehicle", f"{source}: {k} must be > 0, got {out[k]!r}")
    if hover_speed(out) >= float(out["rotor_speed_max"]):
        raise ScenarioError("plant.vehicle", f"{source}: the rotors cannot lift the mass")
    return out


def hover_speed(params: dict[str, Any]) -> float:
    """Rotor speed (rad/s) at which the rotors together carry the weight."""
    return float(np.sqrt(params["mass"] * G / (params["num_rotors"] * params["k_eta"])))


def attitude_gains(params: dict[str, Any]) -> tuple[float, float]:
    """``(kp_att, kd_att)`` of the vehicle's attitude loop, either command (the file's, else
    :data:`ATTITUDE_DEFAULTS`, as :func:`checked_params` sets them)."""
    return float(params.get("kp_att", 310.0)), float(params.get("kd_att", 57.0))


def flyable(u: np.ndarray) -> bool:
    """Whether an attitude gives the acceleration ``u`` (3,) m/s^2 at yaw 0: the force
    ``m (u + g e3)`` is finite, and neither zero nor along x (where the SE3 controller's
    heading, ``b3 x e1``, is undefined)."""
    return bool(np.isfinite(u).all()) and (u[1] != 0.0 or u[2] + G != 0.0)


def unflyable(u: np.ndarray, t: float, i: int) -> SimulationError:
    """The error of drone ``i``'s (0-based) command ``u`` at ``t`` s that no attitude flies."""
    return SimulationError(
        f"no attitude gives the commanded acceleration u = {np.round(u, 6).tolist()} m/s^2 "
        "(the force m (u + g e3) is zero or along x, where the SE3 controller's attitude "
        "is undefined); limit the command (drones.u_max)",
        time=t,
        drone=i + 1,
    )


def max_acceleration(params: dict[str, Any]) -> float:
    """Largest upward acceleration (m/s^2) the rotors give beyond hover, at full speed."""
    thrust = params["num_rotors"] * params["k_eta"] * float(params["rotor_speed_max"]) ** 2
    return thrust / params["mass"] - G


def nominal_model(params: dict[str, Any], aero: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(E_nom, Gamma_nom)`` (3, 3) of a vehicle flown through an acceleration command
    (``aero=False``: RotorPy computes no drag, and ``E_nom = 0``).

    Linearised at hover, RotorPy's rotor drag ``H = -omega k_d v`` per rotor (``k_z`` on
    z) gives ``E_nom = -diag(n omega_h k_d, n omega_h k_d, n omega_h k_z) / m``; its
    parasitic drag is quadratic (zero slope at rest). The attitude and motor loops deliver
    the commanded acceleration: ``Gamma_nom = I``. Their lag, the quadratic drag and the
    wind are what the law does not know.
    """
    if not aero:
        return np.zeros((3, 3)), np.eye(3)
    n, m, w = params["num_rotors"], params["mass"], hover_speed(params)
    drag = n * w * np.array([params["k_d"], params["k_d"], params["k_z"]]) / m
    return -np.diag(drag), np.eye(3)


@dataclass(frozen=True, eq=False)
class WindSpec:
    """RotorPy's wind on every drone: ``constant`` (``velocity``), ``sinusoid``
    (``amplitude``, ``frequency`` in Hz, ``phase`` in s, per axis) or ``dryden`` (gusts about
    ``velocity`` with intensity ``sigma``, at ``altitude``; drone ``i`` draws its own gusts
    from ``seed + i``). Velocities in m/s, world frame."""

    kind: WindKind
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    amplitude: np.ndarray = field(default_factory=lambda: np.zeros(3))
    frequency: np.ndarray = field(default_factory=lambda: np.zeros(3))
    phase: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sigma: np.ndarray = field(default_factory=lambda: np.ones(3))
    altitude: float = 2.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in WIND_KINDS:
            raise ScenarioError(
                "plant.wind.kind",
                f"unknown {quoted(self.kind)}; use one of {', '.join(WIND_KINDS)}",
            )
        for name in ("velocity", "amplitude", "frequency", "phase", "sigma"):
            object.__setattr__(self, name, _vector(f"plant.wind.{name}", getattr(self, name)))
        if (self.sigma < 0).any() or (self.frequency < 0).any():
            raise ScenarioError("plant.wind", "sigma and frequency must be >= 0")
        if not (np.isfinite(self.altitude) and self.altitude > 0):
            raise ScenarioError("plant.wind.altitude", f"must be > 0 m, got {self.altitude!r}")
        if not 0 <= self.seed < 2**32 - 1024:
            raise ScenarioError("plant.wind.seed", f"must be in 0..2**32-1025, got {self.seed}")

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind}
        keys = {
            "constant": ("velocity",),
            "sinusoid": ("amplitude", "frequency", "phase"),
            "dryden": ("velocity", "sigma", "altitude", "seed"),
        }[self.kind]
        for k in keys:
            v = getattr(self, k)
            out[k] = v.tolist() if isinstance(v, np.ndarray) else v
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> WindSpec:
        """The wind :meth:`to_dict` describes."""
        return cls(**d)


@dataclass(frozen=True, eq=False)
class VehicleSpec:
    """A RotorPy plant: ``vehicle`` (a name of :data:`VEHICLES`, or the label of a file whose
    parameters are ``params``), the ``command`` the law's acceleration goes through, the
    ``physics_step`` (s; the SE3 and motor commands are updated once a step), RotorPy's
    aerodynamics on or off, the wind, how the fleet is stepped (:data:`Fleet`) and whether
    the law's command is kept within what the vehicle flies (:data:`Limit`)."""

    vehicle: str = "crazyflie"
    command: Command = "cmd_motor_speeds"
    physics_step: float = 0.002
    aero: bool = True
    wind: WindSpec | None = None
    params: dict[str, Any] = field(default_factory=dict)
    fleet: Fleet = "auto"
    command_limit: Limit = "none"

    def __post_init__(self) -> None:
        if self.fleet not in FLEETS:
            raise ScenarioError(
                "plant.fleet", f"unknown {quoted(self.fleet)}; use one of {', '.join(FLEETS)}"
            )
        if self.command_limit not in LIMITS:
            raise ScenarioError(
                "plant.command_limit",
                f"unknown {quoted(self.command_limit)}; use one of {', '.join(LIMITS)}",
            )
        if self.command not in COMMANDS:
            raise ScenarioError(
                "plant.command", f"unknown {quoted(self.command)}; use one of {', '.join(COMMANDS)}"
            )
        step = self.physics_step
        if not (
            isinstance(step, float | int) and np.isfinite(step) and 0 < step <= MAX_PHYSICS_STEP
        ):
            raise ScenarioError(
                "plant.physics_step", f"must be in (0, {MAX_PHYSICS_STEP:g}] s, got {step!r}"
            )
        params = self.params or named_params(self.vehicle)
        object.__setattr__(self, "params", checked_params(params, quoted(self.vehicle)))

    def substeps(self, control_dt: float) -> int:
        """Physics steps per controller period; raises unless it is a whole number."""
        ratio = control_dt / self.physics_step
        k = round(ratio)
        if k < 1 or abs(ratio - k) > 1e-9 * ratio:
            raise ScenarioError(
                "plant.physics_step",
                f"{self.physics_step:g} s must divide the controller period {control_dt:g} s "
                "(1 / simulation.rate_hz) into whole steps",
            )
        return k

    def batched(self, n: int) -> bool:
        """Whether ``n`` vehicles are stepped by the batched kernel."""
        return self.fleet == "batched" or (self.fleet == "auto" and n >= BATCHED_FROM)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "model": "rotorpy",
            "vehicle": self.vehicle,
            "command": self.command,
            "physics_step": self.physics_step,
            "aero": self.aero,
        }
        if self.vehicle not in VEHICLES:
            out["params"] = _plain(self.params)
        if self.wind is not None:
            out["wind"] = self.wind.to_dict()
        if self.fleet != "auto":  # (earlier files have no such keys)
            out["fleet"] = self.fleet
        if self.command_limit != "none":
            out["command_limit"] = self.command_limit
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> VehicleSpec:
        """The plant :meth:`to_dict` describes (a named vehicle's parameters are RotorPy's)."""
        wind = d.get("wind")
        return cls(
            vehicle=d["vehicle"],
            command=d["command"],
            physics_step=d["physics_step"],
            aero=d["aero"],
            wind=None if wind is None else WindSpec.from_dict(wind),
            params=dict(d.get("params") or {}),
            fleet=d.get("fleet", "auto"),
            command_limit=d.get("command_limit", "none"),
        )


def _plain(value: Any) -> Any:
    """Parameters as plain data (lists for arrays) for the stored scenario."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value
