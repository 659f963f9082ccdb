"""Actuator limits of the double-integrator drones and the law's anti-windup remedy.

A drone's acceleration command ``u_i`` is clipped to ``u_max_i`` (m/s^2) before it reaches
the plant: on its Euclidean norm (``"norm"``, the direction kept) or on each axis
(``"axis"``). While a drone's command is clipped its internal model ``z_i`` (the integral
action of the law) keeps integrating the tracking error and winds up; with
``anti_windup = "conditional"`` the law stops integrating ``z_i`` on the periods its
command was clipped (conditional integration), and resumes once it is not. Periods on
which the safety filter changed the command are held only where integrating would push the
law's next command further from the filtered one (:func:`held_integration`): a swarm the
filter holds in a jam must still build up the pull toward its slots, or the jam is a fixed
point. With ``[safety] conditioning = "back_calculation"`` filtered periods are not held
but conditioned instead (:mod:`formflight.safety.conditioning`); clipped ones still are.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np

from ..errors import ScenarioError, quoted

LimitKind = Literal["norm", "axis"]
AntiWindup = Literal["none", "conditional"]
LIMIT_KINDS: tuple[str, ...] = get_args(LimitKind)
ANTI_WINDUP: tuple[str, ...] = get_args(AntiWindup)


def _choice(field: str, value: object, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ScenarioError(field, f"unknown {quoted(value)}; use one of {', '.join(choices)}")


def held_integration(
    clipped: np.ndarray, filtered: np.ndarray, du: np.ndarray, change: np.ndarray
) -> np.ndarray:
    """The drones (N,) bool whose internal model keeps its value over the period
    (``anti_windup = "conditional"``): those whose command was clipped, and those whose
    command the safety filter changed (``filtered`` (N,) bool, by ``change = u_applied -
    u`` (N, 3) m/s^2) where the period's integration moves the law's command by ``du``
    (N, 3) m/s^2 away from the applied one (``du . change < 0``: the clamping rule of
    anti-windup, integration stopped only while it winds the command further out)."""
    return clipped | (filtered & (np.einsum("ni,ni->n", du, change) < 0.0))


@dataclass(frozen=True, eq=False)
class Actuation:
    """How the law's command reaches a drone: its limit and the anti-windup remedy.

    ``u_max`` (N,) in m/s^2, ``inf`` where a drone has no limit; None: no drone has one.
    """

    u_max: np.ndarray | None = None
    kind: LimitKind = "norm"
    anti_windup: AntiWindup = "none"

    def __post_init__(self) -> None:
        _choice("drones.u_limit", self.kind, LIMIT_KINDS)
        _choice("drones.anti_windup", self.anti_windup, ANTI_WINDUP)
        if self.u_max is not None:
            u = np.array(self.u_max, dtype=float).reshape(-1)
            if np.isnan(u).any() or (u <= 0).any():
                raise ScenarioError("drones.u_max", f"every limit must be > 0 m/s^2, got {u}")
            object.__setattr__(self, "u_max", u)

    @property
    def limited(self) -> bool:
        """Whether any drone's command is clipped by :meth:`saturate`."""
        return self.u_max is not None and bool(np.isfinite(self.u_max).any())

    def saturate(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(u_applied, clipped)``: ``u`` (N, 3) in m/s^2 within the limits, and (N,) bool
        for the drones whose command was beyond them."""
        if self.u_max is None:
            return u, np.zeros(u.shape[0], dtype=bool)
        lim = self.u_max
        if self.kind == "axis":
            out = np.clip(u, -lim[:, None], lim[:, None])
            return out, (np.abs(u) > lim[:, None]).any(axis=1)
        norm = np.linalg.norm(u, axis=1)
        clipped = norm > lim
        scale = np.where(clipped, lim / np.where(clipped, norm, 1.0), 1.0)
        return u * scale[:, None], clipped

    def permuted(self, perm: np.ndarray) -> Actuation:
        u = None if self.u_max is None else self.u_max[perm]
        return Actuation(u, self.kind, self.anti_windup)

    def to_dict(self) -> dict[str, object]:
        u = None if self.u_max is None else [x if np.isfinite(x) else "inf" for x in self.u_max]
        return {"u_max": u, "u_limit": self.kind, "anti_windup": self.anti_windup}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Actuation:
        """The actuation :meth:`to_dict` describes (``"inf"``: no limit)."""
        u = d.get("u_max")
        u_max = None if u is None else np.array([float(x) for x in u])
        return cls(u_max, d.get("u_limit", "norm"), d.get("anti_windup", "none"))
