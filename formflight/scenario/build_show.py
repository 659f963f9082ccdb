"""A show's ``[formation]`` keys into a plan: the shapes of ``[[formation.schedule]]``
(named shapes, inline ``offsets`` or a ``file`` of points), their timing checked, and the
slots assigned (``formation.assign``) before the flight (:mod:`formflight.shows.plan`)."""

from __future__ import annotations

import io
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ScenarioError
from ..shows.plan import ShowPlan, make_plan
from ..shows.schedule import schedule_error
from .files import referenced_bytes
from .messages import join
from .shape_schema import FormationModel, ScheduleEntryModel, ShapeParams
from .values import Ctx, is_number, vec3, vectors

#: the largest points file read (bytes): 10,000 points of three numbers fit many times
MAX_POINTS_BYTES = 64 * 2**20
#: keys of an entry that apply to every kind of points (the rest: named shapes only)
_ANY_KIND = {"t", "transition", "offsets", "shape", "file", "scale", "rotation", "centre"}

ShapePoints = Callable[[Ctx, ShapeParams, str, str, int], np.ndarray]


def build_show(
    ctx: Ctx,
    m: FormationModel,
    formation: np.ndarray,
    p_start: np.ndarray,
    shape_points: ShapePoints,
) -> tuple[np.ndarray, ShowPlan | None]:
    """The formation each drone starts in (N, 3) and the show's plan, or ``formation``
    unchanged and None when the file has no schedule and ``assign = "index"``.
    ``p_start`` (N, 3) m: the drones' start positions relative to the leader's. Entries
    starting after the flight ends are allowed (``formflight check`` says so)."""
    if not m.schedule and m.assign == "index":
        return formation, None
    n = formation.shape[0]
    shapes = [formation]
    for k, entry in enumerate(m.schedule or []):
        shapes.append(entry_points(ctx, entry, join("formation.schedule", k), n, shape_points))
    times = np.array([e.t for e in m.schedule or []], dtype=float)
    transitions = np.array([e.transition for e in m.schedule or []], dtype=float)
    err = schedule_error(times, transitions)
    if err is not None:
        k, key, message = err
        raise ctx.error(join(join("formation.schedule", k), key), message)
    try:
        plan = make_plan(np.stack(shapes), times, transitions, p_start, m.assign, m.feedforward)
    except ScenarioError as exc:  # the assignment's: shapes[k] is this file's entry k - 1
        found = re.fullmatch(r"shapes\[(\d+)\]", exc.field)
        k = -1 if found is None else int(found.group(1))
        where = "formation" if k <= 0 else join("formation.schedule", k - 1)
        raise ctx.error(where, f"formation.assign = {m.assign!r}: {exc.message}") from None
    return plan.slots[0], plan


def entry_points(
    ctx: Ctx, m: ScheduleEntryModel, path: str, n: int, shape_points: ShapePoints
) -> np.ndarray:
    """(N, 3) m: one schedule entry's points, scaled, turned, then moved by ``centre``."""
    kinds = [k for k in ("offsets", "shape", "file") if getattr(m, k) is not None]
    if len(kinds) != 1:
        what = "both " + " and ".join(repr(k) for k in kinds) if kinds else "none"
        raise ctx.error(
            path, f"needs one of 'offsets', 'shape' or 'file' (points per drone), got {what}"
        )
    given = set(m.model_fields_set)
    if m.shape is None:
        extra = sorted(given - _ANY_KIND)
        if extra:
            raise ctx.error(join(path, extra[0]), "applies to a named 'shape' only")
    if m.shape is not None:
        plain = m.model_copy(update={"centre": (0.0, 0.0, 0.0)})
        pts = shape_points(ctx, plain, m.shape, path, n)
    elif m.offsets is not None:
        pts = vectors(ctx, m.offsets, join(path, "offsets"), n, allow_one=False)
    else:
        pts = read_points(ctx, str(m.file), join(path, "file"), n)
    pts = pts * m.scale
    pts = pts @ rotation_matrix(ctx, m.rotation, join(path, "rotation")).T
    centre = vec3(ctx, list(m.centre), join(path, "centre"))
    return np.asarray(pts + centre, dtype=float)


def rotation_matrix(ctx: Ctx, rotation: Any, path: str) -> np.ndarray:
    """(3, 3): ``rotation`` degrees about z, or ``[x, y, z]`` degrees about x, y, then z."""
    if is_number(rotation):
        angles = [0.0, 0.0, float(rotation)]
    elif isinstance(rotation, list | tuple) and len(rotation) == 3:
        angles = [float(a) for a in vec3(ctx, list(rotation), path)]
    else:
        raise ctx.error(path, "must be degrees about z, or [x, y, z] degrees")
    if not all(math.isfinite(a) for a in angles):
        raise ctx.error(path, "must be finite degrees")
    cx, cy, cz = (math.cos(math.radians(a)) for a in angles)
    sx, sy, sz = (math.sin(math.radians(a)) for a in angles)
    rx = np.array([[1.0, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1.0, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1.0]])
    return np.asarray(rz @ ry @ rx)


def read_points(ctx: Ctx, name: str, path: str, n: int) -> np.ndarray:
    """(N, 3) points of a ``.csv`` (x, y, z or x, y per line, comma separated, one header
    line allowed) or ``.npy`` file, relative to the scenario file's folder (or from a
    campaign's bundle: :func:`scenario.files.referenced_bytes`); two columns put the
    points in the plane z = 0."""
    suffix = Path(name).suffix.lower()
    if suffix not in (".csv", ".npy"):
        raise ctx.error(path, f"{name}: give a .csv or .npy file of points")
    try:
        data = referenced_bytes(ctx, path, name)
    except ScenarioError as exc:
        raise ctx.error(path, exc.message) from None
    if len(data) > MAX_POINTS_BYTES:
        raise ctx.error(path, f"{name}: larger than {MAX_POINTS_BYTES >> 20} MiB")
    try:
        if suffix == ".npy":
            pts = np.load(io.BytesIO(data), allow_pickle=False)
        else:
            text = data.decode("utf-8").splitlines()
            first = text[0].split(",") if text else []
            skip = 0 if first and all(_numeric(c) for c in first) else 1
            pts = np.loadtxt(text[skip:], delimiter=",", ndmin=2, dtype=float)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise ctx.error(path, f"{name}: not a table of numbers ({exc})") from None
    pts = np.asarray(pts, dtype=float)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ctx.error(path, f"{name}: has shape {pts.shape}; give N rows of x, y, z")
    if pts.shape[0] != n:
        raise ctx.error(
            path, f"{name}: has {pts.shape[0]} points; needs one per drone (drones.count = {n})"
        )
    if not np.isfinite(pts).all():
        raise ctx.error(path, f"{name}: holds a non-finite number")
    if pts.shape[1] == 2:
        pts = np.column_stack([pts, np.zeros(n)])
    return pts


def _numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
