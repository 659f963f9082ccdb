"""The ``[leader]`` table: a Remark-1 path (polynomial and sinusoids) or explicit matrices."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.leader_spec import LeaderSpec, Sinusoid, closed_form_if_needed
from .messages import join
from .schema import MAX_Q, LeaderModel, PolynomialModel, SinusoidModel
from .values import Ctx, is_number, matrix, number, vec3, vector


class LeaderParts(NamedTuple):
    """The leader of a file, not yet checked for decaying modes.

    ``S0`` (q, q), ``W0`` (3, q), ``r0`` (q,); ``minpoly``: ``alpha_0`` in closed form when
    it is needed (a Remark-1 path with many modes), else None.
    """

    S0: np.ndarray
    W0: np.ndarray
    r0: np.ndarray
    minpoly: np.ndarray | None
    name: str


def build_leader(ctx: Ctx, m: LeaderModel) -> LeaderParts:
    """The leader of the ``[leader]`` table ``m``."""
    explicit = [k for k in ("S0", "W0", "r0") if getattr(m, k) is not None]
    remark = [k for k in ("polynomial", "sinusoids") if getattr(m, k) is not None]
    if explicit and remark:
        raise ctx.error(
            "leader",
            f"give either a path ({' and '.join(remark)}) or the "
            f"matrices S0, W0, r0, not both (found {', '.join(explicit)})",
        )
    if explicit:
        return _explicit(ctx, m)
    if not remark:
        raise ctx.error(
            "leader", "needs a path ('polynomial' and/or 'sinusoids') or the matrices S0, W0 and r0"
        )
    return _remark_path(ctx, m)


def _explicit(ctx: Ctx, m: LeaderModel) -> LeaderParts:
    for k in ("S0", "W0", "r0"):
        if getattr(m, k) is None:
            raise ctx.error(
                f"leader.{k}",
                "is required with an explicit leader (S0 q x q, W0 3 x q, r0 q numbers)",
            )
    if isinstance(m.S0, list) and len(m.S0) > MAX_Q:
        raise ctx.error(
            "leader.S0",
            f"has {len(m.S0)} rows; an explicit exosystem may have at most q = {MAX_Q} states "
            "(a Remark-1 path needs at most 45)",
        )
    S0 = matrix(ctx, m.S0, "leader.S0")
    q = S0.shape[0]
    if S0.shape != (q, q):
        raise ctx.error("leader.S0", f"must be square (q x q), got {S0.shape[0]} x {S0.shape[1]}")
    W0 = matrix(ctx, m.W0, "leader.W0")
    if W0.shape != (3, q):
        raise ctx.error(
            "leader.W0",
            f"must be 3 x {q} (3 rows, one column per state of "
            f"S0), got {W0.shape[0]} x {W0.shape[1]}",
        )
    r0 = vector(ctx, m.r0, "leader.r0")
    if r0.shape != (q,):
        raise ctx.error(
            "leader.r0", f"must have {q} numbers (one per state of S0), got {r0.shape[0]}"
        )
    return LeaderParts(S0, W0, r0, None, m.name or "explicit leader")


def _sinusoid(ctx: Ctx, s: SinusoidModel, path: str) -> Sinusoid:
    if s.axis is not None:
        amp = number(ctx, s.amplitude, join(path, "amplitude"), "a number (with 'axis')")
        ph = number(ctx, s.phase, join(path, "phase"), "a number (with 'axis')")
        return Sinusoid.on_axis(s.axis, amp, s.omega, ph)
    a3 = vec3(
        ctx,
        s.amplitude,
        join(path, "amplitude"),
        "3 numbers [x, y, z] (or give 'axis' and one number)",
    )
    phase3 = (
        np.full(3, number(ctx, s.phase, join(path, "phase")))
        if is_number(s.phase)
        else vec3(ctx, s.phase, join(path, "phase"), "a number or 3 numbers")
    )
    return Sinusoid(s.omega, (a3[0], a3[1], a3[2]), (phase3[0], phase3[1], phase3[2]))


def _remark_path(ctx: Ctx, m: LeaderModel) -> LeaderParts:
    poly = m.polynomial or PolynomialModel()
    sins = tuple(
        _sinusoid(ctx, s, f"leader.sinusoids[{j}]") for j, s in enumerate(m.sinusoids or [])
    )
    spec = LeaderSpec((tuple(poly.x), tuple(poly.y), tuple(poly.z)), sins, m.name or "leader")
    with np.errstate(all="ignore"):
        try:
            S0, W0, r0, alpha = spec.realisation()
        except (OverflowError, ValueError, FloatingPointError) as exc:
            raise ctx.error("leader", f"cannot be built: numbers too large ({exc})") from None
    for name, arr in (("leader.sinusoids", S0), ("leader", W0)):
        if not np.all(np.isfinite(arr)):
            raise ctx.error(
                name, "gives non-finite exosystem matrices: a coefficient or amplitude is too large"
            )
    return LeaderParts(S0, W0, r0, closed_form_if_needed(S0, alpha), spec.name)
