"""Time the closest-pair methods of ``formflight.core.separation`` per sample.

``python benchmarks/separation.py [--n 5 50 1000 2000]`` prints, for each N, the time per
sample of the dense method (every pair, vectorised over samples), ``pdist`` per sample and
a k-d tree per sample, on random positions, and the method ``"auto"`` picks for that N.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from formflight.blas import single_threaded
from formflight.core.separation import KDTREE_FROM, PAIRS_FROM, closest_pairs


def _time(f: Callable[[np.ndarray], object], p: np.ndarray, repeat: int = 3) -> float:
    """Best of ``repeat`` runs, seconds per sample."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        f(p)
        best = min(best, time.perf_counter() - t0)
    return best / p.shape[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, nargs="*", default=[5, 50, 1000, 2000])
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"{'N':>6} {'samples':>8} {'dense us':>10} {'pdist us':>10} {'kdtree us':>10}  auto")
    for n in args.n:
        T = max(20, min(2001, 4_000_000 // (n * n)))
        p = rng.uniform(-10 * n**0.5, 10 * n**0.5, size=(T, n, 3))
        us = [
            _time(lambda x, m=m: closest_pairs(x, m), p) * 1e6 for m in ("dense", "pairs", "kdtree")
        ]
        auto = "dense" if n < PAIRS_FROM else "pdist" if n < KDTREE_FROM else "kdtree"
        print(f"{n:>6} {T:>8} {us[0]:>10.1f} {us[1]:>10.1f} {us[2]:>10.1f}  {auto}")


if __name__ == "__main__":
    with single_threaded():
        main()
