"""Accuracy of every fast path against its reference, on the paper scenario.

    python benchmarks/accuracy.py [--gain-set 2] [--duration 100]

Rows: continuous fast vs continuous reference (same tolerances), and the default run
against a rtol-1e-12 run (the integrator's own error at the default tolerance); the
sampled mode with a
gain tolerance against the sampled mode refreshing gains on every tick; and the sampled
mode at several rates against the continuous mode (the cost of going digital).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from formflight import paper_scenario, simulate
from formflight.blas import single_threaded


def timed(sc):  # type: ignore[no-untyped-def]
    t0 = time.perf_counter()
    ds = simulate(sc)
    return ds, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--gain-set", type=int, default=2, choices=[1, 2, 3])
    ap.add_argument("--duration", type=float, default=100.0)
    args = ap.parse_args()
    base = paper_scenario(args.gain_set).with_settings(duration=args.duration)
    print(f"paper scenario, gain set {args.gain_set}, {args.duration:g} s")
    head = f"{'path':<44} {'against':<34} {'max|dp| m':>10} {'wall s':>8}"
    print(head)
    print("-" * len(head))

    def row(name: str, against: str, ds, ref, wall: float) -> None:  # type: ignore[no-untyped-def]
        dp = float(np.abs(ds["p"].values - ref["p"].values).max())
        print(f"{name:<44} {against:<34} {dp:>10.2e} {wall:>8.2f}", flush=True)

    tight = base.with_settings(rtol=1e-10, atol=1e-12)
    ref_c, w_ref = timed(tight.with_settings(riccati="reference"))
    fast_c, w_fast = timed(tight)
    row("continuous, reference, rtol 1e-10", "itself", ref_c, ref_c, w_ref)
    row("continuous, fast, rtol 1e-10", "continuous, reference, rtol 1e-10", fast_c, ref_c, w_fast)
    default_c, w = timed(base)
    row(
        "continuous, fast, rtol 1e-8 (default)",
        "continuous, reference, rtol 1e-10",
        default_c,
        ref_c,
        w,
    )
    truth, w_truth = timed(base.with_settings(rtol=1e-12, atol=1e-14))
    row("continuous, fast, rtol 1e-12", "continuous, reference, rtol 1e-10", truth, ref_c, w_truth)
    row(
        "continuous, fast, rtol 1e-8 (default)", "continuous, fast, rtol 1e-12", default_c, truth, w
    )
    every, w_every = timed(base.with_settings(mode="sampled", gain_tolerance=0.0))
    row(
        "sampled 100 Hz, gains every tick",
        "continuous, reference, rtol 1e-10",
        every,
        ref_c,
        w_every,
    )
    for tol in (1e-6, 1e-4, 1e-3):
        ds, w = timed(base.with_settings(mode="sampled", gain_tolerance=tol))
        row(
            f"sampled 100 Hz, gain tolerance {tol:g}",
            "sampled 100 Hz, gains every tick",
            ds,
            every,
            w,
        )
    for rate in (40.0, 200.0, 400.0, 1000.0):  # whole ticks per 0.05 s sample
        ds, w = timed(base.with_settings(mode="sampled", rate_hz=rate))
        row(f"sampled {rate:g} Hz", "continuous, reference, rtol 1e-10", ds, ref_c, w)


if __name__ == "__main__":
    with single_threaded():
        main()
