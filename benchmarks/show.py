"""Shows (issue 27): who goes where, and what it costs the safety filter.

    python benchmarks/show.py [--part example|thousand|both] [--drones 1000]

``example``: ``examples/show.toml`` (100 double integrators, a ground grid, a ring, a
sphere from a points file, a wall, landing; the barrier filter on) flown with
``assign = "optimal"`` and with ``"index"``: the planned straight-line path length (sum
over drones and moves of ``|slot_k - slot_(k-1)|``), the flown path length (sum of
``|p(t + dt) - p(t)|`` over the samples), how long and how hard the filter had to step
in, its infeasible drone-ticks, the closest approach and the samples closer than the
radius, and the wall time.

``thousand``: ``--drones`` double integrators (u_max 6 m/s^2) from a ground grid through
three shapes (a sphere, a wall, a cube lattice) and back, 0.5 m radius, filter on: the
assignment's time, the flight's wall time against its simulated time, the closest
approach and the samples closer than the radius. "x real time (CPU)" is the simulated
time over the flight's CPU time (all threads), the figure a loaded machine keeps.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import xarray as xr

from formflight.engines import simulate
from formflight.scenario.build import load_scenario
from formflight.scenario.model import Scenario
from formflight.tables import format_table

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "show.toml"


def _sphere(count: int, radius: float) -> np.ndarray:
    """(count, 3) m: a Fibonacci sphere (as examples/show_points.py writes it)."""
    k = np.arange(count)
    z = 1.0 - (2.0 * k + 1.0) / count
    r = np.sqrt(1.0 - z * z)
    turn = np.pi * (3.0 - np.sqrt(5.0)) * k
    return radius * np.column_stack([r * np.cos(turn), r * np.sin(turn), z])


def _flown(ds: xr.Dataset) -> float:
    """m: the drones' flown path lengths summed, from the samples."""
    p = ds.p.values
    return float(np.linalg.norm(np.diff(p, axis=0), axis=-1).sum())


def _planned(sc: Scenario) -> float:
    """m: the straight moves between each drone's slots, summed (the plan's length)."""
    assert sc.show is not None
    slots = sc.show.slots
    first = np.linalg.norm(slots[0] - (sc.p_init - sc.leader.W0 @ sc.leader.r0), axis=-1).sum()
    return float(first + np.linalg.norm(np.diff(slots, axis=0), axis=-1).sum())


def _row(label: str, sc: Scenario, ds: xr.Dataset, wall: float) -> list[str]:
    sep = ds.min_separation.values
    radius = sc.safety.radius
    return [
        label,
        f"{_planned(sc):,.0f}",
        f"{_flown(ds):,.0f}",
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
        sc = base if assign == "optimal" else _reassigned(base, "index")
        start = time.perf_counter()
        ds = simulate(sc)
        rows.append(_row(assign, sc, ds, time.perf_counter() - start))
    print(f"{EXAMPLE.name}: {base.n_drones} drones, {base.simulation.duration:g} s, "
          f"radius {base.safety.radius:g} m, filter on")  # fmt: skip
    print(format_table(_columns(HEAD), rows))


def _reassigned(sc: Scenario, assign: str) -> Scenario:
    """``sc`` with its plan's slots handed out by ``assign`` instead (the same shapes)."""
    from formflight.shows.plan import make_plan

    plan = sc.show
    assert plan is not None
    start = sc.p_init - sc.leader.W0 @ sc.leader.r0
    new = make_plan(plan.shapes, plan.times, plan.transitions, start, assign, plan.feedforward)  # type: ignore[arg-type]
    moved = replace(sc, formation=new.slots[0], show=new)
    return moved


THOUSAND = """
name = "show of {n}"
[simulation]
duration = {duration}
mode = "sampled"
rate_hz = 50.0
sample_interval = 0.5
model_start = "slot"
[leader]
[leader.polynomial]
x = [0.0]
y = [0.0]
z = [0.0]
[graph]
generator = {{ kind = "knn", k = 4 }}
leader_to = [{leaders}]
[formation]
shape = "grid"
spacing = 2.5
columns = {columns}
assign = "optimal"
{entries}
[drones]
count = {n}
E_nom = -0.2
Gamma_nom = 1.0
dE = 0.05
dGamma = 0.1
u_max = 6.0
anti_windup = "conditional"
p_init = {{ shape = "grid", spacing = 2.5, columns = {columns} }}
v_init = [0.0, 0.0, 0.0]
[gains]
mu_alpha = 1.0
mu_zeta = 6.0
kappa = 1.0
[safety]
radius = 0.5
filter = "barrier"
"""


def thousand(n: int) -> None:
    columns = int(np.ceil(np.sqrt(n)))
    side = int(np.ceil(n ** (1 / 3)))
    cube = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
    cube = 3.0 * (cube - (side - 1) / 2.0)
    T = 15.0
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        np.save(folder / "sphere.npy", _sphere(n, 2.5 * np.sqrt(n / (4 * np.pi))))
        np.save(folder / "cube.npy", cube)
        entries = "\n".join(
            f"[[formation.schedule]]\nt = {t}\ntransition = {T}\n{body}"
            for t, body in (
                (2.0, 'file = "sphere.npy"\ncentre = [0.0, 0.0, 40.0]'),
                (22.0, f'shape = "grid"\nspacing = 2.5\ncolumns = {columns}\n'
                       "rotation = [90.0, 0.0, 0.0]\ncentre = [0.0, 0.0, 45.0]"),
                (42.0, 'file = "cube.npy"\ncentre = [0.0, 0.0, 30.0]'),
                (62.0, f'shape = "grid"\nspacing = 2.5\ncolumns = {columns}'),
            )
        )  # fmt: skip
        leaders = ", ".join(str(i) for i in range(1, n + 1, 3))
        text = THOUSAND.format(
            n=n, duration=85.0, columns=columns, entries=entries, leaders=leaders
        )
        path = folder / "thousand.toml"
        path.write_text(text)
        start = time.perf_counter()
        sc = load_scenario(path)
        plan_s = time.perf_counter() - start
    assert sc.show is not None
    from formflight.shows.plan import assign_points

    slots = sc.show.slots
    cost = []
    for k in range(1, slots.shape[0]):  # each assignment alone, as the plan made it
        t0 = time.perf_counter()
        assign_points(slots[k - 1], sc.show.shapes[k], "optimal")
        cost.append(time.perf_counter() - t0)
    start, cpu = time.perf_counter(), time.process_time()
    ds = simulate(sc)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    sep = ds.min_separation.values
    print(
        f"{n} drones, 4 moves ({T:g} s each) through a sphere, a wall and a cube and back, "
        f"radius {sc.safety.radius:g} m, filter on"
    )
    titles = [
        "plan s", "largest assignment s", "flight wall s", "flight CPU s", "simulated s",
        "x real time (CPU)",
        "min sep m", "< radius", "filter s", "infeasible", "final |e| m",
    ]  # fmt: skip
    row = [
        f"{plan_s:.2f}", f"{max(cost):.3f}", f"{wall:.1f}", f"{cpu:.1f}",
        f"{sc.simulation.duration:g}", f"{sc.simulation.duration / cpu:.2f}",
        f"{np.nanmin(sep):.3f}",
        str(int((sep < sc.safety.radius).sum())), f"{float(ds.attrs['filter_active_s']):.1f}",
        str(int(ds.attrs["filter_infeasible_ticks"])),
        f"{float(np.linalg.norm(ds.e.values[-1], axis=-1).max()):.2e}",
    ]  # fmt: skip
    print(format_table(_columns(titles), [row]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", choices=["example", "thousand", "both"], default="both")
    ap.add_argument("--drones", type=int, default=1000)
    a = ap.parse_args()
    if a.part in ("example", "both"):
        example()
    if a.part in ("thousand", "both"):
        thousand(a.drones)


if __name__ == "__main__":
    main()
