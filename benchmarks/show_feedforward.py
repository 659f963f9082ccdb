"""What a moving formation costs the law's tracking, with and without its feedforward
(docs/theory.md, "Formations that change in flight").

    python benchmarks/show_feedforward.py [--drones 16] [--transition 4]

A ``--drones`` grid behind a hovering leader, at rest at its slots (``model_start =
"slot"``), flies a ring and then a line (each move over ``--transition`` seconds). For
each engine, with the nominal model exact and with model error (``dE = 0.2``, ``dGamma =
0.3``), prints for each ``formation.feedforward`` the largest ``|e_show - e_const|`` (the
tracking error the transitions add to that of the same flight without a schedule) and
the largest ``|e|`` after the first transition starts.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from benchmarks._shows import ring_then_line, small_show
from formflight.core.plant import Plant
from formflight.engines import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--drones", type=int, default=16)
    ap.add_argument("--transition", type=float, default=4.0)
    a = ap.parse_args()
    T = a.transition
    sc = small_show(
        ring_then_line(T, 1.5 * a.drones / np.pi), n=a.drones, knn=3, leaders=3,
        duration=24.0, sample_interval=0.04, height=0.0, dE=0.2, dGamma=0.3,
    ).with_settings(rtol=1e-9, atol=1e-11)  # fmt: skip
    assert sc.show is not None
    d = float(np.linalg.norm(np.diff(sc.show.slots, axis=0), axis=-1).max())
    print(f"{a.drones} drones, transitions of {T} s, longest slot move {d:.2f} m")
    pl = sc.plant
    exact = replace(sc, plant=Plant(pl.E_nom, pl.Gamma_nom, 0 * pl.dE, 0 * pl.dGamma))
    for model, base in (("nominal model exact", exact), ("dE = 0.2, dGamma = 0.3", sc)):
        for mode in ("continuous", "sampled"):
            b = base.with_settings(mode=mode)
            const = simulate(replace(b, show=None))
            for ff in ("slot", "model", "none"):
                assert b.show is not None
                ds = simulate(replace(b, show=replace(b.show, feedforward=ff)))
                added = np.linalg.norm(ds.e.values - const.e.values, axis=-1).max()
                after = np.linalg.norm(ds.e.values, axis=-1)[ds.time.values >= 4.0].max()
                print(
                    f"  {model:24s} {mode:10s} feedforward = {ff:5s}: "
                    f"added |e| {added:9.3g} m, max |e| {after:9.3g} m"
                )


if __name__ == "__main__":
    main()
