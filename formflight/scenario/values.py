"""The typed loader of the values a schema cannot check alone.

The ``SkipValidation`` fields of :mod:`formflight.scenario.schema` take several forms
(a number for ``c I3``, one matrix for every drone, one entry per drone, a random draw)
whose sizes depend on ``drones.count``; each function here turns one such value into an
array, or raises a :class:`ScenarioError` naming the exact entry (``drones.dE[2][1]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ScenarioError, quoted
from .messages import join, shown, validate_model
from .schema import RandomMatrixModel


@dataclass
class Ctx:
    """The file being read (None for text): every error names it."""

    source: str | None

    def error(self, path: str, message: str) -> ScenarioError:
        """The error at the dotted field ``path`` of this file."""
        return ScenarioError(path, message, self.source)


def is_number(v: Any) -> bool:
    """An int or float, not a boolean."""
    return isinstance(v, int | float) and not isinstance(v, bool)


def number(ctx: Ctx, v: Any, path: str, what: str = "a number") -> float:
    """A finite number; ``what`` says what is wanted."""
    if not is_number(v):
        raise ctx.error(path, f"must be {what}, got {shown(v)}")
    x = float(v)
    if not math.isfinite(x):
        raise ctx.error(path, f"must be a finite number, got {quoted(v)}")
    return x


def vec3(ctx: Ctx, v: Any, path: str, what: str = "3 numbers [x, y, z]") -> np.ndarray:
    """(3,) from a list of 3 finite numbers."""
    if not isinstance(v, list):
        raise ctx.error(path, f"must be {what}, got {shown(v)}")
    if len(v) != 3:
        raise ctx.error(path, f"has {len(v)} numbers; must be {what}")
    return np.array([number(ctx, x, join(path, i)) for i, x in enumerate(v)])


def mat3(ctx: Ctx, v: Any, path: str) -> np.ndarray:
    """(3, 3) from 3 rows of 3 finite numbers."""
    if not isinstance(v, list) or len(v) != 3:
        got = f"has {len(v)} rows" if isinstance(v, list) else f"got {shown(v)}"
        raise ctx.error(path, f"must be a 3x3 matrix (3 rows of 3 numbers); {got}")
    return np.stack(
        [vec3(ctx, row, join(path, i), "a row of 3 numbers") for i, row in enumerate(v)]
    )


def matrix(ctx: Ctx, v: Any, path: str) -> np.ndarray:
    """A general 2-D matrix of finite numbers (rows of equal length)."""
    if not isinstance(v, list) or not v:
        raise ctx.error(path, f"must be a non-empty list of rows of numbers, got {shown(v)}")
    rows = []
    for i, row in enumerate(v):
        if not isinstance(row, list):
            raise ctx.error(join(path, i), f"must be a row (a list of numbers), got {shown(row)}")
        if len(row) != len(v[0]):
            raise ctx.error(join(path, i), f"has {len(row)} numbers but row 0 has {len(v[0])}")
        rows.append([number(ctx, x, join(join(path, i), j)) for j, x in enumerate(row)])
    return np.array(rows, dtype=float)


def vector(ctx: Ctx, v: Any, path: str) -> np.ndarray:
    """(k,) from a non-empty list of finite numbers."""
    if not isinstance(v, list) or not v:
        raise ctx.error(path, f"must be a non-empty list of numbers, got {shown(v)}")
    return np.array([number(ctx, x, join(path, i)) for i, x in enumerate(v)])


_MATRIX_FORMS = (
    "a number c (meaning c I3 for every drone), a 3x3 matrix for every drone, or a list "
    "with one entry per drone ({n}), each a number or a 3x3 matrix"
)


def per_drone_matrix(ctx: Ctx, v: Any, path: str, n: int) -> tuple[np.ndarray, bool]:
    """``(N, 3, 3)`` stack and whether the value was per drone (a list of N entries)."""
    forms = _MATRIX_FORMS.format(n=n)
    if is_number(v):
        return np.broadcast_to(number(ctx, v, path) * np.eye(3), (n, 3, 3)).copy(), False
    if not isinstance(v, list):
        raise ctx.error(path, f"must be {forms}; got {shown(v)}")
    is_row = [isinstance(x, list) and all(is_number(y) for y in x) for x in v]
    if v and all(is_row) and not any(is_number(x) for x in v):
        return np.broadcast_to(mat3(ctx, v, path), (n, 3, 3)).copy(), False
    if len(v) != n:
        raise ctx.error(
            path,
            f"has {len(v)} entries; a per-drone list needs one per drone "
            f"(drones.count = {n}). Valid: "
            f"{forms}",
        )
    out = np.empty((n, 3, 3))
    for i, x in enumerate(v):
        p = join(path, i)
        out[i] = number(ctx, x, p) * np.eye(3) if is_number(x) else mat3(ctx, x, p)
    return out, True


def _random_matrices(ctx: Ctx, v: dict[str, Any], path: str, n: int) -> np.ndarray:
    """(N, 3, 3) drawn as the ``RandomMatrixModel`` table ``v`` says."""
    m = validate_model(RandomMatrixModel, v, path, ctx.source)
    given = m.model_fields_set
    if m.distribution == "uniform":
        for key in ("mean", "std"):
            if key in given:
                raise ctx.error(join(path, key), "applies to distribution 'normal' only")
        for key in ("low", "high"):
            if key not in given:
                raise ctx.error(join(path, key), "is required for distribution 'uniform'")
        assert m.low is not None and m.high is not None
        if not m.high > m.low:
            raise ctx.error(join(path, "high"), f"must be > low ({m.low:g}), got {m.high:g}")
    else:
        for key in ("low", "high"):
            if key in given:
                raise ctx.error(join(path, key), "applies to distribution 'uniform' only")
        if "std" not in given:
            raise ctx.error(join(path, "std"), "is required for distribution 'normal'")
    rng = np.random.default_rng(m.seed)
    size = {"scalar": (n,), "diagonal": (n, 3), "full": (n, 3, 3)}[m.structure]
    if m.low is not None and m.high is not None:
        draw = rng.uniform(m.low, m.high, size=size)
    else:
        draw = rng.normal(m.mean or 0.0, m.std or 0.0, size=size)
    if m.structure == "scalar":
        return draw[:, None, None] * np.eye(3)
    if m.structure == "diagonal":
        return draw[:, :, None] * np.eye(3)
    return np.asarray(draw)


def uncertainty(ctx: Ctx, v: Any, path: str, n: int) -> tuple[np.ndarray, bool]:
    """Like :func:`per_drone_matrix`, or a seeded random draw (a table), (N, 3, 3)."""
    if isinstance(v, dict):
        return _random_matrices(ctx, v, path, n), True
    return per_drone_matrix(ctx, v, path, n)


def per_drone_gain(ctx: Ctx, v: Any, path: str, n: int) -> np.ndarray:
    """(N,) gains > 0 from one number for every drone or one per drone."""
    if is_number(v):
        x = number(ctx, v, path)
        if x <= 0:
            raise ctx.error(path, f"must be > 0, got {x:g}")
        return np.full(n, x)
    if not isinstance(v, list):
        raise ctx.error(
            path, f"must be a number > 0 or a list of {n} (one per drone), got {shown(v)}"
        )
    if len(v) != n:
        raise ctx.error(
            path,
            f"has {len(v)} entries; give one number for all drones or one "
            f"per drone (drones.count = {n})",
        )
    out = np.array([number(ctx, x, join(path, i)) for i, x in enumerate(v)])
    bad = np.flatnonzero(out <= 0)
    if bad.size:
        raise ctx.error(join(path, int(bad[0])), f"must be > 0, got {out[bad[0]]:g}")
    return out


def vectors(ctx: Ctx, v: Any, path: str, n: int, allow_one: bool = True) -> np.ndarray:
    """``(n, 3)`` from a list of n vectors or (``allow_one``) one vector for all."""
    one = " or one [x, y, z] for all" if allow_one else ""
    if not isinstance(v, list):
        raise ctx.error(
            path, f"must be a list of {n} [x, y, z] (one per drone){one}, got {shown(v)}"
        )
    if allow_one and len(v) == 3 and all(is_number(x) for x in v):
        return np.broadcast_to(vec3(ctx, v, path), (n, 3)).copy()
    if len(v) != n:
        raise ctx.error(
            path, f"has {len(v)} entries; needs one [x, y, z] per drone (drones.count = {n}){one}"
        )
    return np.stack([vec3(ctx, x, join(path, i)) for i, x in enumerate(v)])
