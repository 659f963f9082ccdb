"""The paper's law on a double integrator, a Crazyflie and a Hummingbird (RotorPy).

Flies examples/crazyflie.toml (the paper's formation at 1/10 scale) on each plant, calm
and in its Dryden gust, then the Crazyflie at law rates of 50/100/200/500 Hz, and the
Crazyflie with the paper's kappa = 0.5. Prints two markdown tables (docs/quadrotors.md's) and
writes docs/figures/quadrotors.png. Runs on both cores (~15 min on this machine).

    python benchmarks/quadrotors.py [--duration 30] [--out docs/figures/quadrotors.png]
"""

from __future__ import annotations

import argparse
import copy
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = tomllib.loads((ROOT / "examples" / "crazyflie.toml").read_text())


Case = tuple[str, str, bool | str, float, float, float, float]
#: the rates table's gust: 2 m/s mean, 1 m/s intensity (the example's is 0.5 and 0.3)
STRONG = {"velocity": [2.0, 0.0, 0.0], "sigma": [1.0, 1.0, 0.3]}


def _doc(
    plant: str, wind: bool | str, rate: float, kappa: float, duration: float, step: float
) -> dict[str, Any]:
    doc = copy.deepcopy(EXAMPLE)
    doc["simulation"].update(duration=duration, rate_hz=rate, sample_interval=0.1)
    doc["plant"]["physics_step"] = step
    if wind == "strong":
        doc["plant"]["wind"].update(STRONG)
    doc["gains"]["kappa"] = kappa
    doc["safety"]["radius"] = 0.0
    if plant == "double integrator":
        del doc["plant"]
        # the Crazyflie's nominal model as the true plant: the law's own assumption
        doc["drones"].update(
            E_nom=[[-0.2444, 0, 0], [0, -0.2444, 0], [0, 0, -0.1801]],
            Gamma_nom=1.0,
            dE=0.0,
            dGamma=0.0,
        )
        return doc
    doc["plant"]["vehicle"] = plant
    if not wind:
        del doc["plant"]["wind"]
    return doc


def _scenario(case: Case) -> Any:
    from formflight.scenario.build import parse_document

    return parse_document(_doc(*case[1:])).scenario()


def _run(case: Case) -> dict[str, Any]:
    from formflight.engines import simulate
    from formflight.errors import SimulationError
    from formflight.results.metrics import error_norm, summarize, tail_error

    label = case[0]
    sc = _scenario(case)
    start = time.perf_counter()
    try:
        ds = simulate(sc)
    except SimulationError as exc:
        return {"label": label, "failed": str(exc), "wall": time.perf_counter() - start}
    s = summarize(ds)
    return {
        "label": label,
        "peak": s.peak_error,
        "tail": tail_error(ds),
        "settle": s.settling_time,
        "sat": float(ds.attrs.get("saturation_max", 0.0)),
        "sep": s.closest.distance,
        "pair": f"{s.closest.pair[0]}-{s.closest.pair[1]} @ {s.closest.time:.2f} s",
        "wall": time.perf_counter() - start,
        "t": ds.time.values,
        "en": error_norm(ds),
    }


def _row(r: dict[str, Any]) -> str:
    if "failed" in r:
        return f"| {r['label']} | diverged: {r['failed']} | | | | | {r['wall']:.0f} |"
    settle = "never" if np.isnan(r["settle"]) else f"{r['settle']:.2f}"
    return (
        f"| {r['label']} | {r['peak']:.3g} | {r['tail']:.3g} | {settle} | {r['sat']:.1%} | "
        f"{r['sep']:.3g} ({r['pair']}) | {r['wall']:.0f} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=30.0, help="plants table, s")
    ap.add_argument("--rate-duration", type=float, default=40.0, help="rates table, s")
    ap.add_argument("--tables", default="plants,rates", help="plants, rates or both")
    ap.add_argument("--out", default=str(ROOT / "docs" / "figures" / "quadrotors.png"))
    args = ap.parse_args()
    d, dr = args.duration, args.rate_duration
    plants: list[Case] = [
        ("double integrator, calm", "double integrator", False, 100.0, 1.0, d, 0.002),
        ("Crazyflie, calm", "crazyflie", False, 100.0, 1.0, d, 0.002),
        ("Crazyflie, Dryden gust", "crazyflie", True, 100.0, 1.0, d, 0.002),
        ("Hummingbird, calm", "hummingbird", False, 100.0, 1.0, d, 0.002),
        ("Hummingbird, Dryden gust", "hummingbird", True, 100.0, 1.0, d, 0.002),
        ("Crazyflie, calm, kappa = 0.5", "crazyflie", False, 100.0, 0.5, d, 0.002),
    ]
    # a physics step of 1 ms divides every law period of the rates table
    rates: list[Case] = [
        (f"Crazyflie, strong gust, {r:g} Hz", "crazyflie", "strong", r, 1.0, dr, 0.001)
        for r in (50, 100, 200, 500)
    ]
    tables = args.tables.split(",")
    plants = plants if "plants" in tables else []
    rates = rates if "rates" in tables else []
    for case in plants + rates:  # every case is valid before any work starts
        _scenario(case)
    with ProcessPoolExecutor(2) as pool:
        results = list(pool.map(_run, plants + rates))
    head = (
        "| run | peak max_i abs(e_i) m | tail m (RMS, last 20 %) | settle < 0.1 m, s | "
        "sat | min separation m (pair @ t) | wall s |\n|---|---|---|---|---|---|---|"
    )
    if plants:
        print(f"Plants ({d:g} s, law at 100 Hz, physics step 2 ms, samples every 0.1 s):")
        print(head)
        for r in results[: len(plants)]:
            print(_row(r))
    if rates:
        print(f"\nLaw rate, Crazyflie, gust {STRONG} ({dr:g} s, physics step 1 ms):\n{head}")
        for r in results[len(plants) :]:
            print(_row(r))
    if not plants:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
    for r in results[: len(plants)]:
        if "en" in r:
            ax.semilogy(r["t"], r["en"], label=r["label"])
    ax.set(xlabel="time (s)", ylabel="max_i |e_i| (m)", title="The paper's law, 1/10 scale")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(args.out, dpi=120)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
