"""A show's plan: the shapes, who goes where, and when.

The plan is made before the flight, as a show's ground station makes it: the slots of
every shape are handed to the drones once (:func:`make_plan`), from the drones' start
positions for shape 0 and from the previous shape's slots for each schedule entry, and
the plan is stored with the result so that a replay flies the same assignment.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from .schedule import SlotSchedule

AssignMethod = Literal["index", "optimal"]
#: ``"slot"``: the full feedforward of :func:`shows.schedule.feedforward`; ``"model"``:
#: its first term alone; ``"none"``: the moving offset enters the regulation error only
Feedforward = Literal["slot", "model", "none"]
FEEDFORWARDS: tuple[str, ...] = ("slot", "model", "none")


@dataclass(frozen=True, eq=False)
class ShowPlan:
    """Shapes ``shapes`` (K+1, N, 3) m as given (shape 0 the starting formation), the
    ``assignment`` (K+1, N) of each drone to a point of each shape (drone ``i`` flies
    ``shapes[k, assignment[k, i]]``), entry start ``times`` (K,) s and ``transitions``
    (K,) s, how the assignment was made (``assign``) and the ``feedforward`` the law adds.
    """

    shapes: np.ndarray
    assignment: np.ndarray
    times: np.ndarray
    transitions: np.ndarray
    assign: AssignMethod = "index"
    feedforward: Feedforward = "slot"

    @property
    def n_entries(self) -> int:
        return int(self.times.size)

    @property
    def slots(self) -> np.ndarray:
        """(K+1, N, 3) m: each drone's slot in each shape."""
        return np.take_along_axis(self.shapes, self.assignment[..., None], axis=1)

    @property
    def schedule(self) -> SlotSchedule:
        return SlotSchedule(self.times, self.transitions, self.slots)

    @property
    def moving(self) -> bool:
        """Whether any slot moves in flight (a schedule of at least one entry)."""
        return self.n_entries > 0

    def permuted(self, perm: np.ndarray) -> ShowPlan:
        """The plan with drone ``perm[k]`` renamed drone ``k``."""
        return ShowPlan(
            self.shapes, self.assignment[:, perm], self.times, self.transitions,
            self.assign, self.feedforward,
        )  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        return {
            "shapes": self.shapes.tolist(),
            "assignment": self.assignment.tolist(),
            "times": self.times.tolist(),
            "transitions": self.transitions.tolist(),
            "assign": self.assign,
            "feedforward": self.feedforward,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ShowPlan:
        """The plan :meth:`to_dict` describes, exactly (the assignment is not redone)."""
        return cls(
            np.array(d["shapes"], dtype=float).reshape(len(d["shapes"]), -1, 3),
            np.array(d["assignment"], dtype=np.int64),
            np.array(d["times"], dtype=float).reshape(-1),
            np.array(d["transitions"], dtype=float).reshape(-1),
            d.get("assign", "index"),
            d.get("feedforward", "slot"),
        )


def assign_points(starts: np.ndarray, points: np.ndarray, method: AssignMethod) -> np.ndarray:
    """(N,) the point of ``points`` (N, 3) each drone at ``starts`` (N, 3) is given:
    ``"index"`` keeps the order, ``"optimal"`` minimises the sum of squared distances
    (:func:`shows.assign.assign_slots`)."""
    if method == "index":
        return np.arange(points.shape[0])
    from .assign import assign_slots  # scipy and the compiled solver, only when asked

    return np.asarray(assign_slots(starts, points, method), dtype=np.int64)


def make_plan(
    shapes: np.ndarray,
    times: np.ndarray,
    transitions: np.ndarray,
    p_init: np.ndarray,
    assign: AssignMethod,
    feedforward: Feedforward,
) -> ShowPlan:
    """The plan of ``shapes`` (K+1, N, 3): shape 0 assigned from the start positions
    ``p_init`` (N, 3), each next shape from the slots of the previous one
    (:func:`shows.assign.assign_sequence`; its errors name ``shapes[k]``)."""
    if assign == "index":
        assignment = np.broadcast_to(np.arange(shapes.shape[1]), shapes.shape[:2]).copy()
    else:
        from .assign import assign_sequence  # scipy and the compiled solver, only when asked

        assignment = np.stack(assign_sequence(p_init, list(shapes), assign)).astype(np.int64)
    return ShowPlan(shapes, assignment, times, transitions, assign, feedforward)
