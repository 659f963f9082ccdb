"""Shows (issue 27): who goes where, and what it costs the safety filter.

    python benchmarks/show.py [--part example|thousand|both] [--drones 1000]
                              [--vehicle double-integrator|crazyflie|both]
                              [--physics-step 0.002]

``example``: ``examples/show.toml`` (100 double integrators, a ground grid, a ring, a
sphere from a points file, a wall, landing; the barrier filter on) flown with
``assign = "optimal"`` and with ``"index"``: the planned straight-line path length (sum
over drones and moves of ``|slot_k - slot_(k-1)|``), the flown path length (sum of
``|p(t + dt) - p(t)|`` over the samples), how long and how hard the filter had to step
in, its infeasible drone-ticks, the closest approach and the samples closer than the
radius, and the wall time.

``thousand``: ``--drones`` drones from a ground grid through three shapes (a sphere, a
wall, a cube lattice) and back, 0.5 m radius, filter on (``benchmarks._shows.big_show``),
as ``--vehicle`` double integrators (u_max 6 m/s^2, law at 50 Hz), RotorPy Crazyflies
(the batched fleet, law at 100 Hz, physics at 500 Hz) or both: the assignment's time, the
flight's wall time against its simulated time, the closest approach and the samples
closer than the radius. "x real time" is the simulated time over the flight's wall time;
"(CPU)" over its CPU time (all threads), the figure a loaded machine keeps.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import xarray as xr

from benchmarks._shows import BIG_TRANSITION, big_show, flown, planned, reassigned
from formflight.engines import simulate, warm_up
from formflight.scenario.build import load_scenario
from formflight.scenario.model import Scenario
from formflight.tables import format_table

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "show.toml"


def _row(label: str, sc: Scenario, ds: xr.Dataset, wall: float) -> list[str]:
    sep = ds.min_separation.values
    radius = sc.safety.radius
    return [
        label,
        f"{planned(sc):,.0f}",
        f"{flown(ds):,.0f}",
        f"{float(ds.attrs['filter_active_s']):.2f}",
        f"{float(ds.attrs['filter_max_change']):.2f}",
        str(int(ds.attrs["filter_infeasible_ticks"])),
        f"{np.nanmin(sep):.3f}",
        str(int((sep < radius).sum())),
        f"{float(np.linalg.norm(ds.e.values[-1], axis=-1).max()):.2e}",
        f"{wall:.2f}",
    ]


HEAD = [
    "assign",
    "planned m",
    "flown m",
    "filter s",
    "max du",
    "infeasible",
    "min sep m",
    "< radius",
    "final |e| m",
    "wall s",
]


def _columns(titles: list[str]) -> list[tuple[str, str]]:
    """``format_table`` columns of string cells: the first left, the rest right aligned."""
    return [(t, f"{'<' if k == 0 else '>'}{max(len(t), 9)}") for k, t in enumerate(titles)]


def example() -> None:
    base = load_scenario(EXAMPLE)
    assert base.show is not None
    rows = []
    for assign in ("optimal", "index"):
        sc = base if assign == "optimal" else reassigned(base, "index")
        start = time.perf_counter()
        ds = simulate(sc)
        rows.append(_row(assign, sc, ds, time.perf_counter() - start))
    print(f"{EXAMPLE.name}: {base.n_drones} drones, {base.simulation.duration:g} s, "
          f"radius {base.safety.radius:g} m, filter on")  # fmt: skip
    print(format_table(_columns(HEAD), rows))


def thousand(n: int, vehicle: str, physics_step: float) -> None:
    start = time.perf_counter()
    sc = big_show(n, vehicle, physics_step)
    plan_s = time.perf_counter() - start
    assert sc.show is not None
    from formflight.shows.plan import assign_points

    slots = sc.show.slots
    cost = []
    for k in range(1, slots.shape[0]):  # each assignment alone, as the plan made it
        t0 = time.perf_counter()
        assign_points(slots[k - 1], sc.show.shapes[k], "optimal")
        cost.append(time.perf_counter() - t0)
    warm_up(["sampled"])
    start, cpu = time.perf_counter(), time.process_time()
    ds = simulate(sc, progress=True)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    sep = ds.min_separation.values
    duration = sc.simulation.duration
    step = f" (physics step {physics_step:g} s)" if sc.vehicle else ""
    print(
        f"{n} {vehicle}s{step}, 4 moves ({BIG_TRANSITION:g} s each) through a sphere, a "
        f"wall and a cube and back, radius {sc.safety.radius:g} m, filter on"
    )
    titles = [
        "plan s", "largest assignment s", "flight wall s", "flight CPU s", "simulated s",
        "x real time", "x real time (CPU)",
        "min sep m", "< radius", "filter s", "infeasible", "max |e| m", "final |e| m",
    ]  # fmt: skip
    e = np.linalg.norm(ds.e.values, axis=-1)
    row = [
        f"{plan_s:.2f}", f"{max(cost):.3f}", f"{wall:.1f}", f"{cpu:.1f}", f"{duration:g}",
        f"{duration / wall:.2f}", f"{duration / cpu:.2f}",
        f"{np.nanmin(sep):.3f}",
        str(int((sep < sc.safety.radius).sum())), f"{float(ds.attrs['filter_active_s']):.1f}",
        str(int(ds.attrs["filter_infeasible_ticks"])), f"{float(e.max()):.3f}",
        f"{float(e[-1].max()):.2e}",
    ]  # fmt: skip
    print(format_table(_columns(titles), [row]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", choices=["example", "thousand", "both"], default="both")
    ap.add_argument("--drones", type=int, default=1000)
    ap.add_argument("--vehicle", choices=["double-integrator", "crazyflie", "both"], default="both")
    ap.add_argument("--physics-step", type=float, default=0.002, help="s, the Crazyflies'")
    a = ap.parse_args()
    if a.part in ("example", "both"):
        example()
    if a.part in ("thousand", "both"):
        for vehicle in ("double-integrator", "crazyflie"):
            if a.vehicle in (vehicle, "both"):
                thousand(a.drones, vehicle, a.physics_step)


if __name__ == "__main__":
    main()
