"""The ``formflight`` command group and its commands (``paper``, ``run``, ``check``, ...)."""

from __future__ import annotations

import click

from .identify import identify_cmd
from .logs import command_logging, level_for
from .router import router_cmd
from .simulate import check_cmd, init, paper, run, schema
from .swarm import swarm
from .sweep import sweep_cmd
from .view import animate, report


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="formflight")
@click.option("-v", "--verbose", count=True, help="Also print diagnostics (debug lines).")
@click.option("-q", "--quiet", is_flag=True, help="Print warnings and errors only, no notices.")
@click.pass_context
def main(ctx: click.Context, verbose: int, quiet: bool) -> None:
    """formflight: fully distributed robust formation flying of drone swarms.

    Implements Gao, Li & Cai, "Fully Distributed Robust Formation Flying Control of Drones
    Swarm Based on Minimal Virtual Leader Information" (Drones 2022): an output-based
    adaptive distributed observer, an asymptotic internal model and a Riccati-based local
    tracking controller per drone.
    """
    # every command runs with one BLAS thread: cli.exits.friendly sets it around the
    # command's work, so that --help loads no BLAS library
    ctx.with_resource(command_logging(level_for(verbose, quiet)))  # formflight.cli.logs


for _command in (
    paper,
    run,
    check_cmd,
    init,
    schema,
    swarm,
    identify_cmd,
    sweep_cmd,
    animate,
    report,
    router_cmd,
):
    main.add_command(_command)
