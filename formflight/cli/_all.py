"""The ``formflight`` command line."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Sequence
from functools import wraps
from pathlib import Path
from typing import Any, TypeVar

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import click

from ..errors import FormflightError, OutputExistsError, ScenarioError, SimulationError

F = TypeVar("F", bound=Callable[..., Any])


def _friendly(func: F) -> F:
    """Turn formflight errors into one clear line and an exit status, never a traceback."""

    @wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except (ScenarioError, OutputExistsError) as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)
        except SimulationError as exc:
            click.echo(f"simulation failed: {exc}; nothing was written for this run", err=True)
            sys.exit(1)
        except FormflightError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(1)

    return wrapper  # type: ignore[return-value]


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="formflight")
def main() -> None:
    """formflight: fully distributed robust formation flying of drone swarms.

    Implements Gao, Li & Cai, "Fully Distributed Robust Formation Flying Control of Drones
    Swarm Based on Minimal Virtual Leader Information" (Drones 2022): an output-based
    adaptive distributed observer, an asymptotic internal model and a Riccati-based local
    tracking controller per drone.
    """


def _settings_options(func: F) -> F:
    options = [
        click.option(
            "--duration",
            type=float,
            default=None,
            help="Simulated horizon in s [default: the scenario's; 100 s for the paper].",
        ),
        click.option(
            "--rtol",
            type=float,
            default=None,
            help="Relative tolerance of the integrator [default: 1e-8].",
        ),
        click.option(
            "--atol",
            type=float,
            default=None,
            help="Absolute tolerance of the integrator [default: 1e-10].",
        ),
        click.option(
            "--sample-interval",
            type=float,
            default=None,
            help="Interval between saved samples in seconds [default: 0.05].",
        ),
        click.option(
            "--method",
            type=click.Choice(["DOP853", "RK45", "Radau", "BDF", "LSODA"]),
            default=None,
            help="scipy solve_ivp integrator [default: DOP853].",
        ),
        click.option(
            "--riccati",
            type=click.Choice(["fast", "reference"]),
            default=None,
            help="Riccati path: batched and structure-exploiting ('fast', default) or "
            "scipy per drone on the full equation ('reference').",
        ),
        click.option(
            "--mode",
            type=click.Choice(["continuous", "sampled"]),
            default=None,
            help="Continuous-time closed loop (default) or the sampled-data (digital) "
            "controller with zero-order hold.",
        ),
        click.option(
            "--rate",
            "rate_hz",
            type=float,
            default=None,
            help="Controller rate in Hz of the sampled mode [default: 100].",
        ),
        click.option(
            "--gain-tolerance",
            type=float,
            default=None,
            help="Sampled mode: recompute a drone's gains when its alpha moved more than this "
            "(relative) [default: 1e-4; 0 = on every tick].",
        ),
        click.option(
            "--out",
            "out",
            type=click.Path(file_okay=False, path_type=Path),
            default=None,
            help="Output folder.",
        ),
        click.option("--force", is_flag=True, help="Overwrite existing files in the folder."),
        click.option("--no-progress", is_flag=True, help="Hide the progress bar."),
    ]
    for opt in reversed(options):
        func = opt(func)
    return func


def _overrides(**kw: Any) -> dict[str, Any]:
    keys = (
        "duration",
        "rtol",
        "atol",
        "sample_interval",
        "method",
        "riccati",
        "mode",
        "rate_hz",
        "gain_tolerance",
    )
    return {k: kw[k] for k in keys if kw.get(k) is not None}


def _run_and_save(
    scenarios: Sequence[Any], stems: Sequence[str], out: Path, force: bool, progress: bool
) -> None:
    """Simulate each scenario, save ``{stem}.nc`` and the two figures, print the table."""
    from ..engines import simulate
    from ..engines.sampled import simulate_sampled
    from ..results.metrics import format_table, summarize
    from ..results.output import OutputDir
    from ..results.plotting import plot_errors, plot_paths

    outdir = OutputDir(out, force=force)
    figures = [f"{name}.{ext}" for name in ("errors", "paths") for ext in ("png", "pdf")]
    outdir.check([f"{s}.nc" for s in stems] + figures + ["summary.txt"])
    if any(sc.simulation.riccati == "fast" for sc in scenarios):
        from ..engines import warm_up

        t0 = time.perf_counter()
        warm_up()  # so that the wall times below are the runs', not the compiler's
        if time.perf_counter() - t0 > 2.0:
            click.echo(
                f"compiled the fast path in {time.perf_counter() - t0:.0f} s "
                "(once: later runs load it from numba's cache)",
                err=True,
            )
    results = []
    for sc, stem in zip(scenarios, stems):
        if progress:
            click.echo(f"simulating {sc.name} ...", err=True)
        if sc.simulation.mode == "sampled":  # stream samples to disk as they come
            path = outdir.stream_target(f"{stem}.nc")
            ds = simulate_sampled(sc, progress=progress, stream_to=path)
            outdir.register(f"{stem}.nc")
        else:
            ds = simulate(sc, progress=progress)
            path = outdir.write_dataset(f"{stem}.nc", ds)
        click.echo(f"wrote {path}", err=True)
        results.append(ds)
    for stem, fig in (("errors", plot_errors(results)), ("paths", plot_paths(results))):
        for ext in ("png", "pdf"):
            click.echo(f"wrote {outdir.write_figure(f'{stem}.{ext}', fig)}", err=True)
    table = format_table([summarize(ds) for ds in results])
    outdir.write_text("summary.txt", table + "\n")
    click.echo(table)


@main.command()
@click.option(
    "--gain-set",
    type=click.Choice(["1", "2", "3", "all"]),
    default="all",
    show_default=True,
    help="Which of the paper's gain sets to run.",
)
@_settings_options
@_friendly
def paper(gain_set: str, out: Path | None, force: bool, no_progress: bool, **kw: Any) -> None:
    """Reproduce the paper's Section 5: five drones flying a wedge along (0, t, sin 0.3t).

    Writes DIR/gain-set-{g}.nc (netCDF, readable by xarray, pandas, MATLAB's ncread),
    DIR/errors.{png,pdf} (the paper's Figure 5: tracking-error components against time, a
    column per gain set), DIR/paths.{png,pdf} (Figure 6: 3-D paths with the wedge drawn at
    several instants) and DIR/summary.txt, and prints the summary table. DIR defaults to
    results/paper.
    """
    from ..scenario.model import paper_scenario

    sets = [1, 2, 3] if gain_set == "all" else [int(gain_set)]
    scenarios = [paper_scenario(g).with_settings(**_overrides(**kw)) for g in sets]
    _run_and_save(
        scenarios,
        [f"gain-set-{g}" for g in sets],
        out or Path("results/paper"),
        force,
        not no_progress,
    )


# -- scenario files ---------------------------------------------------------------------------

_FILE = click.Path(dir_okay=False, path_type=Path)


@main.command()
@click.argument("file", type=_FILE)
@_settings_options
@_friendly
def run(file: Path, out: Path | None, force: bool, no_progress: bool, **kw: Any) -> None:
    """Simulate the scenario FILE (.toml, .yaml or .yml).

    Checks the file first: an invalid one (bad input, or a standing assumption of the paper
    violated; see `formflight check`) is refused with exit status 2; when only a sufficient
    condition fails a warning is printed and the run goes ahead. Writes DIR/{stem}.nc
    (netCDF), DIR/errors.{png,pdf} (tracking errors against time), DIR/paths.{png,pdf} (3-D
    paths) and DIR/summary.txt, and prints the summary table. DIR defaults to
    results/{stem}; the --duration etc. options override the file's [simulation] table.
    """
    from ..scenario.checks import check
    from ..scenario.files import load_spec

    spec = load_spec(file)
    scenario = spec.scenario()
    report = check(spec, margins=False)
    if report.status == 1:
        for c in report.failures("sufficient"):
            click.echo(f"warning: {file}: {c.name}: {c.detail}", err=True)
        click.echo(
            "warning: the paper's sufficient conditions do not all hold, so convergence is "
            "not guaranteed; running anyway (see `formflight check`)",
            err=True,
        )
    scenario = scenario.with_settings(**_overrides(**kw))
    import numpy as np

    try:
        _run_and_save(
            [scenario], [file.stem], out or Path("results") / file.stem, force, not no_progress
        )
    except (np.linalg.LinAlgError, ArithmeticError) as exc:  # extreme but valid numbers
        raise SimulationError(f"numerical failure ({type(exc).__name__}: {exc})") from None


@main.command("check")
@click.argument("file", type=_FILE)
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
@click.option(
    "--no-margins", is_flag=True, help="Skip the robustness margins (faster for large swarms)."
)
@_friendly
def check_cmd(file: Path, as_json: bool, no_margins: bool) -> None:
    """Report every condition of the paper for FILE, with the numbers, without simulating.

    Assumption 1 (a spanning tree rooted at the leader), the leader's modes (Re >= 0),
    rank(Gamma_i^o) = 3, Lemma 1's gain bounds, the closed loop at alpha_0 with the true
    plant for every drone, each drone's robustness margin, and the numbers sent per message.
    Exit status: 0 when everything holds; 1 when the file is valid but a sufficient
    condition fails (a run is still possible); 2 when the file is invalid (including a
    violated standing assumption).
    """
    from ..scenario.checks import check, format_report
    from ..scenario.files import load_spec

    spec = load_spec(file)
    report = check(spec, margins=not no_margins)
    click.echo(report.to_json() if as_json else format_report(report))
    for err in spec.violations():
        click.echo(f"error: {err}", err=True)
    sys.exit(report.status)


@main.command()
@click.argument("file", type=_FILE, default=Path("scenario.toml"), required=False)
@click.option("--force", is_flag=True, help="Overwrite FILE if it exists.")
@_friendly
def init(file: Path, force: bool) -> None:
    """Write a commented starter scenario to FILE [default: scenario.toml].

    The starter is the paper's Section 5 scenario (gain set 1) with every option explained;
    a .yaml or .yml FILE gets the YAML version, '-' prints the TOML to standard output.
    """
    from ..scenario.files import FORMATS
    from ..scenario.starter import starter

    if str(file) == "-":
        click.echo(starter("toml"), nl=False)
        return
    fmt = FORMATS.get(file.suffix.lower())
    if fmt is None:
        raise ScenarioError("FILE", f"unknown file type {file.suffix!r}; use .toml, .yaml or .yml")
    if file.exists() and not force:
        raise OutputExistsError(f"{file} exists; choose another FILE or pass --force")
    file.parent.mkdir(parents=True, exist_ok=True)
    file.write_text(starter(fmt), encoding="utf-8")
    click.echo(f"wrote {file}; next: formflight check {file}", err=True)


@main.command()
def schema() -> None:
    """Print the JSON Schema of scenario files (docs/scenario.schema.json)."""
    from ..scenario.files import json_schema_text

    click.echo(json_schema_text(), nl=False)


# -- the distributed swarm ---------------------------------------------------------------


@main.command()
@click.argument("file", metavar="FILE")
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Output folder [default: results/swarm].",
)
@click.option(
    "--duration", type=float, default=None, help="Flight time in s [default: the scenario's]."
)
@click.option(
    "--rate", type=float, default=None, help="Controller rate in Hz [default: the scenario's, 100]."
)
@click.option(
    "--key-env",
    default=None,
    metavar="VAR",
    help="Read the swarm key (hex, >= 16 bytes) from $VAR [default: the scenario file's "
    "[swarm] key_env/key, else $FORMFLIGHT_SWARM_KEY, else a fresh random key].",
)
@click.option(
    "--kill",
    "kills",
    multiple=True,
    metavar="DRONE@T",
    help="Fault injection: SIGKILL drone DRONE's process T s into the flight (repeatable).",
)
@click.option(
    "--restart-after",
    type=float,
    default=None,
    metavar="S",
    help="Restart each killed drone process S s after its kill (it rejoins the swarm).",
)
@click.option(
    "--stale-after",
    type=float,
    default=0.2,
    show_default=True,
    help="Seconds of silence after which a neighbour is flagged stale (its last value is held).",
)
@click.option(
    "--hold",
    type=float,
    default=0.2,
    show_default=True,
    help="Seconds the plant holds a silent drone's last control before commanding zero.",
)
@click.option(
    "--compare/--no-compare",
    default=True,
    show_default=True,
    help="Also run the sampled-data engine on the same scenario and report the difference.",
)
@click.option(
    "--replay",
    is_flag=True,
    help="Also replay the run in one process with the inputs every node used (shows that "
    "the difference from the engine is the message timing and nothing else).",
)
@click.option("--keep-logs", is_flag=True, help="Keep the raw per-process logs (path printed).")
@click.option("--force", is_flag=True, help="Overwrite existing files in the folder.")
@click.option("--no-progress", is_flag=True, help="Hide the progress bar.")
@_friendly
def swarm(
    file: str,
    out: Path | None,
    duration: float | None,
    rate: float | None,
    key_env: str | None,
    kills: tuple[str, ...],
    restart_after: float | None,
    stale_after: float,
    hold: float,
    compare: bool,
    replay: bool,
    keep_logs: bool,
    force: bool,
    no_progress: bool,
) -> None:
    """Fly FILE truly distributed: the leader, a plant and one OS process per drone.

    FILE is a scenario file or the built-in preset 'paper' / 'paper:N' (gain set N).
    Every node runs at the controller rate against the wall clock and talks over Eclipse
    Zenoh on loopback (peer mode, explicit 127.0.0.1 endpoints; each drone subscribes only
    to its in-neighbours); every message carries an HMAC-SHA256 tag under the swarm key.
    The plant process integrates the drones' true dynamics. Writes DIR/swarm.nc (the same
    dataset as 'formflight run'), DIR/errors.{png,pdf}, DIR/paths.{png,pdf}, DIR/links.csv
    (per-link message statistics) and DIR/summary.txt, and prints the summary.
    """
    from ..runtime import launcher as ln

    sc, path = ln.resolve_scenario(file)
    sc = ln.swarm_settings(sc, duration, rate)
    key, key_source = ln.resolve_key(key_env, path)
    opts = ln.SwarmOptions(
        stale_after=stale_after,
        hold=hold,
        kills=[ln.parse_kill(k, sc.n_drones) for k in kills],
        restart_after=restart_after,
        progress=not no_progress,
        keep_logs=keep_logs,
    )
    if restart_after is not None and not (restart_after >= 0):
        raise ScenarioError("--restart-after", "must be >= 0 s")
    for name, value in (("--stale-after", stale_after), ("--hold", hold)):
        if not value > 0:
            raise ScenarioError(name, "must be > 0 s")
    ln.write_swarm_outputs(
        sc, key, key_source, opts, out or Path("results/swarm"), force, compare, replay
    )


if __name__ == "__main__":  # pragma: no cover
    main()
