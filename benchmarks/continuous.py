"""Continuous mode: the fast path against the reference path on the paper scenario.

    python benchmarks/continuous.py [--gain-set 1 2 3] [--duration 100] [--rtol 1e-8]

Both paths integrate the same ODE (both Riccati equations of every drone at every
right-hand-side evaluation), one after the other in this process; the table gives each
path's wall time, evaluations and time per evaluation, the speed-up, and the largest
position difference between the two runs. The fast path is compiled (numba): the time to
compile it, or to load it from numba's cache, is measured first and reported apart; the
fast wall time is the median of ``--repeat`` runs.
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

from formflight import paper_scenario, simulate
from formflight.blas import single_threaded


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--gain-set", type=int, nargs="+", default=[1, 2, 3], choices=[1, 2, 3])
    ap.add_argument("--duration", type=float, default=100.0)
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--atol", type=float, default=1e-10)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
        f"DOP853 rtol {args.rtol:g} atol {args.atol:g}, {args.duration:g} s"
    )
    t0 = time.perf_counter()
    simulate(paper_scenario(1).with_settings(duration=1.0))
    print(f"compiling (or loading from cache) the fast path: {time.perf_counter() - t0:.1f} s")
    head = (
        f"{'gain set':>8} {'fast s':>8} {'fast evals':>10} {'us/eval':>8} {'ref s':>8} "
        f"{'ref evals':>9} {'us/eval':>8} {'speed-up':>9} {'max|dp| m':>10}"
    )
    print(head)
    print("-" * len(head))
    for g in args.gain_set:
        sc = paper_scenario(g).with_settings(duration=args.duration, rtol=args.rtol, atol=args.atol)
        walls = []
        for _ in range(max(1, args.repeat)):
            t0 = time.perf_counter()
            fast = simulate(sc)
            walls.append(time.perf_counter() - t0)
        wf = float(np.median(walls))
        t1 = time.perf_counter()
        ref = simulate(sc.with_settings(riccati="reference"))
        wr = time.perf_counter() - t1
        nf, nr = fast.attrs["nfev"], ref.attrs["nfev"]
        dp = float(np.abs(fast["p"].values - ref["p"].values).max())
        print(
            f"{g:>8} {wf:>8.2f} {nf:>10} {1e6 * wf / nf:>8.0f} {wr:>8.1f} "
            f"{nr:>9} {1e6 * wr / nr:>8.0f} {wr / wf:>8.1f}x {dp:>10.2e}",
            flush=True,
        )


if __name__ == "__main__":
    with single_threaded():
        main()
