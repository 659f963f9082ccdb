"""What a :class:`~formflight.scenario.model.Scenario` requires of its show's plan
(:class:`formflight.shows.plan.ShowPlan`): shapes of its drones, a permutation of each
shape's points, a timing that :func:`formflight.shows.schedule.schedule_error` passes,
and the starting formation its first shape's slots (both engines fly every plan)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ScenarioError
from ..shows.plan import FEEDFORWARDS, ShowPlan
from ..shows.schedule import schedule_error


def show_error(plan: ShowPlan, formation: np.ndarray) -> None:
    """Raise the first reason ``plan`` cannot be flown with ``formation`` (N, 3)."""
    n = formation.shape[0]
    k1 = plan.times.shape[0] + 1
    if plan.shapes.shape != (k1, n, 3) or not np.isfinite(plan.shapes).all():
        raise ScenarioError(
            "formation.schedule", f"needs {k1} shapes of {n} finite [x, y, z] points"
        )
    if plan.transitions.shape != plan.times.shape:
        raise ScenarioError("formation.schedule", "needs one transition per entry")
    order = np.sort(plan.assignment, axis=1) if plan.assignment.size else plan.assignment
    if plan.assignment.shape != (k1, n) or (order != np.arange(n)).any():
        raise ScenarioError(
            "formation.assign", "each shape's slots must go one to each drone (a permutation)"
        )
    if plan.assign not in ("index", "optimal"):
        raise ScenarioError("formation.assign", f"is {plan.assign!r}; give index or optimal")
    if plan.feedforward not in FEEDFORWARDS:
        raise ScenarioError(
            "formation.feedforward", f"is {plan.feedforward!r}; give {', '.join(FEEDFORWARDS)}"
        )
    err = schedule_error(plan.times, plan.transitions)
    if err is not None:
        k, key, message = err
        raise ScenarioError(f"formation.schedule[{k}].{key}", message)
    if not np.array_equal(plan.slots[0], formation):
        raise ScenarioError(
            "formation.offsets", "differs from the show's first shape as assigned to the drones"
        )


def show_dict(plan: ShowPlan | None) -> dict[str, Any]:
    """The ``show`` entry of :meth:`Scenario.to_dict` (nothing without a plan)."""
    return {} if plan is None else {"show": plan.to_dict()}


def show_from_dict(d: dict[str, Any]) -> ShowPlan | None:
    return None if "show" not in d else ShowPlan.from_dict(d["show"])
