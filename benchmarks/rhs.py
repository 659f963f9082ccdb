"""Cost of one right-hand-side evaluation, fast vs reference, on random scenarios.

    python benchmarks/rhs.py [--drones 5] [--evals 40]

Each row is one random scenario (tests/random_scenarios.py: random rooted graph, leader
and uncertainties) with an isotropic nominal plant (``E^o, Gamma^o`` multiples of I3: the
controller equation splits into three axis equations) or a general one (the full
``6 + 3(phi+1)`` equation), at states whose ``alpha`` moves by 1e-7 between evaluations
(as inside an integration, so every evaluation solves every Riccati equation anew). Both
paths are timed side by side in this process; the two right-hand sides are compared too.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from formflight.blas import single_threaded
from formflight.engines import warm_up
from formflight.engines.continuous import closed_loop_rhs, gain_solver, initial_state, layout
from tests.random_scenarios import random_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--drones", type=int, default=5)
    ap.add_argument("--evals", type=int, default=40)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(8)))
    args = ap.parse_args()
    warm_up()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    head = (
        f"{'seed':>4} {'nominal':>9} {'phi':>3} {'n ctrl':>6} {'fast us':>8} {'ref us':>9} "
        f"{'speed-up':>9} {'max rel diff':>12}"
    )
    print(head)
    print("-" * len(head))
    for seed in args.seeds:
        sc = random_scenario(seed, n=args.drones)
        general = not gain_solver(sc).isotropic
        n_ctrl = 6 + 3 * (sc.phi + 1) if general else 2 + sc.phi + 1
        lay = layout(sc)
        y = initial_state(sc)
        lay.split(y)[3][:] = sc.leader.alpha0
        times, outs = [], []
        for method in ("fast", "reference"):
            f = closed_loop_rhs(sc, gain_solver(sc, method))
            f(0.0, y)
            out = []
            t0 = time.perf_counter()
            for k in range(args.evals):
                yk = y.copy()
                lay.split(yk)[3][:] += 1e-7 * (k + 1)
                out.append(f(0.0, yk))
            times.append((time.perf_counter() - t0) / args.evals * 1e6)
            outs.append(np.array(out))
        diff = float(np.abs(outs[0] - outs[1]).max() / np.abs(outs[1]).max())
        print(
            f"{seed:>4} {'general' if general else 'isotropic':>9} {sc.phi:>3} {n_ctrl:>6} "
            f"{times[0]:>8.0f} {times[1]:>9.0f} {times[1] / times[0]:>8.1f}x {diff:>12.1e}",
            flush=True,
        )


if __name__ == "__main__":
    with single_threaded():
        main()
