"""Time the slots' assignment and compare "optimal" with "index".

``python benchmarks/assignment.py [--n 100 1000 10000] [--dense-max 1000]`` prints, for
each N and each shape (drones on a ground grid 2 m apart, the box; slots on a cubic grid,
a ring or random points in the air), the CPU and wall time of
``formflight.shows.assign.solve_assignment`` ("optimal", the solver ``"auto"`` picks),
its rounds and optimality gap, the dense solver's time and sum where N is at most
``--dense-max`` (scipy's linear_sum_assignment: the exact reference), the sum of squared
distances and the total path length of "optimal" against "index" (the slots in the
order the shape lists them), and the least distance of the synchronised straight-line
paths of each (``formflight.shows.capt.path_separation``) with the time it took; then
the time of ``assign_sequence`` over the three shapes in turn (grid, ring, random), each
from the slots of the one before.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from typing import TypeVar

import numpy as np

from formflight.blas import single_threaded
from formflight.shows.assign import assign_sequence, path_length, solve_assignment
from formflight.shows.capt import path_separation
from formflight.tables import format_table

T = TypeVar("T")
SPACING = 2.0  # m between neighbouring drones in every shape


def box(n: int) -> np.ndarray:
    """n drones on a square ground grid SPACING apart, (n, 3) m."""
    side = math.ceil(math.sqrt(n))
    ij = np.stack(np.meshgrid(np.arange(side), np.arange(side), indexing="ij"), -1)
    return np.c_[ij.reshape(-1, 2)[:n] * SPACING, np.zeros(n)]


def shapes(n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The slots of each shape, (n, 3) m, centred over the box at 20-30 m."""
    centre = box(n).mean(axis=0)
    side = math.ceil(n ** (1 / 3))
    cube = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    cube = cube[:n] * SPACING
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    radius = n * SPACING / (2 * np.pi)  # neighbours SPACING apart along the ring
    ring = np.stack([radius * np.cos(th), np.zeros(n), radius * np.sin(th)], 1)
    rand = rng.uniform(0.0, side * SPACING, (n, 3))
    up = np.array([0.0, 0.0, 20.0])
    return {
        "grid": cube - cube.mean(axis=0) + centre + up,
        "ring": ring + centre + up + np.array([0.0, 0.0, radius + 10.0]),
        "random": rand - rand.mean(axis=0) + centre + up,
    }


def timed(f: Callable[..., T], *args: object, **kw: object) -> tuple[T, float, float]:
    """``f(*args, **kw)``, its CPU seconds and wall seconds."""
    c0, w0 = time.process_time(), time.perf_counter()
    out = f(*args, **kw)
    return out, time.process_time() - c0, time.perf_counter() - w0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, nargs="*", default=[100, 1000, 10000])
    ap.add_argument("--dense-max", type=int, default=1000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    solve_assignment(box(600), box(600)[::-1] + 1.0, solver="sparse")  # compile or load
    rows = []
    for n in args.n:
        starts = box(n)
        for name, slots in shapes(n, rng).items():
            print(f"N = {n}, {name} ...", file=sys.stderr, flush=True)
            opt, cpu, wall = timed(solve_assignment, starts, slots)
            idx = solve_assignment(starts, slots, "index")
            dense_s: float | None = None
            dense_diff: float | None = None
            if n <= args.dense_max:
                dense, dense_s, _ = timed(solve_assignment, starts, slots, solver="dense")
                dense_diff = (opt.cost - dense.cost) / dense.cost
            r = 0.1  # m, any: the separations are reported in m
            sep_o, sep_s, _ = timed(path_separation, starts, slots[opt.slot], r)
            sep_i = path_separation(starts, slots[idx.slot], r)
            len_o = path_length(starts, slots, opt.slot)
            len_i = path_length(starts, slots, idx.slot)
            rows.append(
                (
                    n,
                    name,
                    opt.solver,
                    cpu,
                    wall,
                    opt.rounds,
                    opt.gap,
                    dense_s,
                    dense_diff,
                    idx.cost / opt.cost,
                    len_i / len_o,
                    len_o / n,
                    sep_o.min_separation,
                    sep_i.min_separation,
                    sep_s,
                )
            )
    cols = [
        ("N", ">6"),
        ("shape", "<7"),
        ("solver", "<7"),
        ("cpu s", ">7.3f"),
        ("wall s", ">7.3f"),
        ("rounds", ">6"),
        ("gap", ">8.1e"),
        ("dense s", ">8.3f"),
        ("vs dense", ">9.1e"),
        ("sumsq idx/opt", ">13.2f"),
        ("len idx/opt", ">11.2f"),
        ("m/drone", ">8.1f"),
        ("sep opt m", ">9.3f"),
        ("sep idx m", ">9.3f"),
        ("sep s", ">6.2f"),
    ]
    print(format_table(cols, rows))
    print(
        "cpu/wall s: the optimal assignment (solver 'auto'); gap: its optimality gap (lower"
        " bound); dense s, vs dense: scipy's linear_sum_assignment and (sum - its sum) / its"
        " sum; idx/opt: 'index' over 'optimal'; m/drone: mean optimal path; sep: the least"
        " distance of the straight-line paths, its CPU time for 'optimal'."
    )
    seq_rows = []
    for n in args.n:
        print(f"N = {n}, the three shapes in turn ...", file=sys.stderr, flush=True)
        _, cpu, wall = timed(assign_sequence, box(n), list(shapes(n, rng).values()))
        seq_rows.append((n, cpu, wall))
    print()
    print(format_table([("N", ">6"), ("sequence cpu s", ">14.3f"), ("wall s", ">7.3f")], seq_rows))


if __name__ == "__main__":
    with single_threaded():
        main()
