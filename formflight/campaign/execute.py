"""Running a campaign on Dask: validate every point, skip the stored ones, run the rest on
the workers, write each record as it completes, assemble ``sweep.nc``.

Execution: a ``dask.distributed.LocalCluster`` (``workers`` processes, one thread each,
loopback, no dashboard) unless ``scheduler`` names an existing cluster
(``tcp://HOST:PORT``) or ``client`` is a :class:`dask.distributed.Client` the caller
already has. Each worker compiles or loads the kernels once when it joins (the
:class:`~formflight.campaign.point.WarmUp` plugin). The records are written by this
process as the points complete, so the workers need no shared folder and an interrupt
keeps every completed point.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from tqdm import tqdm

from ..errors import ScenarioError
from ..results.output import OutputDir
from ..scenario import parse_document, read_document
from ..scenario.files import bundled
from ..version import __version__
from .figures import drawable, plot_sweep
from .grid import Point, points, seeded_tables
from .point import FIGURES, STATUS_NAMES, WarmUp, failed_record, no_dask_locks, run_point
from .store import PointStore
from .vary import Vary, as_vary
from .watchdog import POINT_TIMEOUT, Watchdog

log = logging.getLogger(__name__)

SWEEP_FILE = "sweep.nc"
#: the campaign's figure (:func:`~formflight.campaign.figures.plot_sweep`), beside sweep.nc
FIGURE_FILES = ("sweep.png", "sweep.pdf")


@dataclass
class Outcome:
    """A finished campaign: the dataset and how many points ran or were reused."""

    dataset: xr.Dataset
    points: list[Point]
    records: list[dict[str, Any]]
    computed: int = 0
    reused: int = 0
    varies: list[Vary] = field(default_factory=list)
    #: the files written to ``out`` (sweep.nc and the figure), after the commit
    written: list[Path] = field(default_factory=list)


#: the campaign's client builds this many points' scenarios at most before any work
#: (:func:`spot_points`); the workers build every point's anyway
SPOT_MAX = 64


def spot_points(pts: Sequence[Point], varies: list[Vary]) -> list[Point]:
    """The points whose scenarios the client builds before any work: every value of every
    varied key at least once (point ``j`` takes value ``j mod len`` of each key), the
    first sample's only, at most :data:`SPOT_MAX`; a grid of 10,000 points over two keys
    of 100 values is checked in 100 builds, not 10,000. A point the spot check did not
    build and whose scenario is refused is recorded as failed, with the message."""
    first = [p for p in pts if p.sample <= 0]
    if not varies:
        return first[:1]
    by_index = {p.index[: len(varies)]: p for p in first}
    sizes = [len(v.values) for v in varies]
    chosen: dict[str, Point] = {}
    for j in range(min(max(sizes), SPOT_MAX)):
        p = by_index[tuple(j % n for n in sizes)]
        chosen.setdefault(p.digest, p)
    return list(chosen.values())


def validate(pts: Sequence[Point], varies: list[Vary], source: str | None, name: str) -> None:
    """Build each of ``pts``' scenarios (with the files the client read for it); the
    first invalid one is a :class:`ScenarioError` naming the point."""
    for p in pts:
        try:
            with bundled(p.files):
                parse_document(p.doc, source, name).scenario()
        except ScenarioError as exc:
            raise ScenarioError(
                p.label(varies) or "the base scenario", f"{exc.field}: {exc.message}", source
            ) from None


def dashboard_address(text: str) -> str:
    """``--dashboard [HOST:]PORT`` as Dask's address; a bare port is on 127.0.0.1."""
    host, sep, port = text.rpartition(":")
    host = host if sep else "127.0.0.1"
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number <= 65535 or not host:
        raise ScenarioError(
            "--dashboard", f"{text!r} is not [HOST:]PORT (e.g. 8787 or 127.0.0.1:8787)"
        )
    try:
        import bokeh  # noqa: F401  (Dask serves its dashboard with bokeh)
    except ImportError:
        raise ScenarioError(
            "--dashboard", "needs bokeh: pip install 'formflight[dashboard]'"
        ) from None
    return f"{host}:{number}"


def local_cluster(workers: int, dashboard: str | None = None) -> Any:
    """The campaign's own Dask cluster: ``workers`` processes of one thread on 127.0.0.1;
    no dashboard unless ``dashboard`` (``HOST:PORT``, see :func:`dashboard_address`)
    names where to serve it (without it, the scheduler's health routes are on a free
    loopback port, not :8787)."""
    from dask.distributed import LocalCluster

    return LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=dashboard,
        scheduler_kwargs={} if dashboard else {"dashboard_address": "127.0.0.1:0"},
        silence_logs=logging.CRITICAL,  # a worker losing its heartbeat at shutdown
    )


def _client(scheduler: str | None, workers: int, dashboard: str | None) -> tuple[Any, Any]:
    from dask.distributed import Client

    if scheduler is not None:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise ScenarioError("--scheduler", f"cannot reach {scheduler!r}: {exc}") from None
    cluster = local_cluster(workers, dashboard)
    return Client(cluster), cluster


#: threads that write the points' records: each write is two fsyncs, which overlap
SAVERS = 8


def killed_reason(exc: BaseException) -> str:
    """Why Dask gave up on a point: it lost a worker while holding it as many times as the
    scheduler allows (``distributed.scheduler.allowed-failures``), and again when the point
    was submitted once more on its own."""
    import dask

    allowed = dask.config.get("distributed.scheduler.allowed-failures", 3)
    return (
        f"KilledWorker: the point's worker died {allowed + 1} times while running it, and "
        "again when it ran once more on its own (out of memory, a crash in compiled code, "
        f"or killed); {exc}"
    )


def _run(
    todo: list[Point],
    store: PointStore | None,
    records: dict[str, dict[str, Any]],
    args: tuple[str | None, str, bool],
    client: Any,
    progress: bool,
    point_timeout: float | None = POINT_TIMEOUT,
) -> None:
    """Run ``todo`` on ``client``; each record is kept in ``records`` and written to
    ``store`` (by :data:`SAVERS` threads) as its point completes. A point that killed its
    workers, or ran past ``point_timeout`` s (None: no limit; :mod:`.watchdog`), is
    recorded as crashed; an interrupt writes what has arrived, then raises."""
    from concurrent.futures import ThreadPoolExecutor

    from dask.distributed import as_completed
    from distributed.scheduler import KilledWorker

    client.register_plugin(WarmUp())
    source, name, keep = args

    def submit(p: Point, suffix: str = "") -> Any:
        key = f"formflight-point-{p.digest}{suffix}"
        return client.submit(run_point, p.doc, source, name, keep, p.files, key=key)

    futures = {submit(p): p for p in todo}
    again: set[str] = set()  # points run once more after a KilledWorker ...
    suspects: list[Point] = []  # ... one at a time, once nothing else runs
    bar = tqdm(total=len(todo), unit="point", disable=not progress, desc="sweep")
    savers = ThreadPoolExecutor(SAVERS, thread_name_prefix="formflight-save")
    pending: list[Any] = []
    timeouts: dict[Any, dict[str, Any]] = {}
    by_key = {str(f.key): f for f in futures}
    watchdog = Watchdog(client, point_timeout)
    given_up: set[Any] = set()
    try:
        done = as_completed(futures)
        while not done.is_empty() or suspects:
            if done.is_empty():  # alone on the cluster: only a point that kills dies
                p = suspects.pop(0)
                redo = submit(p, "-again")
                futures[redo] = p
                by_key[str(redo.key)] = redo
                done.add(redo)
            batch = [f for f in done.next_batch(block=False) if f not in given_up]
            for key, worker, took in watchdog.overdue():
                fut = by_key.get(key)
                if fut is None or fut in given_up or fut.done():
                    continue
                given_up.add(fut)
                watchdog.give_up(fut, worker)
                reason = (
                    f"timed out: still running after {took:.0f} s on {worker} (--point-timeout "
                    f"{point_timeout:g} s); its worker was restarted"
                )
                batch.append(fut)
                timeouts[fut] = failed_record("crashed", reason)
            if not batch:
                time.sleep(0.05)
                continue
            finished = [f for f in batch if f.status == "finished" and f not in timeouts]
            results = dict(zip(finished, client.gather(finished))) if finished else {}
            for fut in batch:
                p = futures[fut]
                if fut in timeouts:
                    record, run = timeouts.pop(fut), None
                elif fut in results:
                    record, run = results[fut]
                else:
                    exc = fut.exception() if fut.status == "error" else None
                    lost = exc is None or isinstance(exc, KilledWorker)
                    if lost and p.digest not in again:
                        # a worker's death counts against every point it held, queued ones
                        # too (and a restarted worker's points may come back cancelled): run
                        # once more alone, at the end, only the point that kills is convicted
                        again.add(p.digest)
                        suspects.append(p)
                        continue
                    if exc is None:
                        reason = "cancelled by Dask twice: the cluster lost the point"
                    elif isinstance(exc, KilledWorker):
                        reason = killed_reason(exc)
                    else:
                        reason = f"{type(exc).__name__}: {exc}"
                    record, run = failed_record("crashed", reason), None
                if store is not None:
                    pending.append(savers.submit(store.save, p, record, run))
                records[p.digest] = record
                bar.update(1)
            if len(pending) > 4 * SAVERS:
                _settle(pending)
    except BaseException:
        for fut in futures:
            fut.cancel()
        raise
    finally:
        try:
            _settle(pending)  # every record that arrived is on disk before this returns
        finally:
            savers.shutdown(wait=True)
            bar.close()


def _settle(pending: list[Any]) -> None:
    """Wait for the queued record writes; the first that failed raises."""
    try:
        for f in pending:
            f.result()
    finally:
        pending.clear()


def assemble(
    pts: Sequence[Point],
    records: Mapping[str, dict[str, Any]],
    varies: list[Vary],
    samples: int,
    attrs: dict[str, Any],
) -> xr.Dataset:
    """The campaign's dataset: one dimension per varied key (and ``sample``)."""
    dims = [v.key for v in varies] + (["sample"] if samples > 1 else [])
    shape = tuple(len(v.values) for v in varies) + ((samples,) if samples > 1 else ())
    data = {k: np.full(shape, np.nan) for k in FIGURES}
    status = np.zeros(shape, np.int8)
    reason = np.full(shape, "", dtype=object)
    for p in pts:
        r = records[p.digest]
        for k in FIGURES:
            data[k][p.index] = r[k]
        status[p.index] = STATUS_NAMES.index(r["status"])
        reason[p.index] = r["reason"]
    coords: dict[str, Any] = {}
    for v in varies:
        for m in v.members():
            coords[m.key] = (v.key, np.asarray(m.coordinate()))
    if samples > 1:
        coords["sample"] = ("sample", np.arange(samples))
    ds = xr.Dataset(
        {
            **{
                k: (dims, data[k], {"units": units, "description": desc})
                for k, (units, desc) in FIGURES.items()
            },
            "status": (
                dims,
                status,
                {
                    "flag_values": np.arange(len(STATUS_NAMES), dtype=np.int8),
                    "flag_meanings": " ".join(STATUS_NAMES),
                    "description": "0: ok, 1: failed (numerically, or a refused value; see "
                    "reason), 2: crashed (an error or a killed worker; see reason)",
                },
            ),
            "reason": (
                dims,
                reason.astype(str),
                {"description": "why a failed or crashed point failed"},
            ),
        },
        coords=coords,
        attrs=attrs,
    )
    return ds


def run_campaign(
    base: dict[str, Any],
    vary: Sequence[Vary],
    *,
    source: str | None = None,
    name: str = "scenario",
    samples: int = 1,
    seed: int = 0,
    out: str | os.PathLike[str] | None = None,
    client: Any = None,
    scheduler: str | None = None,
    workers: int = 2,
    keep_runs: bool = False,
    force: bool = False,
    progress: bool = True,
    command: str = "",
    dashboard: str | None = None,
    on_start: Any = None,
    retry_failed: bool = False,
    point_timeout: float | None = POINT_TIMEOUT,
) -> Outcome:
    """The whole campaign (module docstring); see :func:`sweep` for the arguments.

    ``dashboard``: ``[HOST:]PORT`` of the local cluster's Dask dashboard (none by default);
    ``on_start(client)`` is called once the cluster is up, before the points run;
    ``retry_failed``: run again the stored points that failed or crashed (else reused);
    ``point_timeout``: seconds a point may run on its worker (None: no limit)."""
    varies = list(vary)
    if dashboard is not None:
        if client is not None or scheduler is not None:
            raise ScenarioError(
                "--dashboard", "applies to the local cluster; an existing cluster has its own"
            )
        dashboard = dashboard_address(dashboard)
    keys = [k for v in varies for k in v.keys]
    if len(set(keys)) != len(keys):
        raise ScenarioError("--vary", "a key is varied twice; give each key once")
    if "sample" in keys:
        raise ScenarioError("--vary", "'sample' is the Monte Carlo dimension's name")
    if samples < 1:
        raise ScenarioError("--samples", f"{samples} must be >= 1")
    if workers < 1:
        raise ScenarioError("--workers", f"{workers} must be >= 1")
    if point_timeout is not None and not point_timeout > 0:
        raise ScenarioError("--point-timeout", f"{point_timeout} must be > 0 s")
    if keep_runs and out is None:
        raise ScenarioError("keep_runs", "needs an output folder (out)")
    if samples > 1 and not seeded_tables(base):
        raise ScenarioError(
            "--samples",
            "the scenario has no seeded random draw (a table with a 'seed', e.g. drones.dE = "
            "{distribution = ..., seed = ...}, or a [network]): every sample would be the same",
        )
    pts = points(base, varies, samples, seed, source)
    validate(spot_points(pts, varies), varies, source, name)
    attrs = {
        "base_scenario": json.dumps(base, sort_keys=True),
        "varied": json.dumps([v.key for v in varies]),
        "linked": json.dumps({v.key: [m.key for m in v.linked] for v in varies if v.linked}),
        "command": command,
        "seed": int(seed),
        "samples": int(samples),
        "formflight_version": __version__,
    }
    outdir = store = None
    records: dict[str, dict[str, Any]] = {}
    if out is not None:
        outdir = OutputDir(out, force=force)
        outdir.check([SWEEP_FILE, *FIGURE_FILES])  # before any work
        store = PointStore(Path(out), keep_runs, force)
        for p in pts:
            r = store.load(p)
            if r is not None and not (retry_failed and r["status"] != "ok"):
                records[p.digest] = r
    todo = [p for p in pts if p.digest not in records]
    reused = len(pts) - len(todo)
    log.debug("%d points: %d to compute, %d on disk", len(pts), len(todo), reused)
    if todo:
        own = None
        if client is None:
            client, own = _client(scheduler, workers, dashboard)
        log.debug("computing on the Dask scheduler at %s", client.scheduler.address)
        if on_start is not None:
            on_start(client)
        try:
            _run(todo, store, records, (source, name, keep_runs), client, progress, point_timeout)
        finally:
            if own is not None:
                client.close()
                own.close()
    ds = assemble(pts, records, varies, samples, attrs)
    written: list[Path] = []
    if outdir is not None:
        fig = plot_sweep(ds) if drawable(ds) else None
        names = [SWEEP_FILE, *(FIGURE_FILES if fig is not None else ())]
        with outdir.transaction(names) as tx:  # the dataset and the figure together
            with no_dask_locks():
                outdir.write_dataset(SWEEP_FILE, ds)
            if fig is not None:
                for name in FIGURE_FILES:
                    outdir.write_figure(name, fig)
        written = tx.committed
    outcome = Outcome(ds, pts, [records[p.digest] for p in pts], len(todo), reused, varies)
    outcome.written = written
    return outcome


def sweep(
    path_or_doc: str | os.PathLike[str] | Mapping[str, Any],
    vary: Mapping[str, Any],
    samples: int = 1,
    seed: int = 0,
    out: str | os.PathLike[str] | None = None,
    client: Any = None,
    workers: int = 2,
    keep_runs: bool = False,
    progress: bool = True,
    force: bool = False,
    scheduler: str | None = None,
    dashboard: str | None = None,
) -> xr.Dataset:
    """Run a parameter sweep / Monte Carlo campaign and return its dataset.

    ``path_or_doc``: a scenario file (TOML, YAML) or its document (a dict);
    ``vary``: dotted key -> a list of values (numbers, texts, lists, tables) or a VALUES
    text (``"0.5:4:8"``, ``"log:0.01:1:5"``); several keys make a grid; a tuple of keys
    with a tuple of value lists links them (one dimension, named by the first key).
    ``samples``: Monte Carlo draws per point, the seeded random tables re-seeded from
    ``seed``. ``out``: a folder for ``sweep.nc``, its figure ``sweep.png`` / ``sweep.pdf``
    (written together, as ``formflight sweep`` does; none when there is nothing to draw
    or every point failed) and the per-point records (a rerun resumes); ``client``: a
    ``dask.distributed.Client`` to run on (else ``scheduler``'s cluster, else a
    ``LocalCluster`` of ``workers`` processes); ``keep_runs``: also keep each run's dataset;
    ``dashboard``: ``[HOST:]PORT`` where the local cluster serves Dask's dashboard.
    """
    if isinstance(path_or_doc, Mapping):
        base, source, name = json.loads(json.dumps(dict(path_or_doc))), None, "scenario"
    else:
        base = read_document(Path(path_or_doc))
        source, name = str(path_or_doc), Path(path_or_doc).stem
    varies = [as_vary(k, v) for k, v in vary.items()]
    command = (
        f"formflight.sweep({source or '<document>'!r}, vary={dict(vary)!r}, "
        f"samples={samples}, seed={seed})"
    )
    return run_campaign(
        base,
        varies,
        source=source,
        name=name,
        samples=samples,
        seed=seed,
        out=out,
        client=client,
        scheduler=scheduler,
        workers=workers,
        keep_runs=keep_runs,
        force=force,
        progress=progress,
        command=command,
        dashboard=dashboard,
    ).dataset
