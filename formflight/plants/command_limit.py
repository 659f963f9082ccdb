"""What a quadrotor can fly: the law's acceleration command limited by the vehicle itself.

RotorPy's SE3 controller turns an acceleration ``u`` into the specific thrust vector
``f = u + g e3`` (m/s^2): its length is the collective thrust per unit mass, its direction
the attitude. Asked for more than the rotors give, clipping each motor cuts thrust and the
attitude moments together and the vehicle tips over; asked for ``f = 0`` (``u = -g e3``)
no attitude exists. :class:`CommandLimit` (``[plant] command_limit = "vehicle"``) keeps
``f`` within what the vehicle flies with attitude authority to spare: the collective
within ``[f_min, f_max]`` (a share :data:`RESERVE` of the thrust range kept free at the
top, of the hover thrust at the bottom, for the attitude moments), the tilt from vertical
at most ``max_tilt``; the vertical component is kept first, the horizontal one scaled down
along its direction. A limited
drone counts as clipped (the anti-windup rule's flag, the ``saturated`` variable).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .vehicle import G

#: the share of the rotors' thrust range kept free below ``f_max``, and of the hover thrust
#: above ``f_min``, for the attitude moments (differential thrust)
RESERVE = 0.2
#: the largest tilt of the thrust from vertical, degrees
MAX_TILT_DEG = 45.0


@dataclass(frozen=True)
class CommandLimit:
    """Bounds on the specific thrust ``f = u + g e3``: ``f_min <= f_z``, ``|f| <= f_max``
    (m/s^2), tilt ``<= max_tilt`` (rad)."""

    f_min: float
    f_max: float
    max_tilt: float

    @classmethod
    def of(cls, params: dict[str, Any]) -> CommandLimit:
        """The limit of a vehicle with RotorPy parameters ``params``."""
        n, k, m = params["num_rotors"], params["k_eta"], params["mass"]
        full = n * k * float(params["rotor_speed_max"]) ** 2 / m
        least = n * k * float(params["rotor_speed_min"]) ** 2 / m
        f_min = least + RESERVE * max(G - least, 0.0)
        f_max = full - RESERVE * (full - least)
        return cls(f_min, f_max, np.deg2rad(MAX_TILT_DEG))

    @property
    def up(self) -> float:
        """The largest upward acceleration it lets through, m/s^2."""
        return self.f_max - G

    @property
    def down(self) -> float:
        """The largest downward acceleration, m/s^2."""
        return G - self.f_min

    @property
    def sideways(self) -> float:
        """The largest horizontal acceleration at zero vertical acceleration, m/s^2."""
        return float(min(G * np.tan(self.max_tilt), np.sqrt(max(self.f_max**2 - G**2, 0.0))))

    @property
    def braking(self) -> float:
        """m/s^2: the largest acceleration it lets through in every direction, the radius
        of the largest ball about hover inside the limit (up to ``f_max``, down to
        ``f_min``, the tilt cone's distance ``g sin(max_tilt)``): a vehicle can brake this
        hard whichever way it flies."""
        return float(min(self.up, self.down, G * np.sin(self.max_tilt)))

    def apply(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(u_limited (N, 3), limited (N,) bool)`` for commands ``u`` (N, 3) m/s^2."""
        f = np.array(u, dtype=float)
        f[:, 2] += G
        fz = np.clip(f[:, 2], self.f_min, self.f_max)
        room = np.minimum(fz * np.tan(self.max_tilt), np.sqrt(self.f_max**2 - fz**2))
        h = np.hypot(f[:, 0], f[:, 1])
        scale = np.ones_like(h)
        over = h > room  # (then h > 0)
        scale[over] = room[over] / h[over]
        out = np.column_stack([f[:, 0] * scale, f[:, 1] * scale, fz - G])
        limited = (fz != f[:, 2]) | (scale < 1.0)
        out[~limited] = u[~limited]  # the same bits where nothing was limited
        return out, limited

    def describe(self) -> str:
        """One line for ``formflight check`` and ``identify``."""
        return (
            f"command limit: specific thrust {self.f_min:.3g}..{self.f_max:.3g} m/s^2 "
            f"(up {self.up:.3g}, down {self.down:.3g} m/s^2), tilt <= "
            f"{np.rad2deg(self.max_tilt):.3g} deg (sideways {self.sideways:.3g} m/s^2 level)"
        )


def vehicle_reach(vehicle: Any) -> float | None:
    """m/s^2: :attr:`CommandLimit.braking` of a vehicle (a ``plants.VehicleSpec``) whose
    command is limited (``command_limit = "vehicle"``); None otherwise (no vehicle, or
    nothing bounds its command)."""
    if vehicle is None or vehicle.command_limit != "vehicle":
        return None
    return CommandLimit.of(vehicle.params).braking
