"""``formflight swarm``'s files: the flight's results staged and written together, the
node logs kept (``--keep-logs``, or by a recorder that lacks some launcher's logs), and
what a launcher without the plant prints."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np

from ..errors import OutputExistsError, SimulationError
from ..results.output import OutputDir
from ..scenario import Scenario
from .flight import plant_budget_warning, run_swarm
from .linkstats import links_csv
from .options import SwarmOptions
from .report import SwarmError, SwarmRun, ensure_finite, replay_dataset
from .summary import fault_line, swarm_report

log = logging.getLogger(__name__)

#: the folder of ``--out`` that ``--keep-logs`` keeps the node processes' logs in
LOGS_DIR = "logs"
#: The files ``formflight swarm`` writes into its output folder.
SWARM_FILES = [
    "swarm.nc",
    "errors.png",
    "errors.pdf",
    "paths.png",
    "paths.pdf",
    "links.csv",
    "summary.txt",
]


def write_swarm_outputs(
    sc: Scenario,
    key: bytes,
    key_source: str,
    opts: SwarmOptions,
    out: Path,
    force: bool,
    compare: bool,
    replay: bool,
) -> tuple[list[str], list[str]]:
    """The whole ``formflight swarm`` command after option parsing; the safety warnings
    (:func:`~formflight.results.separation.safety_warning`) and the convergence warning
    (:func:`~formflight.results.metrics.convergence_warning`) of the flight, if any. With
    ``keep_logs`` (or logs of another launcher missing) the node processes' logs are moved
    to ``out/logs`` after the files."""
    from ..results.dataset import result_bytes

    if opts.hosts is not None and not opts.hosts.recorder:
        return _fly_share(sc, key, key_source, opts), []
    logs_to = Path(out) / LOGS_DIR
    if opts.keep_logs and logs_to.exists() and not force:
        raise OutputExistsError(
            f"{logs_to} holds the logs of an earlier run: pass --force to replace them, "
            "or --out DIR to write elsewhere"
        )
    outdir = OutputDir(out, force=force)
    # every file appears at the end, together, or none does; a read-only or full folder is
    # refused here, before the flight
    tx = outdir.transaction(SWARM_FILES, need_bytes=result_bytes(sc))
    with tx:
        run = _fly(sc, key, key_source, opts)
        kept = run.run_dir
        run.run_dir = logs_to if kept is not None else None  # where they will be
        staged = stage_results(outdir, sc, run, compare, replay, opts.progress)
    return finish(tx.committed, staged, run, kept, logs_to)


def finish(
    committed: list[Path],
    staged: tuple[str, str | None, str | None, str | None],
    run: SwarmRun,
    kept: Path | None,
    logs_to: Path,
) -> tuple[list[str], list[str]]:
    """After the files: say them, move the kept logs into ``logs_to``, print the summary,
    raise for faults; the safety and convergence warnings."""
    import click

    from ..results.metrics import convergence_warning

    text, faults, diverged, warning = staged
    for path in committed:
        click.echo(f"wrote {path}", err=True)
    if kept is not None and kept.is_dir():
        if logs_to.exists():
            shutil.rmtree(logs_to)
        shutil.move(str(kept), logs_to)
        click.echo(f"kept the node processes' logs in {logs_to}", err=True)
    click.echo(text)
    if faults is not None:
        if warning:
            click.echo(warning, err=True)
        raise SwarmError(
            f"{faults}{'; ' + diverged if diverged else ''} (the results were written)"
        )
    unconverged = convergence_warning(run.dataset)
    return ([warning] if warning else []), ([unconverged] if unconverged else [])


def _fly(sc: Scenario, key: bytes, key_source: str, opts: SwarmOptions) -> SwarmRun:
    """The flight, said before it starts."""
    s = sc.simulation
    log.info(
        "flying %s: %d drone processes + leader + plant at %g Hz for %g s (swarm key %s)",
        sc.name, sc.n_drones, s.rate_hz, s.duration, key_source,
    )  # fmt: skip
    log.info("starting the %d processes; the flight begins once every node is up "
             "(a few seconds: 4 s for the paper's here)", sc.n_drones + 2)  # fmt: skip
    budget = plant_budget_warning(sc)
    if budget is not None:
        log.warning("%s", budget.removeprefix("warning: "))
    run = run_swarm(sc, key, key_source, opts)
    assert isinstance(run, SwarmRun)
    return run


def stage_results(
    outdir: OutputDir, sc: Scenario, run: SwarmRun, compare: bool, replay: bool, progress: bool
) -> tuple[str, str | None, str | None, str | None]:
    """Stage a run's files in ``outdir``'s transaction: (summary, faults, divergence,
    safety warning), the last three None when there were none."""
    from ..results.plotting import plot_errors, plot_paths
    from ..results.separation import safety_warning

    faults = fault_line(run)
    diverged = None
    try:
        ensure_finite(run.dataset)
    except SimulationError as exc:
        # after a fault the outputs are what shows what went wrong: write them if they can be
        if faults is None or not np.isfinite(run.dataset["p"].values).all():
            _print_events(run)
            raise SwarmError(f"{exc}: {faults}") if faults else exc from None
        diverged = f"{exc} (max |p| {np.abs(run.dataset['p'].values).max():.3g} m)"
    outdir.write_dataset("swarm.nc", run.dataset)
    engine = replayed = None
    if compare:
        from ..engines.sampled import simulate_sampled

        if progress:
            log.info("running the sampled-data engine on the same scenario ...")
        engine = simulate_sampled(sc, progress=progress)
    if replay:
        if progress:
            log.info("replaying the run in lockstep with the recorded inputs ...")
        replayed = replay_dataset(sc, run)
    for stem, fig in (("errors", plot_errors([run.dataset])), ("paths", plot_paths([run.dataset]))):
        for ext in ("png", "pdf"):
            outdir.write_figure(f"{stem}.{ext}", fig)
    outdir.write_text("links.csv", links_csv(run.links))
    text = swarm_report(sc, run, engine, replayed)
    outdir.write_text("summary.txt", text + "\n")
    return text, faults, diverged, safety_warning(run.dataset, sc.safety.radius)


def _fly_share(sc: Scenario, key: bytes, key_source: str, opts: SwarmOptions) -> list[str]:
    """A launcher that does not run the plant: its nodes fly, their logs go to the
    recorder, their statistics are printed here."""
    import click

    plan = opts.hosts
    assert plan is not None
    click.echo(
        f"flying {plan.local} of {sc.name} via {', '.join(plan.routers)} (swarm key "
        f"{key_source}); the launcher that runs the plant writes the results",
        err=True,
    )
    text = run_swarm(sc, key, key_source, opts)
    assert isinstance(text, str)
    click.echo(f"this launcher's nodes ({plan.local}):\n{text}")
    return []


def _print_events(run: SwarmRun) -> None:
    """The launcher's events on stderr (when no summary can be written)."""
    import click

    for e in run.events:
        click.echo(f"  t = {e.t:7.3f} s  {'FAULT: ' if e.fault else ''}{e.what}", err=True)
