"""The safety filter's cost as a user sees it: the same sampled run with and without
``[safety] filter = "barrier"``, whole wall times side by side, in one process.

    python benchmarks/safety.py [--n 1000 10000] [--duration 10] [--radius 0.3]
                                [--sensing 2] [--u-max 4] [--start box|slots]
                                [--leaders 10] [--model-start zero|slot] [--max-speed auto]

Drones (the paper's vehicles, their acceleration limited to ``u_max``) start uniformly at
random in a box (mean spacing about 1 m, none closer than twice the radius; or, with
``--start slots``, within 0.2 m of their slots) and fly into a 2 m grid behind the
paper's leader; the filter senses ``--sensing`` m and keeps every
drone below the speed at which drones first sensed head on still stop apart
(``max_speed = "auto"``). Prints per N: both wall times, their ratio, the filtered run's
closest approach, the samples closer than the radius, its infeasible drone-ticks, the
final formation errors of both runs and the time the filter acted (s).

``python benchmarks/safety.py --examples [options]`` prints instead the table of every
example flown with the filter (``benchmarks/safety_examples.py``, its options).
"""

from __future__ import annotations

import argparse
import runpy
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from formflight.blas import single_threaded
from formflight.core.graph import Graph
from formflight.engines import simulate, warm_up
from formflight.safety import BarrierFilter
from formflight.scenario import load_scenario
from formflight.scenario.generators import knn, leader_edges
from formflight.scenario.model import Actuation, Safety, paper_scenario

ROOT = Path(__file__).resolve().parents[1]


def _apart(draw: Callable[[np.ndarray], np.ndarray], n: int, gap: float) -> np.ndarray:
    """(n, 3) positions from ``draw(which)``, none closer than ``gap`` m: one drone of each
    pair too close is drawn again until none is."""
    p0 = draw(np.arange(n))
    while (close := cKDTree(p0).query_pairs(gap, output_type="ndarray")).size:
        redo = np.unique(close[:, 1])
        p0[redo] = draw(redo)
    return p0


def _grid(n: int, spacing: float, cols: int) -> np.ndarray:
    """(n, 3) slots of a grid in the plane z = 0, ``cols`` to a row along x, rows along -y."""
    k = np.arange(n)
    return np.stack([spacing * (k % cols), -spacing * (k // cols), np.zeros(n)], axis=1)


def _alike(plant, n: int):  # type: ignore[no-untyped-def]
    """``plant``'s first drone, ``n`` times."""
    return plant.__class__(
        *(np.broadcast_to(getattr(plant, f)[0], (n, 3, 3)).copy()
          for f in ("E_nom", "Gamma_nom", "dE", "dGamma"))
    )  # fmt: skip


def scenario(n: int, duration: float, radius: float, sensing: float, u_max: float,
             start: str = "box", seed: int = 0, leaders: int = 10,
             model_start: str = "zero", max_speed: str = "auto",
             conditioning: str = "back_calculation"):  # type: ignore[no-untyped-def]  # fmt: skip
    """``n`` drones at random in a box of mean spacing 1 m (``start = "box"``) or within
    0.2 m of their slots (``"slots"``), into a 2 m grid; the first ``leaders`` drones hear
    the leader."""
    base = paper_scenario(1)
    rng = np.random.default_rng(seed)
    slots = _grid(n, 2.0, int(np.ceil(np.sqrt(n))))
    leader = np.asarray(base.leader.output(0.0)).ravel()

    def draw(which: np.ndarray) -> np.ndarray:
        if start == "slots":
            return leader + slots[which] + rng.uniform(-0.2, 0.2, size=(which.size, 3))
        return rng.uniform(0, n ** (1 / 3), size=(which.size, 3))

    p0 = _apart(draw, n, 2 * radius)  # none closer than twice the radius at the start
    drones = list(range(1, n + 1))
    edges = knn(drones, slots, 3) + leader_edges(drones[:leaders])
    graph = Graph.from_edges(n, edges)
    plant = _alike(base.plant, n)
    gains = base.gains.of(n, 1.0, 4.0, 1.0)
    sc = replace(base, graph=graph, formation=slots, plant=plant, p_init=p0,
                 v_init=np.zeros((n, 3)), gains=gains, name=f"{n} from a box")  # fmt: skip
    sc = sc.with_settings(
        mode="sampled", duration=duration, sample_interval=0.1, model_start=model_start
    )
    sc = replace(sc, actuation=Actuation(np.full(n, u_max), "norm", "conditional"))
    spec = BarrierFilter(
        sensing_radius=sensing, max_speed=None if max_speed == "none" else max_speed,
        conditioning=conditioning,
    )  # fmt: skip
    return sc, replace(sc, safety=Safety(radius, spec))


def crazyflies_from_a_box(n: int = 20, duration: float = 20.0, seed: int = 5,
                          conditioning: str = "back_calculation"):  # type: ignore[no-untyped-def]  # fmt: skip
    """``n`` RotorPy Crazyflies (``examples/crazyflie.toml``'s vehicle, gains, leader and
    Dryden gust) started at rest uniformly at random in a box of mean spacing 0.5 m (none
    closer than 0.25 m), into a 0.5 m grid; the vehicle's command limit, conditional
    anti-windup and the slot start; radius 0.1 m, sensing 0.6 m, ``max_speed = "auto"``.
    Returns the unfiltered and the filtered scenario."""
    base = load_scenario(ROOT / "examples" / "crazyflie.toml")
    radius = 0.1
    rng = np.random.default_rng(seed)
    side = 0.5 * n ** (1 / 3)
    lift = np.array([0.0, 0.0, 0.5])
    p0 = _apart(lambda which: rng.uniform(0, side, size=(which.size, 3)) + lift, n, 0.25)
    slots = _grid(n, 0.5, 5)
    drones = list(range(1, n + 1))
    graph = Graph.from_edges(n, knn(drones, slots, 3) + leader_edges(drones[:4]))
    plant = _alike(base.plant, n)
    g = base.gains
    gains = g.of(n, float(g.mu_alpha[0]), float(g.mu_zeta[0]), float(g.kappa[0]))
    assert base.vehicle is not None
    sc = replace(base, graph=graph, formation=slots, plant=plant, p_init=p0,
                 v_init=np.zeros((n, 3)), gains=gains, name=f"{n} crazyflies from a box",
                 vehicle=replace(base.vehicle, command_limit="vehicle"),
                 actuation=Actuation(None, "norm", "conditional"))  # fmt: skip
    sc = sc.with_settings(duration=duration, model_start="slot")
    spec = BarrierFilter(sensing_radius=0.6, max_speed="auto", conditioning=conditioning)
    return sc, replace(sc, safety=Safety(radius, spec))


def main() -> None:
    if sys.argv[1:2] == ["--examples"]:  # the examples' table: its own options follow
        sys.argv.pop(1)
        runpy.run_path(str(Path(__file__).with_name("safety_examples.py")), run_name="__main__")
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1000])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--radius", type=float, default=0.3)
    ap.add_argument("--sensing", type=float, default=2.0)
    ap.add_argument("--u-max", type=float, default=4.0)
    ap.add_argument("--start", choices=["box", "slots"], default="box",
                    help="a crowd in a box (the filter busy) or near the slots (a formation "
                    "in flight, the filter mostly idle: its fixed cost)")  # fmt: skip
    ap.add_argument("--leaders", type=int, default=10, help="drones hearing the leader")
    ap.add_argument(
        "--model-start",
        choices=["zero", "slot"],
        default="zero",
        help="the law's internal model at the start (simulation.model_start)",
    )
    ap.add_argument("--max-speed", default="auto", help="the speed barrier: auto, none or m/s")
    ap.add_argument("--conditioning", choices=["none", "back_calculation"],
                    default="back_calculation", help="the law's internal model while "
                    "filtered ([safety] conditioning)")  # fmt: skip
    ap.add_argument("--crazyflies", type=int, default=0, metavar="N",
                    help="instead: N RotorPy Crazyflies from a box in a gust (radius 0.1 m, "
                    "--duration s; crazyflies_from_a_box)")  # fmt: skip
    a = ap.parse_args()
    with single_threaded():
        warm_up(["sampled"])
        print(f"{'N':>7} {'off s':>8} {'on s':>8} {'ratio':>6} {'min sep m':>10} "
              f"{'viol':>5} {'infeas':>7} {'|e| off':>9} {'|e| on':>9} {'acted s':>8}")  # fmt: skip
        for n in [a.crazyflies] if a.crazyflies else a.n:
            if a.crazyflies:
                off_sc, on_sc = crazyflies_from_a_box(n, a.duration, conditioning=a.conditioning)
            else:
                off_sc, on_sc = scenario(
                    n, a.duration, a.radius, a.sensing, a.u_max, a.start,
                    leaders=a.leaders, model_start=a.model_start, max_speed=a.max_speed,
                    conditioning=a.conditioning,
                )  # fmt: skip
            radius = on_sc.safety.radius
            t0 = time.perf_counter()
            off = simulate(off_sc)
            t1 = time.perf_counter()
            on = simulate(on_sc)
            t2 = time.perf_counter()
            sep = on["min_separation"].values
            e = [float(np.linalg.norm(d["e"].values[-1], axis=-1).max()) for d in (off, on)]
            bad, infeasible = int((sep < radius).sum()), on.attrs["filter_infeasible_ticks"]
            print(f"{n:>7} {t1 - t0:>8.2f} {t2 - t1:>8.2f} {(t2 - t1) / (t1 - t0):>6.2f} "
                  f"{np.nanmin(sep):>10.4g} {bad:>5} {infeasible:>7} {e[0]:>9.3g} "
                  f"{e[1]:>9.3g} {on.attrs['filter_active_s']:>8.1f}")  # fmt: skip


if __name__ == "__main__":
    main()
