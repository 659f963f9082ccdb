"""``formflight sweep``: a parameter sweep / Monte Carlo campaign on Dask
(:mod:`formflight.campaign`)."""

from __future__ import annotations

import logging
import math
import shlex
import sys
from pathlib import Path
from typing import Any

import click

from .. import tables
from ..errors import ScenarioError
from .exits import friendly, stoppable
from .options import FORCE_HELP

log = logging.getLogger(__name__)

_FILE = click.Path(dir_okay=False, path_type=Path)


#: header and format of each figure's column, in the figure's order (campaign.PLOTTED)
_COLUMNS: dict[str, tuple[str, str]] = {
    "peak_error": ("peak |e| m", ">10.4g"),
    "tail_error": ("tail |e| m", ">10.3g"),
    "settling_time": ("settle s", ">8.2f"),
    "min_separation": ("min sep m", ">9.4g"),
    "saturation": ("sat", ">6.1%"),
    "messages_per_s": ("msg/s", ">8.4g"),
    "delivered_per_s": ("recv/s", ">8.4g"),
    "filter_active": ("filter s", ">8.3g"),
    "filter_infeasible": ("infeas", ">7.0f"),
    "margin": ("margin", ">8.3g"),
}


def _cell(x: Any) -> Any:
    return None if isinstance(x, float) and math.isnan(x) else x


def point_table(outcome: Any) -> str:
    """One row per point: its values, status and the figures the campaign plots."""
    from ..campaign.figures import PLOTTED  # (the campaign is loaded by now)
    from ..campaign.vary import text_of

    columns: list[tuple[str, str]] = [(k, ">14") for v in outcome.varies for k in v.keys]
    if any(p.sample >= 0 for p in outcome.points):
        columns.append(("sample", ">6"))
    columns += [("status", "<7"), *(_COLUMNS[k] for k in PLOTTED)]
    rows = []
    for p, r in zip(outcome.points, outcome.records):
        row: list[Any] = [
            text_of(m.values[i]) for v, i in zip(outcome.varies, p.index) for m in v.members()
        ]
        if p.sample >= 0:
            row.append(p.sample)
        row += [r["status"], *(_cell(r[k]) for k in PLOTTED)]
        rows.append(row)
    failed = [
        f"{r['status']}: {p.label(outcome.varies) or 'the base scenario'}: {r['reason']}"
        for p, r in zip(outcome.points, outcome.records)
        if r["status"] != "ok"
    ]
    return "\n".join([tables.format_table(columns, rows), *failed])


def _announce_dashboard(client: Any) -> None:
    log.info("Dask dashboard: %s", client.dashboard_link)


@click.command("sweep")
@click.argument("file", type=_FILE)
@click.option(
    "--vary",
    "vary",
    multiple=True,
    required=True,
    metavar="KEY=VALUES",
    help="A dotted scenario key (gains.kappa, drones.dE, network.loss, graph.generator.p, "
    "formation.offsets[2][0]) and its values: a list 0.5,1,2, a range a:b:n (n values), "
    "log:a:b:n or a JSON array [[1,2],[3,4]]. Several --vary make a grid; 'KEY=VALUES & "
    "KEY2=VALUES2' in one --vary links KEY2 to KEY (one dimension, value by value).",
)
@click.option(
    "--samples",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Monte Carlo draws per grid point: every seeded random table (a 'seed' key, "
    "[network]) is re-seeded per sample from --seed.",
)
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Seed of the samples' seeds.",
)
@click.option(
    "--scheduler",
    metavar="ADDRESS",
    default=None,
    help="Run on an existing Dask cluster (tcp://HOST:PORT) instead of a local one.",
)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=2,
    show_default=True,
    help="Worker processes of the local Dask cluster (one thread each).",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Output folder [default: results/{stem}-sweep].",
)
@click.option(
    "--dashboard",
    metavar="[HOST:]PORT",
    default=None,
    help="Serve the local Dask cluster's dashboard there (a bare port is on 127.0.0.1; "
    "needs bokeh: pip install 'formflight[dashboard]'). Off by default.",
)
@click.option("--keep-runs", is_flag=True, help="Also keep each run's dataset (points/<hash>.nc).")
@click.option(
    "--force",
    is_flag=True,
    help=FORCE_HELP[:-1] + " (points computed there before are reused either way).",
)
@click.option(
    "--point-timeout",
    type=click.FloatRange(min=0),
    default=3600.0,
    show_default=True,
    metavar="SECONDS",
    help="Give up a point still running after this long: recorded as crashed, its worker "
    "restarted (0: no limit).",
)
@click.option(
    "--retry-failed",
    is_flag=True,
    help="Run again the points stored as failed or crashed (else their records are reused).",
)
@click.option("--no-progress", is_flag=True, help="Hide the progress bar.")
@stoppable
@friendly
def sweep_cmd(
    file: Path,
    vary: tuple[str, ...],
    samples: int,
    seed: int,
    scheduler: str | None,
    workers: int,
    out: Path | None,
    dashboard: str | None,
    keep_runs: bool,
    force: bool,
    point_timeout: float,
    retry_failed: bool,
    no_progress: bool,
) -> None:
    """Run the scenario FILE over a grid of values (and Monte Carlo samples) on Dask.

    Every value of every key is checked before any work starts; a point that fails
    numerically (or whose combination of values is refused) is recorded as failed with its
    reason, one that raises anything else, kills its worker or runs past --point-timeout
    as crashed (exit status 1
    once every file is written; --retry-failed runs such points again). Each point's
    record is written to DIR/points/<hash>.json as it completes (the hash of its resolved
    scenario and of the files it names), so that rerunning the same command resumes;
    DIR/sweep.nc holds one dimension per varied key (and 'sample'), the figures
    (peak_error, tail_error, final_error, settling_time, min_separation, saturation,
    messages_per_s, delivered_per_s; check's margin and check_status), status and reason;
    DIR/sweep.{png,pdf} its figure (lines or heat maps against the keys, Monte Carlo
    medians, bands and success probabilities with 95 % Wilson intervals), written
    together with sweep.nc.
    Prints a table of the points.
    """
    from ..campaign import POINTS, parse_vary, run_campaign
    from ..scenario.read import read_document

    if scheduler is not None and workers != 2:
        raise ScenarioError(
            "--workers", "sizes the local cluster; with --scheduler the cluster has its own"
        )
    varies = [parse_vary(v) for v in vary]
    base = read_document(file)
    out = out or Path("results") / f"{file.stem}-sweep"
    words = ["formflight", "sweep", str(file)]
    for v in vary:
        words += ["--vary", v]
    words += ["--samples", str(samples), "--seed", str(seed)]
    words += ["--scheduler", scheduler] if scheduler else ["--workers", str(workers)]
    words += ["--dashboard", dashboard] if dashboard else []
    words += ["--out", str(out)] + ["--keep-runs"] * keep_runs + ["--force"] * force
    words += ["--retry-failed"] * retry_failed + ["--point-timeout", f"{point_timeout:g}"]
    command = shlex.join(words)
    try:
        outcome = run_campaign(
            base,
            varies,
            source=str(file),
            name=file.stem,
            samples=samples,
            seed=seed,
            out=out,
            scheduler=scheduler,
            workers=workers,
            keep_runs=keep_runs,
            force=force,
            progress=not no_progress,
            command=command,
            dashboard=dashboard,
            on_start=_announce_dashboard if dashboard else None,
            retry_failed=retry_failed,
            point_timeout=point_timeout or None,
        )
    except KeyboardInterrupt as exc:  # the completed points are on disk
        points = out / POINTS
        done = len(list(points.glob("*.json"))) if points.is_dir() else 0
        if done:
            exc.kept = (  # type: ignore[attr-defined]
                f"{done} completed point{'s' * (done != 1)} in {points} (the same command "
                "resumes from them)"
            )
        else:
            exc.folder = out  # type: ignore[attr-defined]
        raise
    log.info(
        "%d points: %d computed, %d reused from %s",
        len(outcome.points),
        outcome.computed,
        outcome.reused,
        out / POINTS,
    )
    for path in outcome.written:
        click.echo(f"wrote {path}", err=True)
    click.echo(point_table(outcome))
    crashed = sum(r["status"] == "crashed" for r in outcome.records)
    if crashed:
        click.echo(
            f"error: {crashed} of {len(outcome.points)} points crashed (see their reasons "
            "above); the same command with --retry-failed runs them again",
            err=True,
        )
        sys.exit(1)
