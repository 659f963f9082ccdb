"""The schema of shapes: named shapes, the ``[formation]`` table and its schedule.

Part of :mod:`formflight.scenario.schema` (which re-exports these models), kept apart
so that a show's ``[[formation.schedule]]`` entries sit beside the shapes they reuse.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, SkipValidation

Vec3 = tuple[float, float, float]
#: the most entries a ``[[formation.schedule]]`` may hold
MAX_SCHEDULE = 1000


#: the ``[formation]`` keys of a show (not the starting shape's)
SHOW_KEYS = ("schedule", "assign", "feedforward")


#: every table of a scenario file: strict types, no unknown keys, finite numbers
STRICT = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)


class StrictModel(BaseModel):
    """A table of a scenario file (:data:`STRICT`)."""

    model_config = STRICT


ShapeName = Literal["wedge", "v", "line", "ring", "grid"]


class ShapeParams(StrictModel):
    spacing: float = Field(5.0, gt=0, description="distance between neighbours in m (> 0)")
    drop: float | None = Field(None, description="wedge: height lost per rank in m (default 0)")
    radius: float | None = Field(
        None, gt=0, description="ring: radius in m (default: from spacing)"
    )
    columns: int | None = Field(
        None, ge=1, description="grid: drones per row (default ceil sqrt N)"
    )
    axis: Literal["x", "y", "z"] | None = Field(None, description="line: direction (default x)")
    heading_deg: float = Field(0.0, description="turn the shape about z, degrees (0: fly +y)")
    centre: SkipValidation[Vec3] = Field(
        (0.0, 0.0, 0.0), description="added to every point, m (3 numbers)"
    )
    jitter: float = Field(0.0, ge=0, description="uniform random displacement per axis, +/- m")
    seed: int | None = Field(
        None, ge=0, le=2**63 - 1, description="seed of the jitter (>= 0; needed when jitter > 0)"
    )


class ShapeModel(ShapeParams):
    """Points in a named shape (used for initial positions)."""

    shape: ShapeName = Field(description="wedge (or v), line, ring or grid")


class ScheduleEntryModel(ShapeParams):
    """From time ``t``, a new shape reached over ``transition`` seconds (quintic profile)."""

    t: float = Field(ge=0, description="when the move to this shape starts, s (>= 0)")
    transition: float = Field(gt=0, description="how long the move takes, s (> 0)")
    offsets: SkipValidation[list[Vec3]] | None = Field(
        None, description="one [x, y, z] point per drone, in m"
    )
    shape: ShapeName | None = Field(None, description="wedge (or v), line, ring or grid")
    file: str | None = Field(
        None,
        description="a .csv (x, y, z per line; a header line allowed) or .npy (N x 3) file "
        "of points, relative to the scenario file",
    )
    scale: float = Field(1.0, gt=0, description="points multiplied by this (file, offsets)")
    rotation: SkipValidation[float | Vec3] = Field(
        0.0,
        description="points turned by this many degrees about z, or by [x, y, z] degrees "
        "about x, then y, then z (file, offsets)",
    )


class FormationModel(ShapeParams):
    """Formation offsets ``p_fi``: explicit ``offsets`` or a named ``shape``; a show's
    ``schedule`` of shapes flown after it, and how slots are handed to drones."""

    offsets: SkipValidation[list[Vec3]] | None = Field(
        None, description="one [x, y, z] offset per drone, in m"
    )
    shape: ShapeName | None = Field(None, description="wedge (or v), line, ring or grid")
    schedule: list[ScheduleEntryModel] | None = Field(
        None, max_length=MAX_SCHEDULE, description="shapes flown in turn, in increasing t"
    )
    assign: Literal["index", "optimal"] = Field(
        "index",
        description="which drone takes which slot: in order (index), or the least sum of "
        "squared travel distances (optimal), at the start and at every schedule entry",
    )
    feedforward: Literal["slot", "model", "none"] = Field(
        "slot",
        description="what a moving slot adds to the command: the full feedforward (slot), "
        "its nominal-model term only (model), or nothing (none)",
    )
