"""``formflight paper``, ``run``, ``check``, ``init`` and ``schema``: one process, one engine.

The engines, results and plots are imported inside the commands that need them, so that
``check``, ``init``, ``schema`` and ``--help`` start quickly.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from ..errors import OutputExistsError, ScenarioError, SimulationError
from .exits import doing, doing_meanwhile, exit_if_unsafe, friendly, stoppable
from .options import FORCE_HELP, filter_overrides, overrides, refuse_inapplicable, settings_options
from .waits import AFTER_S, Wait

if TYPE_CHECKING:
    from ..results.output import OutputDir
    from .beside import CheckBeside


def _run_and_save(
    scenarios: Sequence[Any],
    stems: Sequence[str],
    out: Path,
    force: bool,
    progress: bool,
    checking: CheckBeside | None = None,
) -> None:
    """Simulate each scenario, save ``{stem}.nc``, the figures and the summary, print it.

    ``checking``: the check of the one scenario, running beside the set-up; the run waits
    for it before its first tick (:mod:`formflight.cli.beside`). The folder is checked
    first (:class:`~formflight.results.output.OutputDir`: it must not hold files the run
    would replace, unless ``force``). Then, if a run did not
    converge or two drones of a run came closer than its safety radius, one warning line
    per such run and exit status :data:`~formflight.cli.exits.NOT_CONVERGED` or
    :data:`~formflight.cli.exits.SAFETY_VIOLATED` (the files are written)."""
    from ..results.dataset import result_bytes
    from ..results.output import OutputDir

    progress = progress and log.isEnabledFor(logging.INFO)  # -q: no bars either
    doing(f"opening {out}")
    outdir = OutputDir(out, force=force)
    figures = [f"{name}.{ext}" for name in ("errors", "paths") for ext in ("png", "pdf")]
    names = [f"{s}.nc" for s in stems] + figures + ["summary.txt"]
    # every file appears at the end, together, or none does; a folder holding earlier
    # results, a read-only or a full folder is refused here, before any work
    tx = outdir.transaction(names, need_bytes=sum(result_bytes(sc) for sc in scenarios))
    try:  # the commit (the files synced and moved into place) said when it takes seconds
        with Wait(count=progress, after=AFTER_S) as wait, tx:
            table, warnings, diverged = _simulate_into(outdir, scenarios, stems, progress, checking)
            wait("moving the files into place")
    except KeyboardInterrupt as exc:
        if tx.committed:  # the signal came after the commit
            exc.written = outdir.path  # type: ignore[attr-defined]
        exc.folder = outdir.path  # type: ignore[attr-defined]
        raise
    for path in tx.committed:
        click.echo(f"wrote {path}", err=True)
    click.echo(table)
    exit_if_unsafe(warnings, diverged)


def _simulate_into(
    outdir: OutputDir,
    scenarios: Sequence[Any],
    stems: Sequence[str],
    progress: bool,
    checking: CheckBeside | None = None,
) -> tuple[str, list[str], list[str]]:
    """Run the scenarios, stage their files in ``outdir``'s transaction; the summary table,
    the safety warnings and the convergence warnings. With several cores the runs and the
    figures share them (:mod:`formflight.cli.runs`). ``checking``: as for
    :func:`_run_and_save`."""
    from ..engines import prepare
    from ..engines.threads import thread_count
    from ..results.metrics import convergence_warning, format_table, summarize
    from ..results.separation import safety_warning
    from .runs import fly_and_draw

    if checking is not None:
        checking.poll()  # a refusal found while the folder opened: no kernels loaded
    doing("compiling the kernels")
    with Wait(count=progress) as wait:  # said and counted only when the cache is cold
        prepare(scenarios, wait)  # compiled (or loaded) first: the wall times are the runs'
    if checking is not None:
        checking.poll()
    ready = None if checking is None else checking.settle
    rows: list[Any] = []

    def summarise(results: Sequence[Any]) -> None:  # while a child draws the figures
        with doing_meanwhile("summarising the runs"):
            rows.extend(summarize(ds) for ds in results)

    results = fly_and_draw(
        outdir, scenarios, stems, progress, thread_count(), ready, meanwhile=summarise
    )
    table = format_table(rows)
    outdir.write_text("summary.txt", table + "\n")
    doing("moving the files into place")
    warnings = [safety_warning(ds, sc.safety.radius) for ds, sc in zip(results, scenarios)]
    diverged = [convergence_warning(ds) for ds in results]
    return table, [w for w in warnings if w], [w for w in diverged if w]


def _check_settings(scenarios: Sequence[Any], progress: bool) -> None:
    """``formflight check``'s pass over built-in ``scenarios`` given the command line's
    settings, before any work: a standing assumption that fails refuses the command (exit
    2), a sufficient one is a warning (as ``run``'s check, :mod:`.beside`)."""
    from ..scenario.spec import ScenarioSpec
    from .beside import CheckBeside

    for sc in scenarios:
        CheckBeside(ScenarioSpec.of(sc), sc.name, 1, progress, overridden=True).settle()


def _has_settings(kw: dict[str, Any], safety_radius: float | None) -> bool:
    """Whether the command line gave any setting (``kw``: the options of
    :func:`.options.settings_options`)."""
    return safety_radius is not None or any(v is not None for v in kw.values())


def _settings(scenario: Any, kw: dict[str, Any], safety_radius: float | None) -> Any:
    """``scenario`` with the command line's settings; an option its mode would ignore is
    refused (exit status 2)."""
    safety = filter_overrides(kw)
    given = overrides(**kw)
    # a filter needs the sampled mode: turn it off before, or on after, the mode changes
    if safety.get("filter") == "none":
        scenario = scenario.with_safety(radius=safety_radius, **safety).with_settings(**given)
    else:
        scenario = scenario.with_settings(**given).with_safety(radius=safety_radius, **safety)
    refuse_inapplicable(given, scenario.simulation.mode)
    return scenario


@click.command()
@click.option(
    "--gain-set",
    type=click.Choice(["1", "2", "3", "all"]),
    default="all",
    show_default=True,
    help="Which of the paper's gain sets to run.",
)
@settings_options
@stoppable
@friendly
def paper(
    gain_set: str,
    out: Path | None,
    force: bool,
    no_progress: bool,
    safety_radius: float | None,
    **kw: Any,
) -> None:
    """Reproduce the paper's Section 5: five drones flying a wedge along (0, t, sin 0.3t).

    Writes DIR/gain-set-{g}.nc (netCDF, readable by xarray, pandas, MATLAB's ncread),
    DIR/errors.{png,pdf} (the paper's Figure 5: tracking-error components against time, a
    column per gain set), DIR/paths.{png,pdf} (Figure 6: 3-D paths with the wedge drawn at
    several instants) and DIR/summary.txt, and prints the summary table. DIR defaults to
    results/paper; a folder holding earlier results is refused unless --force.
    """
    from ..scenario.model import paper_scenario
    from .runs import figures_primed

    with figures_primed("paper"):  # before any thread of the command's
        sets = [1, 2, 3] if gain_set == "all" else [int(gain_set)]
        scenarios = [_settings(paper_scenario(g), kw, safety_radius) for g in sets]
        if _has_settings(kw, safety_radius):
            _check_settings(scenarios, not no_progress)  # the paper's own all hold
        _run_and_save(
            scenarios,
            [f"gain-set-{g}" for g in sets],
            out or Path("results/paper"),
            force,
            not no_progress,
        )


log = logging.getLogger(__name__)
_FILE = click.Path(dir_okay=False, path_type=Path)


@click.command()
@click.argument("file", type=_FILE)
@settings_options
@stoppable
@friendly
def run(
    file: Path,
    out: Path | None,
    force: bool,
    no_progress: bool,
    safety_radius: float | None,
    **kw: Any,
) -> None:
    """Simulate the scenario FILE (.toml, .yaml or .yml; or a result .nc: its run again).

    Checks the file first: an invalid one (bad input, or a standing assumption of the paper
    violated; see `formflight check`) is refused with exit status 2; when only a sufficient
    condition fails a warning is printed and the run goes ahead. Writes DIR/{stem}.nc
    (netCDF), DIR/errors.{png,pdf} (tracking errors against time), DIR/paths.{png,pdf} (3-D
    paths) and DIR/summary.txt, and prints the summary table. DIR defaults to
    results/{stem} (a folder holding earlier results is refused unless --force); the
    --duration etc. options override the file's [simulation] table, and an option that
    the run's mode does not use (--rate in continuous mode, --rtol in sampled mode, ...)
    is refused.
    """
    from .runs import figures_primed

    with figures_primed("run"):  # before any thread of the command's
        _run_file(file, out, force, no_progress, safety_radius, kw)


def _run_file(
    file: Path,
    out: Path | None,
    force: bool,
    no_progress: bool,
    safety_radius: float | None,
    kw: dict[str, Any],
) -> None:
    """:func:`run`'s work."""
    from dataclasses import replace

    import numpy as np

    from ..engines.threads import thread_count
    from ..scenario import load_spec
    from .beside import CheckBeside

    doing(f"reading {file}")
    with Wait(count=not no_progress, after=AFTER_S) as wait:  # said when it takes seconds
        wait(f"reading {file}")
        spec = load_spec(file)
        scenario = spec.scenario()
    scenario = _settings(scenario, kw, safety_radius)
    # the check sees the command line's settings too (a filter or radius given there)
    flown = replace(
        spec, settings=scenario.simulation, safety=scenario.safety, actuation=scenario.actuation
    )
    checking = CheckBeside(
        flown, file, thread_count(), not no_progress, _has_settings(kw, safety_radius)
    )
    try:
        _run_and_save(
            [scenario],
            [file.stem],
            out or Path("results") / file.stem,
            force,
            not no_progress,
            checking,
        )
    except (np.linalg.LinAlgError, ArithmeticError) as exc:  # extreme but valid numbers
        raise SimulationError(f"numerical failure ({type(exc).__name__}: {exc})") from None


@click.command("check")
@click.argument("file", type=_FILE)
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
@click.option(
    "--no-margins", is_flag=True, help="Skip the robustness margins (faster for large swarms)."
)
@click.option(
    "--all-margins",
    is_flag=True,
    help="Compute the margins however much work they take (by default they are skipped, "
    "with a note, beyond about 400 distinct drones of the paper's size).",
)
@stoppable
@friendly
def check_cmd(file: Path, as_json: bool, no_margins: bool, all_margins: bool) -> None:
    """Report every condition of the paper for FILE, with the numbers, without simulating.

    Assumption 1 (a spanning tree rooted at the leader), the leader's modes (Re >= 0),
    rank(Gamma_i^o) = 3, Lemma 1's gain bounds, the closed loop at alpha_0 with the true
    plant for every drone, each drone's robustness margin, the numbers sent per message,
    and the closest formation offsets and initial positions (a warning when closer than
    the [safety] radius; the exit status is unchanged).
    Exit status: 0 when everything holds; 1 when the file is valid but a sufficient
    condition fails (a run is still possible); 2 when the file is invalid (including a
    violated standing assumption). With --json an invalid file prints
    {"status": 2, "error": {"source": ..., "field": ..., "message": ...}}.
    """
    import json

    from ..engines.threads import thread_count
    from ..scenario import load_spec
    from ..scenario.checks import SPACING, check
    from ..scenario.report import format_report

    if no_margins and all_margins:
        raise ScenarioError("--no-margins", "and --all-margins contradict each other; pick one")
    doing(f"checking {file}")
    try:
        with Wait(after=AFTER_S) as wait:  # said when it takes seconds
            wait(f"reading {file}")
            spec = load_spec(file)
    except ScenarioError as exc:
        if as_json:  # a reader of the JSON gets the error as JSON (and the same exit status)
            error = {"source": exc.source, "field": exc.field, "message": exc.message}
            click.echo(json.dumps({"status": 2, "error": error}, indent=1))
        raise
    margins = False if no_margins else (True if all_margins else None)
    with Wait(after=AFTER_S) as wait:
        wait(f"checking {file} (the paper's conditions for {spec.n_drones} drones)")
        report = check(spec, margins=margins, threads=thread_count())
    click.echo(report.to_json() if as_json else format_report(report))
    for c in report.conditions:
        if c.name == SPACING and c.ok is False:
            log.warning("%s: %s", file, c.detail)
    for err in spec.violations():
        click.echo(f"error: {err}", err=True)
    sys.exit(report.status)


@click.command()
@click.argument("file", type=_FILE, default=Path("scenario.toml"), required=False)
@click.option("--force", is_flag=True, help=FORCE_HELP)
@stoppable
@friendly
def init(file: Path, force: bool) -> None:
    """Write a commented starter scenario to FILE [default: scenario.toml].

    The starter is the paper's Section 5 scenario (gain set 1) with every option explained;
    a .yaml or .yml FILE gets the YAML version, '-' prints the TOML to standard output.
    """
    from ..scenario.read import file_format
    from ..scenario.starter import starter

    if str(file) == "-":
        click.echo(starter("toml"), nl=False)
        return
    fmt = file_format(file, "FILE")
    if file.exists() and not force:
        raise OutputExistsError(f"{file} exists; choose another FILE or pass --force")
    file.parent.mkdir(parents=True, exist_ok=True)
    file.write_text(starter(fmt, str(file)), encoding="utf-8")
    click.echo(f"wrote {file}; next: formflight check {file}", err=True)


@click.command()
def schema() -> None:
    """Print the JSON Schema of scenario files (docs/scenario.schema.json)."""
    from ..scenario.schema import json_schema_text

    click.echo(json_schema_text(), nl=False)
