"""Compiling the kernels before a run: once per process, said aloud when the cache is cold.

The compiled kernels (:mod:`formflight.kernels`, numba, ``cache=True``) are compiled on a
first run and loaded from numba's cache afterwards. :func:`warm_up` compiles (or loads)
those of the modes asked for on a tiny problem, so that a run's wall time and its progress
bar's estimate are the run's, not the compiler's; when numba's cache holds none of them
(:func:`cache_is_cold`) it first says so in one line. Each mode is prepared only when a run
needs it: a continuous run does not compile the sampled tick, nor, unless its integrator
is implicit (Radau, BDF), the frozen-gain Jacobian (the kernel set ``"implicit"``).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from ..blas import single_threaded

MODES = ("continuous", "sampled")
#: About how long compiling each mode's kernels alone takes with a cold cache (s, the
#: 2-core development machine, 2026-12-24: continuous 25-43 s, sampled 37 s, both 36-57 s,
#: the longer ones with the other core busy; the middle is quoted); ``"implicit"``: the
#: Jacobian of continuous runs with Radau or BDF (18 s measured on the shared machine);
#: ``"quadrotor"``: the batched RotorPy fleet (plants.BatchedFleet; 7.3 s measured);
#: ``"lean"``: a swarm drone process's compiled period (``kernels.lean``; 40 s measured,
#: compiled by ``runtime.lean.warm_lean``, not by :func:`warm_up`).
COMPILE_S = {
    "continuous": 35, "sampled": 32, "implicit": 20, "safety": 20, "quadrotor": 8, "lean": 40,
}  # fmt: skip
#: Seconds of :data:`COMPILE_S` that the continuous and sampled modes share (the gains,
#: the separation): compiled once when a run needs both.
SHARED_S = 20


def compile_seconds(modes: Sequence[str]) -> int:
    """About how long compiling the kernels of ``modes`` takes with a cold cache (s)."""
    both = sum(m in modes for m in MODES) == len(MODES)
    return sum(COMPILE_S[m] for m in modes) - (SHARED_S if both else 0)


def _kernels(mode: str) -> list[Any]:
    """The dispatchers a run of ``mode`` calls from Python (their callees compile with them)."""
    from .. import kernels
    from ..kernels.separation import closest_pairs_grid  # every result dataset's separation

    if mode == "continuous":
        return [kernels.swarm_rhs, closest_pairs_grid]
    if mode == "implicit":
        return [kernels.swarm_jacobian]
    if mode == "lean":  # a swarm drone process's period (runtime.lean)
        from ..kernels.lean import period, run

        return [period, run]
    if mode == "quadrotor":  # the batched RotorPy fleet (plants.BatchedFleet)
        from ..kernels.quadrotor import fleet_advance

        return [fleet_advance]
    if mode == "safety":
        from ..kernels.safety import filter_range, moved_apart, needs_model, sensed_neighbours
        from ..kernels.safety_condition import condition_range
        from ..kernels.safety_estimate import estimate_model, estimate_update

        return [
            sensed_neighbours, moved_apart, needs_model, filter_range, estimate_update,
            estimate_model, condition_range,
        ]  # fmt: skip
    return [
        closest_pairs_grid,
        kernels.swarm_moved,
        kernels.swarm_refresh,
        kernels.swarm_innovations,
        kernels.swarm_drones,
        kernels.swarm_control,
        kernels.swarm_leader,
    ]


def _in_memory(mode: str) -> bool:
    return all(k.overloads for k in _kernels(mode))


def _cached(dispatcher: Any) -> bool:
    """Whether numba's cache holds compiled code of ``dispatcher`` for its current source."""
    try:
        return bool(dispatcher._cache._cache_file._load_index())
    except (AttributeError, OSError, ValueError, EOFError):  # no cache (or unreadable)
        return False


def cache_is_cold(modes: Iterable[str] = MODES) -> bool:
    """True when a kernel of ``modes`` is neither compiled in this process nor in the cache."""
    return any(not _in_memory(m) and not all(map(_cached, _kernels(m))) for m in modes)


def say(line: str) -> None:
    """The notice on standard error."""
    print(line, file=sys.stderr, flush=True)


def warm_up(
    modes: Sequence[str] = MODES,
    notice: Callable[[str], None] | None = say,
    separation: bool = True,
) -> None:
    """Compile every kernel of ``modes`` (of :data:`MODES`, and ``"implicit"``: the
    Jacobian of the implicit integrators) or load it from numba's cache, on a tiny problem.

    Modes already compiled in this process are skipped (a second call is free). When
    numba's cache is cold, ``notice`` (default: a line on standard error; None: silent)
    gets one line first: ``compiling the kernels once (about N s ...); later runs load
    them from the cache`` (:func:`compile_seconds`). Processes started afterwards (one
    per drone) find them cached. ``separation``: the closest-pairs grid of result datasets
    too (loading it from the cache alone takes ~0.3 s; :func:`prepare` asks for it only for
    runs that use it, or when it is not cached yet).
    """
    todo = [m for m in modes if not _in_memory(m)]
    if not todo:
        return
    if notice is not None and cache_is_cold(todo):
        notice(
            f"compiling the kernels once (about {compile_seconds(todo)} s on 2 cores, longer "
            "on a busy machine); later runs load them from the cache"
        )
    import numpy as np

    from ..kernels.separation import closest_pairs_grid
    from ..scenario.model import paper_scenario
    from .sampled import simulate_sampled

    if "continuous" in todo or "implicit" in todo:  # scipy.integrate: 0.1 s of imports
        from .continuous import simulate_continuous

    sc = paper_scenario(1).with_settings(duration=0.05, sample_interval=0.05)
    with single_threaded():
        if separation:  # the paper's six drones do not need it (results.separation)
            closest_pairs_grid(np.zeros((1, 2, 3)))
        for mode in todo:
            if mode == "continuous":
                simulate_continuous(sc)
            elif mode == "implicit":
                simulate_continuous(sc.with_settings(method="BDF"))
            elif mode == "safety":  # the paper's drones start 5 m apart: all sensed
                sampled = sc.with_settings(mode="sampled")
                filtered = sampled.with_safety(
                    radius=1.0, filter="barrier", conditioning="back_calculation"
                )  # (the first ticks filter: conditioning's kernel too)
                simulate_sampled(filtered)
            elif mode == "quadrotor":
                _fly_a_quadrotor()
            else:
                simulate_sampled(sc.with_settings(mode="sampled"))


def _fly_a_quadrotor() -> None:
    """One period of one batched vehicle in a Dryden gust (every branch compiled)."""
    import numpy as np

    from ..plants import BatchedFleet, VehicleSpec, WindSpec

    spec = VehicleSpec(wind=WindSpec("dryden"), fleet="batched")
    BatchedFleet(spec, np.zeros((1, 3)), np.zeros((1, 3)), 0.01).advance(
        0.0, np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3))
    )


def prepare(scenarios: Iterable[Any], notice: Callable[[str], None] | None = say) -> None:
    """:func:`warm_up` the modes that the compiled (``riccati = "fast"``) ones of
    ``scenarios`` run, in the order first needed, and the ``"implicit"`` kernels for a
    continuous run with an implicit integrator; the separation's grid when a run has
    :data:`~formflight.results.separation.GRID_FROM` drones or more (or numba's cache
    does not hold it: a first run compiles every kernel)."""
    from ..kernels.separation import closest_pairs_grid
    from ..results.separation import GRID_FROM
    from .jacobian import IMPLICIT_METHODS

    scenarios = list(scenarios)
    modes = []
    for sc in scenarios:
        s = sc.simulation
        if s.riccati == "fast":
            modes.append(s.mode)
            if s.mode == "continuous" and s.method in IMPLICIT_METHODS:
                modes.append("implicit")
            if sc.safety.filter is not None:
                modes.append("safety")
            if sc.vehicle is not None and sc.vehicle.batched(sc.n_drones):
                modes.append("quadrotor")
    grid = any(sc.n_drones >= GRID_FROM for sc in scenarios) or not _cached(closest_pairs_grid)
    warm_up(list(dict.fromkeys(modes)), notice, separation=grid)
