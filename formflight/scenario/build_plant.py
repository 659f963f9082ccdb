"""The ``[plant]`` table and the drones' actuator keys into plant objects.

``[plant] model = "rotorpy"`` becomes a :class:`~formflight.plants.VehicleSpec` (a
vehicle named by RotorPy, or a parameter file, relative to the scenario file, with
RotorPy's ``quad_params`` keys); ``drones.u_max, u_limit, anti_windup`` an
:class:`~formflight.plants.Actuation`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ScenarioError
from ..plants import VEHICLES, Actuation, VehicleSpec, WindSpec, nominal_model
from .files import beside, bundle_active, referenced_document
from .schema import DronesModel, PlantFileModel, WindModel
from .values import Ctx, per_drone_matrix

#: [plant] keys that only a RotorPy plant takes.
_ROTORPY_KEYS = ("vehicle", "command", "physics_step", "aero", "wind", "fleet", "command_limit")
#: [plant.wind] keys each kind takes.
_WIND_KEYS = {
    "constant": ("velocity",),
    "sinusoid": ("amplitude", "frequency", "phase"),
    "dryden": ("velocity", "sigma", "altitude", "seed"),
}


def _wind(ctx: Ctx, m: WindModel) -> WindSpec:
    given = {k for k, v in m.model_dump().items() if v is not None and k != "kind"}
    extra = sorted(given - set(_WIND_KEYS[m.kind]))
    if extra:
        raise ctx.error(
            f"plant.wind.{extra[0]}",
            f"does not apply to {m.kind} wind (it takes {', '.join(_WIND_KEYS[m.kind])})",
        )
    kw: dict[str, Any] = {k: getattr(m, k) for k in given}
    try:
        return WindSpec(m.kind, **kw)
    except ScenarioError as exc:
        raise ctx.error(exc.field, exc.message) from None


def _params(ctx: Ctx, vehicle: str) -> dict[str, Any]:
    """A parameter file's contents; its path is relative to the scenario file (or the
    file comes from the campaign's bundle, :mod:`.files`)."""
    if not bundle_active():
        path = beside(ctx.source, vehicle)
        if not path.is_file():
            raise ctx.error(
                "plant.vehicle",
                f"{vehicle!r} is neither {' nor '.join(VEHICLES)} nor a file (looked for {path})",
            )
    return referenced_document(ctx, "plant.vehicle", vehicle)


def build_plant(ctx: Ctx, m: PlantFileModel | None) -> VehicleSpec | None:
    """The RotorPy plant of ``[plant]``, or None for the double integrator."""
    if m is None or m.model == "double-integrator":
        if m is not None:
            for k in _ROTORPY_KEYS:
                if getattr(m, k) is not None:
                    raise ctx.error(f"plant.{k}", 'applies to model = "rotorpy" only')
        return None
    name = m.vehicle or "crazyflie"
    params = {} if name in VEHICLES else _params(ctx, name)
    try:
        return VehicleSpec(
            vehicle=name,
            command=m.command or "cmd_motor_speeds",
            physics_step=0.002 if m.physics_step is None else m.physics_step,
            aero=True if m.aero is None else m.aero,
            wind=None if m.wind is None else _wind(ctx, m.wind),
            params=params,
            fleet=m.fleet or "auto",
            command_limit=m.command_limit or "none",
        )
    except ScenarioError as exc:
        raise ctx.error(exc.field, exc.message) from None
    except ImportError as exc:
        raise ctx.error(
            "plant.model",
            f"RotorPy is not installed ({exc}): pip install -e '.[quadrotor]'",
        ) from None


def nominal_matrices(
    ctx: Ctx, m: DronesModel, vehicle: VehicleSpec | None, n: int
) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(E_nom, Gamma_nom, gamma_per_drone)``: the file's, or the vehicle's nominal model."""
    if vehicle is None:
        for k in ("E_nom", "Gamma_nom", "dE", "dGamma"):
            if getattr(m, k) is None:
                raise ctx.error(f"drones.{k}", "is required for the double-integrator plant")
    else:
        for k in ("dE", "dGamma"):
            if getattr(m, k) is not None:
                raise ctx.error(
                    f"drones.{k}",
                    "does not apply to RotorPy vehicles (their true dynamics are RotorPy's): "
                    "remove it",
                )
    if vehicle is not None:
        E0, G0 = nominal_model(vehicle.params, vehicle.aero)
    if m.E_nom is None:
        E_nom = np.broadcast_to(E0, (n, 3, 3)).copy()
    else:
        E_nom, _ = per_drone_matrix(ctx, m.E_nom, "drones.E_nom", n)
    if m.Gamma_nom is None:
        return E_nom, np.broadcast_to(G0, (n, 3, 3)).copy(), False
    Gamma_nom, per_drone = per_drone_matrix(ctx, m.Gamma_nom, "drones.Gamma_nom", n)
    return E_nom, Gamma_nom, per_drone


def build_actuation(ctx: Ctx, m: DronesModel, n: int) -> Actuation:
    """The drones' limit (``u_max`` one or N numbers > 0) and anti-windup remedy."""
    u = m.u_max
    u_max = None
    if u is not None:
        vals = u if isinstance(u, list) else [u]
        if len(vals) not in (1, n) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in vals
        ):
            raise ctx.error("drones.u_max", f"must be a number or {n} numbers (one per drone)")
        u_max = np.array(vals, dtype=float)
        if not np.isfinite(u_max).all() or (u_max <= 0).any():
            raise ctx.error("drones.u_max", f"every limit must be a finite number > 0, got {vals}")
    return Actuation(u_max, m.u_limit, m.anti_windup)
