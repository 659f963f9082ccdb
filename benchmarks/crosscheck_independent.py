"""Cross-check: formflight's simulator against the independent implementation of the paper.

    python benchmarks/crosscheck_independent.py [--gain-set 1 2 3] [--duration 100]

Runs both at tight tolerances (DOP853, rtol 1e-10, atol 1e-12) and prints the largest
difference of the sampled positions, observer estimates and alpha over the horizon. The
independent implementation (tests/independent/paper_reference.py) builds every matrix with
explicit Kronecker products and calls scipy per drone, so it takes minutes per gain set.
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
from tests.independent.paper_reference import paper_inputs, simulate_reference


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gain-set", type=int, nargs="+", default=[1, 2, 3], choices=[1, 2, 3])
    ap.add_argument("--duration", type=float, default=100.0)
    ap.add_argument("--riccati", choices=["fast", "reference"], default="fast")
    args = ap.parse_args()
    print(
        f"{'gain set':>8} {'max|dp| m':>11} {'max|dp_hat| m':>14} {'max|dalpha|':>12} "
        f"{'ff wall s':>10} {'indep wall s':>13}"
    )
    for g in args.gain_set:
        sc = paper_scenario(g).with_settings(
            duration=args.duration, rtol=1e-10, atol=1e-12, riccati=args.riccati
        )
        t0 = time.perf_counter()
        ds = simulate(sc)
        t1 = time.perf_counter()
        inputs = paper_inputs(g)
        inputs["t_eval"] = ds["time"].values
        ref = simulate_reference(**inputs, rtol=1e-10, atol=1e-12)
        t2 = time.perf_counter()
        dp = np.abs(ds["p"].values - ref["p"]).max()
        dph = np.abs(ds["p_hat"].values - ref["p_hat"]).max()
        da = np.abs(ds["alpha"].values - ref["alpha"]).max()
        print(
            f"{g:>8} {dp:>11.3e} {dph:>14.3e} {da:>12.3e} {t1 - t0:>10.1f} {t2 - t1:>13.1f}",
            flush=True,
        )


if __name__ == "__main__":
    with single_threaded():
        main()
