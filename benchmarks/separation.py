"""Time the closest-pair methods per sample.

``python benchmarks/separation.py [--n 5 12 50 1000 10000]`` prints, for each N, the time
per sample of ``formflight.core.separation``'s methods (the dense method: every pair,
vectorised over samples; ``pdist`` per sample; a k-d tree per sample) and of the compiled
grid (``formflight.kernels.separation``), on random positions; the method ``"auto"`` picks
for that N, and the one result datasets use (``results.separation.GRID_FROM``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from formflight.blas import single_threaded
from formflight.core.separation import KDTREE_FROM, PAIRS_FROM, closest_pairs
from formflight.kernels.separation import closest_pairs_grid
from formflight.results.separation import GRID_FROM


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
    ap.add_argument("--n", type=int, nargs="*", default=[5, 12, 50, 1000, 10000])
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    closest_pairs_grid(p=rng.uniform(size=(1, 2, 3)))  # compiled (or loaded) before timing
    head = f"{'N':>6} {'samples':>8} {'dense us':>10} {'pdist us':>10} {'kdtree us':>10}"
    print(f"{head} {'grid us':>10}  auto    datasets")
    for n in args.n:
        T = max(20, min(2001, 4_000_000 // (n * n)))
        p = rng.uniform(-10 * n**0.5, 10 * n**0.5, size=(T, n, 3))
        dense = n * n * T <= 4_000_000 * 50  # the dense method's memory for large N
        us = [
            _time(lambda x, m=m: closest_pairs(x, m), p) * 1e6 if m != "dense" or dense else np.nan
            for m in ("dense", "pairs", "kdtree")
        ]
        us.append(_time(closest_pairs_grid, p) * 1e6)
        auto = "dense" if n < PAIRS_FROM else "pdist" if n < KDTREE_FROM else "kdtree"
        used = "grid" if n >= GRID_FROM else auto
        cols = " ".join(f"{u:>10.1f}" for u in us)
        print(f"{n:>6} {T:>8} {cols}  {auto:<7} {used}")


if __name__ == "__main__":
    with single_threaded():
        main()
