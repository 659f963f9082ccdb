"""Campaign throughput: points per minute of ``formflight.sweep`` on 1 and 2 Dask workers
against a plain sequential loop over the same points, in one run.

``python benchmarks/sweep.py [--points 12] [--duration 20]`` sweeps ``gains.kappa`` over
``--points`` values on the paper's scenario (``examples/paper.toml``) shortened to
``--duration`` s. The loop runs :func:`formflight.campaign.run_point` in this process
after :func:`formflight.engines.warm_up`; each Dask run uses a ``LocalCluster`` started
(and warmed up, once per worker) before the clock starts, whose start is printed apart.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dask.distributed import Client

from formflight.campaign import parse_vary, points, run_campaign, run_point
from formflight.campaign.execute import local_cluster
from formflight.campaign.point import WarmUp
from formflight.engines import warm_up
from formflight.scenario import read_document

PAPER = Path(__file__).resolve().parents[1] / "examples" / "paper.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=12)
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    base = read_document(PAPER)
    base["simulation"]["duration"] = args.duration
    vary = [parse_vary(f"gains.kappa=0.5:4:{args.points}")]
    print(f"{args.points} points of the paper's scenario, {args.duration:g} s each")
    warm_up()
    t0 = time.perf_counter()
    for p in points(base, vary, 1, 0):
        run_point(p.doc, None, "paper", False)
    loop = time.perf_counter() - t0
    print(f"{'sequential loop':<18} {args.points / loop * 60:8.1f} points/min  ({loop:.2f} s)")
    for workers in (1, 2):
        t0 = time.perf_counter()
        cluster = local_cluster(workers)
        with Client(cluster) as client:
            client.register_plugin(WarmUp())
            start = time.perf_counter() - t0
            t0 = time.perf_counter()
            run_campaign(base, vary, name="paper", client=client, progress=False)
            wall = time.perf_counter() - t0
        cluster.close()
        print(
            f"{f'dask, {workers} worker(s)':<18} {args.points / wall * 60:8.1f} points/min  "
            f"({wall:.2f} s; cluster start and warm-up {start:.1f} s, not counted)"
        )


if __name__ == "__main__":
    main()
