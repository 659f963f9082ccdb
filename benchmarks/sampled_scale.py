"""Sampled mode at scale: N = 10 ... 10,000 drones on a random sparse graph.

    python benchmarks/sampled_scale.py [--n 10 100 1000 10000] [--duration 100] [--rate 100]

Each N runs in its own process (so its peak memory is its own) with results streamed to a
temporary netCDF file. The table gives wall time, simulated seconds per wall second, cost
per drone-second, that cost relative to N = 100 (or the smallest N), gain refreshes per
drone-tick, peak resident memory, the largest tracking error at the end, and the time to
compile the kernels or load them from numba's cache (before the timed run, not in it).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))


def one(n: int, duration: float, rate: float, tol: float | None) -> None:
    import numpy as np
    from _swarms import random_sparse_swarm

    from formflight.blas import single_threaded
    from formflight.engines import warm_up
    from formflight.engines.sampled import simulate_sampled

    t0 = time.perf_counter()
    warm_up()  # compile the kernels or load them from numba's cache: reported apart
    load = time.perf_counter() - t0
    extra = {} if tol is None else {"gain_tolerance": tol}
    sc = random_sparse_swarm(n, duration=duration, mode="sampled", rate_hz=rate, **extra)
    with tempfile.TemporaryDirectory() as tmp, single_threaded():
        t0 = time.perf_counter()
        ds = simulate_sampled(sc, stream_to=Path(tmp) / "run.nc")
        wall = time.perf_counter() - t0
        final = float(np.linalg.norm(ds["e"].isel(time=-1).values, axis=-1).max())
        refreshes = int(ds.attrs["gain_refreshes"])
        ds.close()
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(
        json.dumps(
            {
                "n": n,
                "wall": wall,
                "load": load,
                "final": final,
                "refreshes": refreshes,
                "peak_mb": peak_kb / 1024,
                "ticks": round(duration * rate),
            }
        )
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[10, 100, 1000, 10000])
    ap.add_argument("--duration", type=float, default=100.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--gain-tolerance", type=float, default=None)
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one is not None:
        one(args.one, args.duration, args.rate, args.gain_tolerance)
        return
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
        f"{args.duration:g} s of flight at {args.rate:g} Hz"
    )
    head = (
        f"{'N':>6} {'wall s':>8} {'sim-s/s':>8} {'us/drone-s':>11} {'rel. cost':>9} "
        f"{'refresh/tick':>12} {'peak MB':>8} {'final |e| m':>11} {'load s':>6}"
    )
    print(head)
    print("-" * len(head))
    base = None
    for n in args.n:
        cmd = [
            sys.executable,
            __file__,
            "--one",
            str(n),
            "--duration",
            str(args.duration),
            "--rate",
            str(args.rate),
        ]
        if args.gain_tolerance is not None:
            cmd += ["--gain-tolerance", str(args.gain_tolerance)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        cost = r["wall"] / (n * args.duration) * 1e6
        if base is None or n == 100:
            base = cost
        print(
            f"{n:>6} {r['wall']:>8.1f} {args.duration / r['wall']:>8.2f} {cost:>11.1f} "
            f"{cost / base:>9.2f} {r['refreshes'] / (n * r['ticks']):>12.3f} "
            f"{r['peak_mb']:>8.0f} {r['final']:>11.3e} {r['load']:>6.1f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
