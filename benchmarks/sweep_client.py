"""A campaign's client cost per point: what ``formflight sweep`` spends in its own process,
part by part, against what the workers deliver, in one run.

``python benchmarks/sweep_client.py [--points 10000] [--workers 2] [--duration 0.05]``
sweeps ``gains.kappa`` x ``gains.mu_zeta`` (a square grid of about ``--points`` points) on
the paper's scenario shortened to ``--duration`` s, into a fresh folder, on a
``LocalCluster`` of ``--workers`` workers started and warmed up before the clock starts.
Printed per part, in ms per point: building the points (documents, hashes), the spot
check (every value of every key once), the whole campaign's wall time, and the records'
writing alone (``PointStore.save`` on 8 threads, as the campaign does). The ratio
``workers' rate / client's rate`` says how far the client is from bounding the campaign:
above 1 the workers, not the client, set the pace.
"""

from __future__ import annotations

import argparse
import math
import shutil
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from dask.distributed import Client

from formflight.campaign import parse_vary, points, run_campaign
from formflight.campaign.execute import SAVERS, local_cluster, spot_points, validate
from formflight.campaign.point import FIGURES, WarmUp
from formflight.campaign.store import PointStore
from formflight.scenario import read_document
from formflight.tables import format_table

PAPER = Path(__file__).resolve().parents[1] / "examples" / "paper.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=10_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=0.05)
    args = ap.parse_args()
    side = max(1, math.isqrt(args.points))
    base = read_document(PAPER)
    base["simulation"]["duration"] = args.duration
    vary = [parse_vary(f"gains.kappa=0.5:4:{side}"), parse_vary(f"gains.mu_zeta=2:20:{side}")]
    n = side * side
    t = time.perf_counter()
    pts = points(base, vary, 1, 0)
    build = time.perf_counter() - t
    t = time.perf_counter()
    validate(spot_points(pts, vary), vary, None, "paper")
    spot = time.perf_counter() - t
    out = Path(tempfile.mkdtemp(prefix="sweep-client-"))
    try:
        store = PointStore(out / "store", False, False)
        record = dict.fromkeys(FIGURES, 1.0)
        record.update(status="ok", reason="")
        t = time.perf_counter()
        with ThreadPoolExecutor(SAVERS) as ex:
            list(ex.map(lambda p: store.save(p, record, None), pts))
        save = time.perf_counter() - t
        cluster = local_cluster(args.workers)
        with Client(cluster) as client:
            client.register_plugin(WarmUp())
            print(f"{n} points of {args.duration:g} s on {args.workers} workers ...", flush=True)
            t = time.perf_counter()
            res = run_campaign(base, vary, out=out / "run", client=client, progress=True)
            whole = time.perf_counter() - t
        cluster.close()
    finally:
        shutil.rmtree(out, ignore_errors=True)
    ok = sum(r["status"] == "ok" for r in res.records)
    client_ms = (build + spot + save) / n * 1e3
    rows = [
        ["build the points", build / n * 1e3],
        ["spot check", spot / n * 1e3],
        ["write the records (8 threads)", save / n * 1e3],
        ["client, all of the above", client_ms],
        ["whole campaign (wall)", whole / n * 1e3],
    ]
    print(format_table([("part", "<32"), ("ms / point", ">10.3f")], rows))
    print(
        f"{ok} of {n} points ok; the workers delivered {n / whole:.0f} points/s, the client "
        f"alone could handle {1e3 / client_ms:.0f}: ratio {1e3 / client_ms / (n / whole):.1f}"
    )


if __name__ == "__main__":
    main()
