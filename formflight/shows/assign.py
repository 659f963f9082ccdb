"""Who flies to which slot: the assignment of a show's slots to its drones.

A show hands its slots to drones before the flight, as a show's ground station does. The
``"optimal"`` assignment minimises the sum of squared travel distances

    J(sigma) = sum_i |slots[sigma(i)] - starts[i]|^2      (m^2)

over the permutations ``sigma`` (the drone ``i`` flies to the slot ``sigma(i)``); its
straight-line paths, flown in step, keep well-separated drones apart (CAPT, Turpin,
Michael & Kumar 2014: :mod:`formflight.shows.capt`). ``"index"`` keeps the given order
(drone ``i`` to slot ``i``).

Two exact solvers, picked by the number of drones (``solver="auto"``):

* ``"dense"`` (N <= :data:`DENSE_MAX`): scipy's ``linear_sum_assignment`` on the full
  (N, N) matrix of squared distances (``O(N^2)`` memory, about ``O(N^3)`` time: 0.4-0.8 s
  of CPU at 1,000 drones, 20-30 s at 3,000 on the 2-core development machine);
* ``"sparse"`` (beyond): :func:`formflight.shows.assign_sparse.sparse_assignment`,
  an exact minimum on a few candidate slots per drone, enlarged by pricing the whole
  matrix against the dual prices until no slot left out could lower the sum; its lower
  bound states the optimality gap (0 up to rounding when it stops normally).

:class:`Assignment` carries the slots, the sum, the lower bound and the gap; the plain
:func:`assign_slots` returns the slots alone. :func:`assign_sequence` chains shapes: each
shape's slots are handed out from where the drones stand when the previous transition ends.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from formflight.errors import ScenarioError

from .assign_sparse import sparse_assignment

Method = Literal["optimal", "index"]
Solver = Literal["auto", "dense", "sparse"]
METHODS: tuple[str, ...] = ("optimal", "index")
SOLVERS: tuple[str, ...] = ("auto", "dense", "sparse")
#: Up to this many drones ``"auto"`` takes the dense solver; beyond, the sparse one
#: (``benchmarks/assignment.py``, CPU time: at 200 drones both take 4-8 ms, at 500 the
#: dense one 61-78 ms and the sparse one 18-24 ms, at 1,000 0.4-0.8 s against 0.06-0.10 s;
#: below this size the dense one also needs no compiled kernel: 2.4 s to compile on a
#: cold numba cache, 0.3 s to load from a warm one).
DENSE_MAX = 250


@dataclass(frozen=True)
class Assignment:
    """An assignment of slots to drones and how good it is.

    ``slot`` (N,) int: the slot of each drone (a permutation of ``0 .. N-1``); ``cost``:
    its sum of squared travel distances in m^2; ``lower_bound``: a lower bound on the
    sum of every assignment in m^2 (the dual bound of the sparse solver; the cost itself
    for the dense solver, exact, and for ``"index"``, which promises nothing: there it is
    0); ``solver``: ``"dense"``, ``"sparse"`` or ``"index"``; ``rounds``: pricing rounds
    of the sparse solver (0 otherwise); ``candidates``: drone-slot pairs the sparse solver
    kept (N^2 for the dense one).
    """

    slot: np.ndarray
    cost: float
    lower_bound: float
    solver: str
    rounds: int = 0
    candidates: int = 0

    @property
    def gap(self) -> float:
        """The optimality gap ``(cost - lower_bound) / cost`` (0 when ``cost`` is 0): how
        much larger than the best possible sum this one may be, as a fraction."""
        if self.cost <= 0.0:
            return 0.0
        return max(0.0, (self.cost - self.lower_bound) / self.cost)


def check_points(name: str, points: object) -> np.ndarray:
    """``points`` as a float (N, 3) array of finite coordinates in m, N >= 1; otherwise a
    :class:`~formflight.errors.ScenarioError` naming ``name`` and the fix."""
    try:
        p = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(name, f"must be an (N, 3) array of numbers in m ({exc})") from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise ScenarioError(name, f"must have shape (N, 3) (x, y, z in m), got {p.shape}")
    if p.shape[0] == 0:
        raise ScenarioError(name, "has no points: give at least one drone")
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ScenarioError(
            name,
            f"{int(bad.sum())} points have a NaN or infinite coordinate (first: point {i}, "
            f"{p[i].tolist()}); give finite coordinates in m",
        )
    return p


def check_distinct(name: str, points: np.ndarray) -> None:
    """Refuse two equal rows of ``points`` (N, 3): two slots in one place (a
    :class:`~formflight.errors.ScenarioError` naming both)."""
    if points.shape[0] < 2:
        return
    order = np.lexsort(points.T[::-1])
    s = points[order]
    same = np.flatnonzero((s[1:] == s[:-1]).all(axis=1))
    if same.size:
        i, j = sorted((int(order[same[0]]), int(order[same[0] + 1])))
        raise ScenarioError(
            name,
            f"{same.size} points repeat an earlier one (first: points {i} and {j}, both "
            f"at {points[i].tolist()} m); every slot must be a distinct point",
        )


def _check_pair(starts: object, slots: object, field: str = "slots") -> tuple[np.ndarray, ...]:
    a = check_points("starts", starts)
    b = check_points(field, slots)
    if b.shape[0] != a.shape[0]:
        raise ScenarioError(
            field,
            f"has {b.shape[0]} slots for {a.shape[0]} drones; give one slot per drone",
        )
    check_distinct(field, b)
    return a, b


def sum_squares(starts: np.ndarray, slots: np.ndarray, slot: np.ndarray) -> float:
    """The sum of squared travel distances in m^2 of drones at ``starts`` (N, 3) m flying
    to ``slots[slot]`` (``slot`` (N,) int)."""
    d = slots[slot] - starts
    return float(np.einsum("ij,ij->", d, d))


def path_length(starts: np.ndarray, slots: np.ndarray, slot: np.ndarray) -> float:
    """The total straight-line path length in m of drones at ``starts`` (N, 3) m flying to
    ``slots[slot]`` (``slot`` (N,) int)."""
    return float(np.linalg.norm(slots[slot] - starts, axis=1).sum())


def solve_assignment(
    starts: np.ndarray, slots: np.ndarray, method: Method = "optimal", solver: Solver = "auto"
) -> Assignment:
    """The slot of each drone, with its sum of squared distances and optimality gap.

    ``starts`` (N, 3) m: where the drones are; ``slots`` (N, 3) m: the shape's slots,
    distinct points. ``method`` ``"optimal"`` minimises the sum of squared travel
    distances (``solver``: ``"dense"``, ``"sparse"``, or ``"auto"`` by
    :data:`DENSE_MAX`); ``"index"`` keeps drone ``i`` on slot ``i``. Raises
    :class:`~formflight.errors.ScenarioError` (a ``ValueError``) for mismatched shapes,
    NaN, no drones, repeated slots or an unknown method, before any work.
    """
    import scipy.optimize
    import scipy.spatial.distance

    if method not in METHODS:
        raise ScenarioError("assign", f"unknown method {method!r}; choose one of {METHODS}")
    if solver not in SOLVERS:
        raise ScenarioError("solver", f"unknown solver {solver!r}; choose one of {SOLVERS}")
    a, b = _check_pair(starts, slots)
    n = a.shape[0]
    if method == "index":
        slot = np.arange(n, dtype=np.int64)
        return Assignment(slot, sum_squares(a, b, slot), 0.0, "index")
    if solver == "dense" or (solver == "auto" and n <= DENSE_MAX):
        cost = scipy.spatial.distance.cdist(a, b, "sqeuclidean")
        _, col = scipy.optimize.linear_sum_assignment(cost)
        slot = col.astype(np.int64)
        total = sum_squares(a, b, slot)
        return Assignment(slot, total, total, "dense", candidates=n * n)
    sp = sparse_assignment(a, b)
    return Assignment(
        sp.slot, sum_squares(a, b, sp.slot), sp.lower_bound, "sparse", sp.rounds, sp.candidates
    )


def assign_slots(starts: np.ndarray, slots: np.ndarray, method: Method = "optimal") -> np.ndarray:
    """The slot index of each drone, shape (N,) int.

    ``starts`` (N, 3) m, ``slots`` (N, 3) m (distinct points); ``"optimal"``: the
    assignment of least sum of squared travel distances (exact: :func:`solve_assignment`
    says its gap), ``"index"``: ``0 .. N-1``. The drone ``i`` flies to
    ``slots[result[i]]``.
    """
    return solve_assignment(starts, slots, method).slot


def assign_sequence(
    starts: np.ndarray, shapes: Sequence[np.ndarray], method: Method = "optimal"
) -> list[np.ndarray]:
    """The slot index of each drone in each shape of a sequence, a list of (N,) int.

    ``starts`` (N, 3) m; ``shapes``: (N, 3) arrays of slots in m, flown in turn. The
    slots of shape ``k`` are handed out from where the drones stand when the transition
    to shape ``k - 1`` ends (``shapes[k - 1][result[k - 1]]``; ``starts`` for the first).
    Every shape is checked before any is assigned (the error names ``shapes[k]``).
    """
    if method not in METHODS:
        raise ScenarioError("assign", f"unknown method {method!r}; choose one of {METHODS}")
    a = check_points("starts", starts)
    checked = []
    for k, shape in enumerate(shapes):
        _, b = _check_pair(a, shape, f"shapes[{k}]")
        checked.append(b)
    out: list[np.ndarray] = []
    here = a
    for b in checked:
        slot = solve_assignment(here, b, method).slot
        out.append(slot)
        here = b[slot]
    return out
