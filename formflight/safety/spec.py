"""The settings of the per-drone safety filter (``[safety] filter = "barrier"``).

A frozen, validated record; the engines resolve it against a scenario's radius, actuator
limits and nominal model (:class:`~formflight.safety.barrier.BarrierParams`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal, get_args

import numpy as np

from ..errors import ScenarioError, quoted

FilterKind = Literal["none", "barrier"]
FILTER_KINDS: tuple[str, ...] = get_args(FilterKind)
#: How a drone knows its neighbours' states: sensed onboard as they are, or received
#: over the ``[network]`` links (late, sometimes lost).
Neighbours = Literal["sensed", "links"]
NEIGHBOUR_SOURCES: tuple[str, ...] = get_args(Neighbours)
#: What the law's internal model does while the filter changes its command: what
#: ``[drones] anti_windup`` says (``"none"``), or conditioned (:mod:`.conditioning`).
Conditioning = Literal["none", "back_calculation"]
CONDITIONINGS: tuple[str, ...] = get_args(Conditioning)
#: The braking acceleration (m/s^2) the barrier assumes when the drones have no
#: actuator limit and the scenario names none.
DEFAULT_BRAKING = 2.0
#: The braking acceleration as a share of the actuator limit ``u_max`` when it is set
#: (the rest is left for the law and for the nominal model's damping).
BRAKING_SHARE = 0.5
#: The sensing radius, in safety radii, when the scenario names none.
DEFAULT_SENSING = 5.0
#: The acceleration a drone assumes of the drones it senses over lossy links, as a multiple
#: of the largest nominal ``|Gamma_nom| u_max`` (room for an input gain twice the nominal).
NEIGHBOUR_SHARE = 2.0


def _positive(field: str, value: object, minimum: float = 0.0, strict: bool = True) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ScenarioError(field, f"must be a number, got {quoted(value)}") from None
    bad = not np.isfinite(x) or (x <= minimum if strict else x < minimum)
    if bad:
        op = ">" if strict else ">="
        raise ScenarioError(field, f"must be a finite number {op} {minimum:g}, got {x:g}")
    return x


@dataclass(frozen=True)
class BarrierFilter:
    """The barrier filter's settings (units: m, s).

    ``sensing_radius``: a drone avoids the drones within it (None: ``DEFAULT_SENSING``
    safety radii). ``gain``: the barrier's class-K gain ``gamma`` in ``dh/dt >= -gamma h``
    (1/s). ``braking``: the deceleration each drone is assumed able to apply, m/s^2 (None:
    ``BRAKING_SHARE`` of the smallest ``u_max``, or ``DEFAULT_BRAKING`` without limits).
    ``vertical_stretch``: the keep-out shape's vertical semi-axis in radii (>= 1: an
    ellipsoid taller than wide, for downwash). ``accel_margin``: the largest difference
    between a drone's true acceleration and its model's, m/s^2, that the barrier
    condition is kept against. ``max_speed``: a speed barrier, m/s; ``"auto"``: the
    largest speed at which two drones first sensed head on can still stop apart (None:
    none, and drones must not meet faster than the sensing radius allows).
    ``neighbours``: ``"sensed"`` (the drones sense each other's states onboard, as they
    are) or ``"links"`` (each drone receives the others' states over the ``[network]``
    links, late or lost: :mod:`.stale`). ``neighbour_accel``: with ``"links"``, the
    largest acceleration a drone assumes of a drone whose state it received some ticks
    ago, m/s^2 (None: ``NEIGHBOUR_SHARE`` times the largest ``|Gamma_nom| u_max``).
    ``conditioning``: the law's internal model while the filter changes its command:
    ``"none"`` (as ``[drones] anti_windup`` says) or ``"back_calculation"`` (given the
    error that would have made the law command what was applied, :mod:`.conditioning`).
    """

    sensing_radius: float | None = None
    gain: float = 4.0
    braking: float | None = None
    vertical_stretch: float = 1.0
    accel_margin: float = 0.0
    max_speed: float | str | None = None
    neighbours: str = "sensed"
    neighbour_accel: float | None = None
    conditioning: str = "none"

    def __post_init__(self) -> None:
        f = "safety."
        if self.sensing_radius is not None:
            object.__setattr__(
                self, "sensing_radius", _positive(f + "sensing_radius", self.sensing_radius)
            )
        object.__setattr__(self, "gain", _positive(f + "gain", self.gain))
        if self.braking is not None:
            object.__setattr__(self, "braking", _positive(f + "braking", self.braking))
        stretch = _positive(f + "vertical_stretch", self.vertical_stretch, 1.0, strict=False)
        object.__setattr__(self, "vertical_stretch", stretch)
        margin = _positive(f + "accel_margin", self.accel_margin, strict=False)
        object.__setattr__(self, "accel_margin", margin)
        if self.max_speed is not None and self.max_speed != "auto":
            if isinstance(self.max_speed, str):
                try:
                    float(self.max_speed)
                except ValueError:
                    raise ScenarioError(
                        f + "max_speed", f'must be m/s or "auto", got {quoted(self.max_speed)}'
                    ) from None
            object.__setattr__(self, "max_speed", _positive(f + "max_speed", self.max_speed))

        if self.neighbours not in NEIGHBOUR_SOURCES:
            raise ScenarioError(
                f + "neighbours",
                f"unknown {quoted(self.neighbours)}; use one of {', '.join(NEIGHBOUR_SOURCES)}",
            )
        if self.conditioning not in CONDITIONINGS:
            raise ScenarioError(
                f + "conditioning",
                f"unknown {quoted(self.conditioning)}; use one of {', '.join(CONDITIONINGS)}",
            )
        if self.neighbour_accel is not None:
            accel = _positive(f + "neighbour_accel", self.neighbour_accel)
            object.__setattr__(self, "neighbour_accel", accel)

    def to_dict(self) -> dict[str, Any]:
        return {"filter": "barrier", **asdict(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BarrierFilter | None:
        """The filter :meth:`to_dict` describes; None for ``filter = "none"`` (or absent)."""
        kind = d.get("filter", "none")
        if kind not in FILTER_KINDS:
            raise ScenarioError(
                "safety.filter", f"unknown {quoted(kind)}; use one of {', '.join(FILTER_KINDS)}"
            )
        if kind == "none":
            given = [k for k in cls.__dataclass_fields__ if d.get(k) is not None]
            if given:
                raise ScenarioError(
                    f"safety.{given[0]}",
                    'is a setting of the barrier filter: set safety.filter = "barrier" too, '
                    "or remove it",
                )
            return None
        names = {k: d[k] for k in cls.__dataclass_fields__ if k in d}
        return cls(**names)
