"""How large may the uncertainty grow? A Monte Carlo campaign over the size of random full
``dE``, ``dGamma`` (examples/robustness.toml), beside the guarantee of ``formflight check``.

    python examples/robustness.py [--samples 30] [--sizes 13] [--out results/robustness]

Per size: the share of samples whose tracking error converged (tail |e| < 0.1 m) and the
share for which check's conditions hold, with 95 % Wilson intervals. Per sample: the
size at which check's margin says the closed loop stops being Hurwitz (the drawn
matrices are scaled, so that size is std * margin at every std) beside the sizes between
which the flights stop converging. Writes the campaign (sweep.nc, sweep.png) to --out.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import formflight
from formflight.campaign import wilson_interval

HERE = Path(__file__).resolve().parent
KEYS = ("drones.dE.std", "drones.dGamma.std")
TOL = 0.1  # m: the tail error of a converged flight


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=30)
    ap.add_argument("--sizes", type=int, default=13)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("results/robustness"))
    args = ap.parse_args()
    std = np.geomspace(0.25, 4.0, args.sizes)
    ds = formflight.sweep(
        HERE / "robustness.toml",
        vary={KEYS: (std.tolist(), (std / 2).tolist())},
        samples=args.samples,
        seed=args.seed,
        out=args.out,
        workers=args.workers,
    )
    key = KEYS[0]
    ok = ((ds["status"] == 0) & (ds["tail_error"].fillna(np.inf) < TOL)).transpose(key, "sample")
    held = (ds["check_status"] == 0).transpose(key, "sample")
    n = ds.sizes["sample"]
    print(f"{'dE std':>8} {'converged':>10} {'95 % interval':>15} {'check holds':>12}")
    for i, s in enumerate(std):
        k, g = int(ok.values[i].sum()), int(held.values[i].sum())
        lo, hi = wilson_interval(k, n)
        print(f"{s:8.3f} {k / n:10.2f}   [{lo:.2f}, {hi:.2f}] {g / n:12.2f}")
    # per sample: the predicted boundary (std * margin, the same at every std) and the
    # empirical one (between the last converged size and the next)
    margin = ds["margin"].transpose(key, "sample").values
    predicted = np.nanmedian(std[:, None] * margin, axis=0)
    spread = np.nanmax(std[:, None] * margin, axis=0) / np.nanmin(std[:, None] * margin, axis=0)
    agree = (ok.values == held.values).mean()
    conservative = (ok.values & ~held.values).sum()
    violated = (~ok.values & held.values).sum()
    print(
        f"\nflight and check agree on {agree:.1%} of the {ok.size} points; "
        f"converged although check fails: {conservative}; failed although check holds: "
        f"{violated}"
    )
    print(f"std * margin is constant per sample to {spread.max() - 1:.1e} (relative)")
    ratio = []
    for j in range(n):
        conv = ok.values[:, j]
        last = np.nonzero(conv)[0]
        if last.size == 0 or last[-1] == len(std) - 1:
            continue
        lo_b, hi_b = std[last[-1]], std[last[-1] + 1]
        ratio.append((predicted[j], lo_b, hi_b))
    inside = sum(lo <= p <= hi for p, lo, hi in ratio)
    print(
        f"predicted boundary within the empirical bracket [last converged, first failed] "
        f"for {inside} of {len(ratio)} samples (bracket width x{std[1] / std[0]:.3f})"
    )
    below = [p / lo for p, lo, hi in ratio if p < lo]
    if below:
        print(f"where below it: predicted / last converged size, worst {min(below):.3f}")


if __name__ == "__main__":
    main()
