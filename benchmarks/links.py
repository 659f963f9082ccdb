"""Unreliable links (``[network]``), measured: hold strategies under loss and delay.

    python benchmarks/links.py [--parts a b c d e] [--duration 100] [--json out.json]
                               [--figures docs/figures]

(a) the paper (gain set 1, sampled 100 Hz): a grid of loss x constant delay for each hold
    strategy: peak and tail error (max_i |e_i| over the last 10 s), settling time (first
    time after which max_i |e_i| stays below 0.1 m), the breaking point (the smallest delay
    per loss, and loss per delay, at which the tail error exceeds 0.5 m or the run blows up),
    beside the delay margin ``formflight check`` computes;
(b) the sampled engine against the continuous one (no loss) at 25 ... 400 Hz, without
    delay (where both strategies use this tick's values) and with a one-tick delay, on the
    paper and on examples/hard-digraph.toml; the order of convergence in the period;
(c) switching between two graphs neither of which has a spanning tree, whose union has
    one or not: check's status and the tracking error;
(d) event-triggered sending: p_hat threshold sweep -> messages/s per drone vs tail error;
(e) the hard digraph under constant delays: the measured loss of stability against the
    tick system's delay margin per strategy.

Every run is seeded (network seed 1); the tables are printed as each row completes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from formflight import SimulationError, paper_scenario, simulate
from formflight.blas import single_threaded
from formflight.engines import warm_up
from formflight.network import NetworkModel
from formflight.network.model import Delay, Loss, Trigger
from formflight.results.metrics import error_norm, settling_time
from formflight.scenario import Scenario, load_scenario, load_spec
from formflight.scenario.checks import check
from formflight.scenario.delay_margin import observer_loop, tick_margin

ROOT = Path(__file__).resolve().parents[1]
LOSSES = (0.0, 0.2, 0.4, 0.6, 0.8)
DELAYS = (0.0, 0.05, 0.1, 0.2, 0.5)
HOLDS = ("hold", "extrapolate")
RATES = (25.0, 50.0, 100.0, 200.0, 400.0)
BREAK = 0.5  # m: tail error beyond which a run counts as broken
BAND = 0.1  # m: settling band
TAIL = 10.0  # s
SEED = 1


def machine() -> str:
    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{name}, {os.cpu_count()} cores, Python {platform.python_version()}"


def measure(sc: Scenario) -> dict[str, Any]:
    """Peak, tail, settling of one run (``diverged`` on a blow-up)."""
    t0 = time.perf_counter()
    try:
        ds = simulate(sc)
    except SimulationError as exc:
        return {"diverged": True, "at": exc.time, "wall": time.perf_counter() - t0}
    en = error_norm(ds)
    t = ds["time"].values
    return {
        "diverged": False,
        "peak": float(en.max()),
        "tail": float(en[t >= t[-1] - TAIL].max()),
        "settle": settling_time(ds, BAND),
        "msgs": float(ds.attrs.get("network_messages_per_s_per_drone", math.nan)),
        "wall": time.perf_counter() - t0,
        "ds": ds,
    }


def cell(r: dict[str, Any], key: str) -> str:
    if r["diverged"]:
        return "diverged"
    v = r[key]
    if key == "settle":
        return "never" if math.isnan(v) else f"{v:.1f}"
    return f"{v:.3g}"


def with_net(sc: Scenario, **kw: Any) -> Scenario:
    return replace(sc, network=NetworkModel(seed=SEED, **kw))


def broken(r: dict[str, Any]) -> bool:
    return bool(r["diverged"] or not r["tail"] <= BREAK)


# -- (a) ------------------------------------------------------------------------------------
def part_a(duration: float, out: dict[str, Any]) -> None:
    base = paper_scenario(1).with_settings(mode="sampled", rate_hz=100.0, duration=duration)
    print(f"\n(a) paper, gain set 1, sampled 100 Hz, {duration:g} s; loss x delay (s)")
    grid: dict[str, dict[str, Any]] = {}
    for hold in HOLDS:
        for lo in LOSSES:
            for de in DELAYS:
                r = measure(with_net(base, loss=Loss(good=lo), delay=Delay(base=de), hold=hold))
                r.pop("ds", None)
                grid[f"{hold}/{lo}/{de}"] = r
                print(
                    f"  {hold:<11} loss {lo:<4g} delay {de:<5g} peak {cell(r, 'peak'):>8} "
                    f"tail {cell(r, 'tail'):>8} settle {cell(r, 'settle'):>6} "
                    f"({r['wall']:.1f} s)",
                    flush=True,
                )
    out["grid"] = grid
    for key, title in (("tail", "tail error (m)"), ("settle", "settling time (s), 0.1 m band")):
        print(f"\n  {title}: rows loss, columns delay; hold | extrapolate")
        head = "  loss  " + " ".join(f"{d:>8g}" for d in DELAYS)
        print(head + "   |" + " ".join(f"{d:>8g}" for d in DELAYS))
        for lo in LOSSES:
            row = [
                " ".join(f"{cell(grid[f'{h}/{lo}/{de}'], key):>8}" for de in DELAYS) for h in HOLDS
            ]
            print(f"  {lo:<5g} {row[0]}   |{row[1]}")
    peak = [grid[k]["peak"] for k in grid if not grid[k]["diverged"]]
    print(f"\n  peak error over the grid: {min(peak):.4g} .. {max(peak):.4g} m (initial offsets)")
    spec = load_spec(ROOT / "examples" / "lossy-paper.toml")
    loop = observer_loop(spec.leader().alpha0, spec.graph, spec.mu_zeta)
    print(f"\n  breaking point (tail > {BREAK:g} m or diverged) and the theory:")
    out["breaking"] = {}
    for hold in HOLDS:
        tm = tick_margin(loop, 0.01, hold, 200)
        theory = (
            f"{tm.first} ticks = {tm.first / 100:g} s"
            if tm.first is not None
            else f"none up to {tm.checked} ticks ({tm.checked / 100:g} s)"
        )
        per_loss = []
        for lo in LOSSES:
            d = next((de for de in DELAYS if broken(grid[f"{hold}/{lo}/{de}"])), None)
            per_loss.append("-" if d is None else f"{d:g}")
        per_delay = []
        for de in DELAYS:
            lo2 = next((lo for lo in LOSSES if broken(grid[f"{hold}/{lo}/{de}"])), None)
            per_delay.append("-" if lo2 is None else f"{lo2:g}")
        out["breaking"][hold] = {"delay_per_loss": per_loss, "loss_per_delay": per_delay}
        print(
            f"  {hold:<11} smallest breaking delay per loss {LOSSES}: {per_loss}; "
            f"smallest breaking loss per delay {DELAYS}: {per_delay}; "
            f"tick-system delay margin (check): {theory}"
        )


# -- (b) ------------------------------------------------------------------------------------
def part_b(out: dict[str, Any]) -> None:
    hard = load_scenario(ROOT / "examples" / "hard-digraph.toml")
    cases = [
        (
            "paper (gain set 1), 30 s",
            paper_scenario(1).with_settings(duration=30.0, sample_interval=0.04),
        ),
        ("hard digraph, 40 s", hard.with_settings(duration=40.0, sample_interval=0.04)),
    ]
    print("\n(b) max |p - p_continuous| over all samples (m); continuous DOP853 rtol 1e-10")
    out["order"] = {}
    for name, sc in cases:
        ref = simulate(sc.with_settings(mode="continuous", rtol=1e-10, atol=1e-12))
        p_ref = ref["p"].values
        cols = ["no delay (both)", "1 tick, hold", "1 tick, extrapolate"]
        print(f"\n  {name}")
        print(f"  {'rate Hz':>8} " + " ".join(f"{c:>20}" for c in cols))
        errs: dict[str, list[float]] = {c: [] for c in cols}
        for rate in RATES:
            s = sc.with_settings(mode="sampled", rate_hz=rate)
            runs = [s] + [
                with_net(s, delay=Delay(base=1.0 / rate), hold=h)  # type: ignore[arg-type]
                for h in HOLDS
            ]
            row = []
            for c, run in zip(cols, runs):
                try:
                    e = float(np.abs(simulate(run)["p"].values - p_ref).max())
                except SimulationError:
                    e = math.nan
                errs[c].append(e)
                row.append(f"{e:>20.4g}")
            print(f"  {rate:>8g} " + " ".join(row), flush=True)
        dts = np.log(1.0 / np.asarray(RATES))
        orders = []
        for c in cols:
            y = np.log(np.asarray(errs[c]))
            ok = np.isfinite(y)
            orders.append(float(np.polyfit(dts[ok], y[ok], 1)[0]) if ok.sum() >= 2 else math.nan)
        print(f"  {'order':>8} " + " ".join(f"{o:>20.2f}" for o in orders))
        out["order"][name] = {"errors": errs, "order": dict(zip(cols, orders))}


# -- (c) ------------------------------------------------------------------------------------
SWITCH = {
    "union has a spanning tree": (
        [[0, 1], [1, 2], [2, 4]],
        [[1, 3], [2, 3], [3, 5]],
    ),
    "union has none (drone 5 unreached)": (
        [[0, 1], [1, 2], [1, 3]],
        [[2, 3], [2, 4]],
    ),
}


def part_c(duration: float, out: dict[str, Any]) -> None:
    text = (ROOT / "examples" / "lossy-paper.toml").read_text()
    text = text.replace("loss = 0.2 ", "loss = 0.0 ").replace("delay = 0.05 ", "delay = 0.0 ")
    text = text.replace("duration = 100.0", f"duration = {duration:g}")
    times = list(np.arange(0.0, duration, 1.0))
    print(
        f"\n(c) switching every 1 s between graphs A and B (paper, 100 Hz, {duration:g} s; "
        "check: the union over 2 s windows)"
    )
    out["switching"] = {}
    for name, (ga, gb) in SWITCH.items():
        order = [k % 2 for k in range(len(times))]
        table = (
            f'\n[network.switching]\nkind = "schedule"\ngraphs = [{ga}, {gb}]\n'
            f"times = {[float(t) for t in times]}\norder = {order}\nwindow = 2.0\n"
        )
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "switch.toml"
            path.write_text(text + table)
            status = check(load_spec(path)).status
            r = measure(load_scenario(path))
        r.pop("ds", None)
        out["switching"][name] = {**r, "check_status": status}
        print(
            f"  {name:<36} A = {ga}, B = {gb}: check exit {status}; peak {cell(r, 'peak')} m, "
            f"tail {cell(r, 'tail')} m, settle {cell(r, 'settle')} s",
            flush=True,
        )


# -- (d) ------------------------------------------------------------------------------------
def part_d(duration: float, out: dict[str, Any]) -> None:
    base = paper_scenario(1).with_settings(mode="sampled", rate_hz=100.0, duration=duration)
    thresholds = (None, 0.001, 0.01, 0.03, 0.1, 0.3, 1.0)
    print(
        f"\n(d) event-triggered sending (paper, 100 Hz, {duration:g} s, no loss, no delay; "
        "alpha threshold 1e-4, heartbeat 1 s): messages/s per drone vs tail error (m)"
    )
    print(f"  {'p_hat m':>8} " + " ".join(f"{h + ' msg/s':>17} {h + ' tail':>17}" for h in HOLDS))
    out["trigger"] = {}
    for th in thresholds:
        cells = []
        for hold in HOLDS:
            trig = None if th is None else Trigger(alpha=1e-4, p_hat=th, heartbeat=1.0)
            r = measure(with_net(base, hold=hold, trigger=trig))
            r.pop("ds", None)
            out["trigger"][f"{hold}/{th}"] = r
            cells.append(f"{r['msgs']:>17.1f} {cell(r, 'tail'):>17}")
        print(f"  {'none' if th is None else f'{th:g}':>8} " + " ".join(cells), flush=True)


# -- (e) ------------------------------------------------------------------------------------
def part_e(out: dict[str, Any]) -> None:
    hard = load_scenario(ROOT / "examples" / "hard-digraph.toml").with_settings(
        mode="sampled", rate_hz=100.0, duration=40.0
    )
    spec = load_spec(ROOT / "examples" / "hard-digraph.toml")
    loop = observer_loop(spec.leader().alpha0, spec.graph, spec.mu_zeta)
    delays = (0.0, 0.05, 0.08, 0.09, 0.1, 0.12, 0.2)
    print("\n(e) hard digraph, 100 Hz, 40 s, no loss: tail error (m) under constant delay (s)")
    out["hard_delay"] = {}
    for hold in HOLDS:
        tm = tick_margin(loop, 0.01, hold, 60)
        theory = f"{tm.first} ticks" if tm.first is not None else f"none up to {tm.checked} ticks"
        row = []
        for de in delays:
            r = measure(with_net(hard, delay=Delay(base=de), hold=hold))
            r.pop("ds", None)
            out["hard_delay"][f"{hold}/{de}"] = r
            row.append(f"{de:g}: {cell(r, 'tail')}")
        print(f"  {hold:<11} " + ", ".join(row) + f"; tick-system margin (check): {theory}")


def figures(out: dict[str, Any], where: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    where.mkdir(parents=True, exist_ok=True)
    if "grid" in out:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), constrained_layout=True)
        for ax, hold in zip(axes, HOLDS):
            Z = np.array(
                [
                    [
                        math.nan
                        if out["grid"][f"{hold}/{lo}/{de}"]["diverged"]
                        else out["grid"][f"{hold}/{lo}/{de}"]["tail"]
                        for de in DELAYS
                    ]
                    for lo in LOSSES
                ]
            )
            im = ax.imshow(np.log10(Z), origin="lower", cmap="viridis", vmin=-2, vmax=1)
            for a in range(len(LOSSES)):
                for b in range(len(DELAYS)):
                    ax.text(b, a, f"{Z[a, b]:.3g}", ha="center", va="center", color="w", size=8)
            ax.set_xticks(range(len(DELAYS)), [f"{d:g}" for d in DELAYS])
            ax.set_yticks(range(len(LOSSES)), [f"{lo:g}" for lo in LOSSES])
            ax.set_xlabel("delay (s)")
            ax.set_ylabel("loss probability")
            ax.set_title(f'hold = "{hold}"')
        fig.colorbar(im, ax=axes, label="log10 tail error (m), last 10 s")
        fig.suptitle("paper, gain set 1, sampled 100 Hz: max_i |e_i| over the last 10 s")
        fig.savefig(where / "links-grid.png", dpi=110)
        plt.close(fig)
    if "trigger" in out:
        fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
        for hold, mark in zip(HOLDS, "os"):
            pts = [(r["msgs"], r["tail"]) for k, r in out["trigger"].items() if k.startswith(hold)]
            pts = [p for p in pts if math.isfinite(p[1])]
            x, y = zip(*sorted(pts))
            ax.loglog(x, y, marker=mark, label=f'hold = "{hold}"')
        ax.set_xlabel("messages per second per drone")
        ax.set_ylabel("tail error (m), last 10 s")
        ax.set_title("event-triggered sending, paper, 100 Hz")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        fig.savefig(where / "links-trigger.png", dpi=110)
        plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--parts", nargs="+", default=list("abcde"), choices=list("abcde"))
    ap.add_argument("--duration", type=float, default=100.0, help="flight of parts a, c, d (s)")
    ap.add_argument("--json", type=Path, default=None, help="write the numbers here")
    ap.add_argument("--figures", type=Path, default=None, help="write links-*.png here")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    t0 = time.perf_counter()
    warm_up()
    print(f"kernels loaded in {time.perf_counter() - t0:.1f} s")
    out: dict[str, Any] = {"machine": machine()}
    with single_threaded():
        if "a" in args.parts:
            part_a(args.duration, out)
        if "b" in args.parts:
            part_b(out)
        if "c" in args.parts:
            part_c(min(args.duration, 60.0), out)
        if "d" in args.parts:
            part_d(args.duration, out)
        if "e" in args.parts:
            part_e(out)
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1, default=float))
    if args.figures is not None:
        figures(out, args.figures)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
