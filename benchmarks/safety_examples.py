"""Every example flown through ``formflight run`` in sampled mode with the safety filter,
without and with a ``[network]`` table (loss 0.2, delay 0.05 s): the issue's table.

    python benchmarks/safety_examples.py [--only grid-50 crazyflie] [--max-speed auto]
                                         [--conditioning back_calculation] [--out DIR]

Each example's document gets ``simulation.mode = "sampled"`` and a ``[safety]`` table:
``filter = "barrier"``, a radius its formation allows (1 m; 0.1 m for the Crazyflies),
``max_speed`` and ``conditioning`` as given (the defaults are what the guarantee and the
crowd's convergence need: docs/safety.md). The files are written as TOML and flown by the
command line; a row gives the closest approach, the samples inside the radius, the
infeasible drone-ticks, the final ``max_i |e_i|``, the time the filter acted and the
command's exit status (0 fine, 3 radius broken, 4 not converged or held apart).
``lossy-paper`` has its own ``[network]`` table; the shows (``show*.toml``: their own
filter, flown by the show engine) and ``robustness.py`` (a script) are not formation
examples.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
import xarray as xr

from formflight.scenario import read_document

ROOT = Path(__file__).resolve().parents[1]
#: Not formation examples: the shows (``show*``: their own filter and engine).
SHOWS = "show"
#: The issue's link setting.
NETWORK = {"seed": 2022, "loss": 0.2, "delay": 0.05}


def examples(only: list[str] | None) -> list[Path]:
    """The example scenario files, by name."""
    files = sorted(
        p for p in (ROOT / "examples").iterdir() if p.suffix in (".toml", ".yaml", ".yml")
    )
    files = [p for p in files if not p.stem.startswith(SHOWS)]
    return [p for p in files if only is None or p.stem in only]


def document(
    path: Path, linked: bool, max_speed: str, conditioning: str, neighbours: str = "sensed",
    neighbour_accel: float = 20.0,
) -> dict[str, Any]:  # fmt: skip
    """``path``'s document, sampled and filtered (``linked``: with :data:`NETWORK`; the
    neighbours' states then ``neighbours``: sensed onboard or over the links, assuming
    ``neighbour_accel`` m/s^2 of drones without ``u_max``)."""
    doc = read_document(path)
    rotorpy = doc.get("plant", {}).get("model") == "rotorpy"
    doc.setdefault("simulation", {})["mode"] = "sampled"
    safety: dict[str, Any] = dict(doc.get("safety", {}))
    safety.update(radius=0.1 if rotorpy else 1.0, filter="barrier", conditioning=conditioning)
    if max_speed != "none":
        safety["max_speed"] = max_speed if max_speed == "auto" else float(max_speed)
    doc["safety"] = safety
    if linked and "network" not in doc:
        doc["network"] = dict(NETWORK)
    if "network" in doc and neighbours == "links":
        safety["neighbours"] = "links"
        if doc.get("drones", {}).get("u_max") is None:
            safety["neighbour_accel"] = neighbour_accel
    return doc


def fly(doc: dict[str, Any], name: str, work: Path) -> dict[str, Any]:
    """Fly ``doc`` with ``formflight run``; its row."""
    src = work / f"{name}.toml"
    src.write_text(tomli_w.dumps(doc))
    out = work / name
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "formflight", "run", str(src), "--out", str(out), "--force",
           "--no-progress"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    nc = out / f"{name}.nc"
    if not nc.exists():
        return {"exit": done.returncode, "error": (done.stderr or done.stdout).strip()[-300:]}
    with xr.open_dataset(nc) as ds:
        sep = ds["min_separation"].values
        radius = float(doc["safety"]["radius"])
        final = float(np.linalg.norm(ds["e"].values[-1], axis=-1).max())
        return {
            "exit": done.returncode,
            "closest": float(np.nanmin(sep)),
            "inside": int((sep < radius).sum()),
            "infeasible": int(ds.attrs.get("filter_infeasible_ticks", 0)),
            "final": final,
            "acted": float(ds.attrs.get("filter_active_s", 0.0)),
            "wall": wall,
        }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", help="example names (file stems)")
    ap.add_argument("--max-speed", default="auto", help="the speed barrier: auto, none or m/s")
    ap.add_argument("--conditioning", choices=["none", "back_calculation"],
                    default="back_calculation")  # fmt: skip
    ap.add_argument("--neighbours", choices=["sensed", "links"], default="sensed",
                    help="with a [network] table: the neighbours' states sensed onboard "
                    "or received over the links")  # fmt: skip
    ap.add_argument("--neighbour-accel", type=float, default=20.0,
                    help="with links: m/s^2 assumed of drones without u_max")  # fmt: skip
    ap.add_argument("--links", nargs="+", choices=["none", "lossy"], default=["none", "lossy"],
                    help="fly without a [network] table, with the lossy one, or both")  # fmt: skip
    ap.add_argument("--out", type=Path, help="keep the scenario files and results here")
    a = ap.parse_args()
    work = a.out or Path(tempfile.mkdtemp(prefix="safety-examples-"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"{'example':<22} {'network':<8} {'closest m':>10} {'< R':>4} {'infeas':>7} "
          f"{'final |e| m':>12} {'acted s':>8} {'exit':>5} {'wall s':>7}", flush=True)  # fmt: skip
    for path in examples(a.only):
        for linked in (x == "lossy" for x in a.links):
            doc = document(path, linked, a.max_speed, a.conditioning, a.neighbours,
                           a.neighbour_accel)  # fmt: skip
            own = linked and "network" in read_document(path)
            if not linked and "network" in doc:
                label = "its own"
            elif own:
                continue  # its own table: flown once
            else:
                label = "0.2/50ms" if linked else "none"
            r = fly(doc, f"{path.stem}{'-net' if linked else ''}", work)
            if "error" in r:
                print(f"{path.stem:<22} {label:<8} refused (exit {r['exit']}): {r['error']}")
                continue
            print(f"{path.stem:<22} {label:<8} {r['closest']:>10.4g} {r['inside']:>4} "
                  f"{r['infeasible']:>7} {r['final']:>12.4g} {r['acted']:>8.2f} "
                  f"{r['exit']:>5} {r['wall']:>7.1f}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
