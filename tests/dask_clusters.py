"""The tests' Dask clusters: real ``LocalCluster``s on loopback, no dashboard."""

from __future__ import annotations

from typing import Any


def loopback_cluster(workers: int = 2, processes: bool = True) -> Any:
    """``workers`` of one thread each on 127.0.0.1 (processes under nannies, or threads of
    this process with ``processes=False``), the scheduler's health routes on a free port."""
    from dask.distributed import LocalCluster

    where = {"host": "127.0.0.1"} if processes else {}  # threads talk in-process
    return LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=processes,
        dashboard_address=None,
        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
        **where,
    )
