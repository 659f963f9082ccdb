"""Sampled mode at scale: N = 10 ... 100,000 drones on a random sparse graph.

    python benchmarks/sampled_scale.py [--n 10 100 1000 10000] [--duration 100] [--rate 100]
                                       [--threads 2] [--serial-max 10000] [--base 1000]
                                       [--sample-interval 0.05] [--repeat 1]

Each N runs in its own process (so its peak memory is its own) with results streamed to a
temporary netCDF file, twice: with one thread and with ``--threads`` (the default: every
CPU), side by side (above ``--serial-max`` drones only the threaded run). The table gives
both wall times and their ratio, whether the two runs' final states are identical bit for
bit, the threaded run's CPU time (all threads), simulated seconds per wall second and the
cost per drone-second (of the threaded run), that cost relative to N = ``--base`` (or the
smallest N), gain refreshes per drone-tick, peak resident memory, the largest tracking
error at the end, the time to compile the kernels or load them from numba's cache (before
the timed run, not in it), the machine's 1-minute load average when the row ended
(about the thread count when nothing else runs) and ``ceil``: how many cores' worth a
CPU-bound loop got from the threaded run's cores just before and after it (``_machine.
ceiling``; 2.00 on two cores that both run at full speed, less where the VM's cores
slow each other down), the bound on its ratio that the machine set. With ``--repeat R``
each N runs R times per thread count, one thread and the threaded run alternated: the
table gives the medians (the ratio is that of the median walls) and ``pairs``, the range
of the R pairs' ratios, for a machine whose speed drifts between runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from _machine import ceiling  # noqa: E402


def one(
    n: int, duration: float, rate: float, tol: float | None, threads: int, every: float | None
) -> None:
    import hashlib

    import numpy as np
    from _swarms import random_sparse_swarm

    from formflight.blas import single_threaded
    from formflight.engines import warm_up
    from formflight.engines.sampled import simulate_sampled
    from formflight.engines.threads import compute_threads

    t0 = time.perf_counter()
    warm_up()  # compile the kernels or load them from numba's cache: reported apart
    load = time.perf_counter() - t0
    extra: dict[str, float] = {} if tol is None else {"gain_tolerance": tol}
    if every is not None:
        extra["sample_interval"] = every
    sc = random_sparse_swarm(n, duration=duration, mode="sampled", rate_hz=rate, **extra)
    with tempfile.TemporaryDirectory() as tmp, single_threaded(), compute_threads(threads):
        t0, c0 = time.perf_counter(), time.process_time()
        ds = simulate_sampled(sc, stream_to=Path(tmp) / "run.nc")
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        last = ds.isel(time=-1)
        final = float(np.linalg.norm(last["e"].values, axis=-1).max())
        state = np.concatenate([last[v].values.ravel() for v in ("p", "v", "alpha", "p_hat")])
        digest = hashlib.sha256(state.tobytes()).hexdigest()
        refreshes = int(ds.attrs["gain_refreshes"])
        ds.close()
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(
        json.dumps(
            {
                "n": n,
                "wall": wall,
                "cpu": cpu,
                "load": load,
                "final": final,
                "refreshes": refreshes,
                "peak_mb": peak_kb / 1024,
                "ticks": round(duration * rate),
                "digest": digest,
                "loadavg": os.getloadavg()[0],
            }
        )
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[10, 100, 1000, 10000])
    ap.add_argument("--duration", type=float, default=100.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--gain-tolerance", type=float, default=None)
    ap.add_argument("--threads", type=int, default=None, help="threads of the parallel run")
    ap.add_argument(
        "--serial-max", type=int, default=10_000, help="largest N also run with one thread"
    )
    ap.add_argument("--base", type=int, default=1000, help="N of the relative cost 1.00")
    ap.add_argument(
        "--sample-interval", type=float, default=None, help="s between samples (default 0.05)"
    )
    ap.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="runs of each thread count per N, alternated (one thread, then the threaded "
        "run, ...); the table gives their medians and the range of the pairs' ratios",
    )
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--one-threads", type=int, default=1, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one is not None:
        one(
            args.one,
            args.duration,
            args.rate,
            args.gain_tolerance,
            args.one_threads,
            args.sample_interval,
        )
        return
    from formflight.engines.threads import thread_count

    threads = args.threads or thread_count()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
        f"{args.duration:g} s of flight at {args.rate:g} Hz, a sample every "
        f"{args.sample_interval or 0.05:g} s"
    )
    head = (
        f"{'N':>6} {'1 thr s':>8} {f'{threads} thr s':>8} {'ratio':>6} {'same':>5} {'cpu s':>7} "
        f"{'sim-s/s':>8} {'us/drone-s':>11} {'rel. cost':>9} "
        f"{'refresh/tick':>12} {'peak MB':>8} {'final |e| m':>11} {'load s':>6} {'load':>5} "
        f"{'ceil':>5}{'  pairs' if args.repeat > 1 else ''}"
    )
    print(head)
    print("-" * len(head))
    base = None
    rows = []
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
        if args.sample_interval is not None:
            cmd += ["--sample-interval", str(args.sample_interval)]
        counts = (1, threads) if n <= args.serial_max else (threads,)
        runs: dict[int, list[dict]] = {t: [] for t in counts}
        for _ in range(max(1, args.repeat)):
            for t in counts:
                before = ceiling(t)
                out = subprocess.run(
                    [*cmd, "--one-threads", str(t)], capture_output=True, text=True
                )
                if out.returncode:
                    sys.exit(f"N = {n}, {t} thread(s) failed:\n{out.stderr[-3000:]}")
                run = json.loads(out.stdout.strip().splitlines()[-1])
                run["ceiling"] = (before + ceiling(t)) / 2
                runs[t].append(run)
                print(f"  N = {n}, {t} thread(s): {run['wall']:.1f} s", file=sys.stderr)
        cost = _median(runs[threads], "wall") / (n * args.duration) * 1e6
        rows.append((n, runs, cost))
        if base is None or n == args.base:
            base = cost
    for n, runs, cost in rows:  # printed at the end: the relative cost needs the base row
        par = runs[threads]
        r = par[len(par) // 2]  # the refresh count and error are the same in every run
        wall = _median(par, "wall")
        pairs = ""
        if 1 in runs and threads != 1:
            ser = runs[1]
            same = len({x["digest"] for x in ser + par}) == 1
            serial = f"{_median(ser, 'wall'):>8.1f} {wall:>8.1f} "
            serial += f"{_median(ser, 'wall') / wall:>6.2f} {'yes' if same else 'NO':>5}"
            if len(par) > 1:
                each = [s["wall"] / p["wall"] for s, p in zip(ser, par)]
                pairs = f" {min(each):>5.2f}-{max(each):.2f}"
        else:
            serial = f"{'-':>8} {wall:>8.1f} {'-':>6} {'-':>5}"
        peak = max(x["peak_mb"] for t in runs for x in runs[t])
        print(
            f"{n:>6} {serial} {_median(par, 'cpu'):>7.1f} {args.duration / wall:>8.2f} "
            f"{cost:>11.1f} {cost / base:>9.2f} {r['refreshes'] / (n * r['ticks']):>12.3f} "
            f"{peak:>8.0f} {r['final']:>11.3e} {_median(par, 'load'):>6.1f} "
            f"{_median(par, 'loadavg'):>5.1f} {_median(par, 'ceiling'):>5.2f}{pairs}",
            flush=True,
        )


def _median(runs: list[dict], key: str) -> float:
    return statistics.median(x[key] for x in runs)


if __name__ == "__main__":
    main()
