"""The ``formflight`` command group and its commands (``paper``, ``run``, ``check``, ...).

The commands are imported when one is run (or its ``--help`` asked for), not to list
them: ``formflight --help`` reads each one's summary from :data:`COMMANDS` and imports
only click (numpy alone would double its time; ``tests/test_cli.py`` ties the summaries
to the commands' own first sentences).
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import Any

import click

from ..cores import thread_count
from .exits import flush_streams, starting
from .logs import command_logging, level_for

#: name -> (module of formflight.cli, the command in it, its summary): in the order of a
#: first use, then the rest. The summary is the first sentence of the command's help.
COMMANDS: dict[str, tuple[str, str, str]] = {
    "paper": (
        "simulate",
        "paper",
        "Reproduce the paper's Section 5: five drones flying a wedge along (0, t, sin 0.3t).",
    ),
    "init": (
        "simulate",
        "init",
        "Write a commented starter scenario to FILE [default: scenario.toml].",
    ),
    "check": (
        "simulate",
        "check_cmd",
        "Report every condition of the paper for FILE, with the numbers, without simulating.",
    ),
    "run": (
        "simulate",
        "run",
        "Simulate the scenario FILE (.toml, .yaml or .yml; or a result .nc: its run again).",
    ),
    "report": (
        "view",
        "report",
        "Write one self-contained HTML report of the run in RESULT (a .nc file), viewable "
        "offline.",
    ),
    "animate": (
        "view",
        "animate",
        "Animate the run in RESULT (a .nc file) as an MP4 or a GIF: the swarm in 3-D, its "
        "graph and its tracking errors.",
    ),
    "sweep": (
        "sweep",
        "sweep_cmd",
        "Run the scenario FILE over a grid of values (and Monte Carlo samples) on Dask.",
    ),
    "swarm": (
        "swarm",
        "swarm",
        "Fly FILE truly distributed: the leader, a plant and one OS process per drone.",
    ),
    "swarm-merge": (
        "swarm",
        "swarm_merge",
        "Merge the node logs a launcher kept into the swarm results that lack them.",
    ),
    "router": (
        "router",
        "router_cmd",
        "Run a Zenoh router for 'formflight swarm --router' until Ctrl-C or SIGTERM.",
    ),
    "identify": (
        "identify",
        "identify_cmd",
        "Identify E_nom, Gamma_nom of the RotorPy VEHICLE from a short closed-loop flight.",
    ),
    "schema": (
        "simulate",
        "schema",
        "Print the JSON Schema of scenario files (docs/scenario.schema.json).",
    ),
    "serve": (
        "server",
        "serve_cmd",
        "Keep a warm formflight process that runs paper, run and check at once.",
    ),
}  # fmt: skip


#: The commands whose process ends as soon as they are done (standard output and error
#: flushed, then ``os._exit`` with the command's status): their files are written, synced
#: and moved into place by then, and the interpreter's own clean-up of numba, LLVM,
#: matplotlib, HDF5 and the rest took 0.7 s of the whole command on an idle machine (2 s
#: at load 9; ``benchmarks/phases.py``'s ``exit``). Commands that own other processes or
#: connections (``swarm``, ``sweep``, ``router``) end as Python does.
QUICK_EXIT = frozenset({"paper", "run", "check"})
#: The commands that never hold a dask array. In their own process (the command line, not
#: a command called from Python) dask is made unimportable before they start: xarray
#: imports dask.array (0.45 s of CPU on the 2-core development machine) the first time it
#: wraps a numpy array, only to check that the array is not a dask one. Only before xarray
#: is imported (it remembers whether dask is installed); ``sweep`` runs on Dask and keeps it.
WITHOUT_DASK = frozenset({"paper", "run", "check"})


#: commands whose figures' child may be forked before the command is imported
#: (:func:`formflight.cli.runs.prime_figures`)
FIGURES_PRIMED = frozenset({"paper", "run"})


def _unloaded(*modules: str) -> bool:
    """Whether none of ``modules`` is imported yet (xarray caches what it found of dask)."""
    return not any(name in sys.modules for name in modules)


def _status(code: object) -> int:
    """The exit status ``sys.exit(code)`` gives, its message said as Python would."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


class _Commands(click.Group):
    """The command group of :data:`COMMANDS`: each command imported on first use, and
    ``--help`` listing the whole summaries, wrapped (not cut at "...")."""

    #: the command this process runs (None before its name is read)
    ran: str | None = None
    #: whether the command line owns this process (``main()`` read ``sys.argv``)
    own_process = False

    def main(self, args: Any = None, *more: Any, **kwargs: Any) -> Any:
        """The command line (``args`` None: ``sys.argv``); a command of :data:`QUICK_EXIT`
        then ends the process at once. Called with ``args`` (a test's runner, a script),
        it returns or raises as any click command does."""
        self.own_process = args is None
        if args is not None:
            return super().main(args, *more, **kwargs)
        from .client import delegate

        served = delegate(sys.argv[1:])  # a warm server runs it, when there is one
        if served is not None:
            flush_streams()
            os._exit(served)
        try:
            return super().main(args, *more, **kwargs)
        except SystemExit as exc:
            if self.ran not in QUICK_EXIT:
                raise
            status = _status(exc.code)
        flush_streams()
        os._exit(status)

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context | None, cmd_name: str) -> click.Command | None:
        if cmd_name not in COMMANDS:
            return None
        self.ran = cmd_name
        if self.own_process and cmd_name in WITHOUT_DASK and _unloaded("dask", "xarray"):
            sys.modules["dask"] = None  # type: ignore[assignment]  # import dask: ImportError
        try:  # the environment's thread count, read by most commands: refused here, once
            thread_count()
        except ValueError as exc:
            raise click.UsageError(str(exc)) from None
        if self.own_process and cmd_name in FIGURES_PRIMED:
            from .runs import prime_figures

            prime_figures(cmd_name)
        module, name, _ = COMMANDS[cmd_name]
        loaded = starting(cmd_name, lambda: importlib.import_module(f"{__package__}.{module}"))
        command = getattr(loaded, name)
        assert isinstance(command, click.Command)
        return command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        with formatter.section("Commands"):
            formatter.write_dl([(name, summary) for name, (_, _, summary) in COMMANDS.items()])


@click.group(cls=_Commands, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="formflight")
@click.option("-v", "--verbose", count=True, help="Also print diagnostics (debug lines).")
@click.option(
    "-q", "--quiet", is_flag=True, help="Print warnings and errors only: no notices, no progress."
)
@click.pass_context
def main(ctx: click.Context, verbose: int, quiet: bool) -> None:
    """formflight: fully distributed robust formation flying of drone swarms.

    Implements Gao, Li & Cai, "Fully Distributed Robust Formation Flying Control of Drones
    Swarm Based on Minimal Virtual Leader Information" (Drones 2022): an output-based
    adaptive distributed observer, an asymptotic internal model and a Riccati-based local
    tracking controller per drone.

    \b
    A first flight of your own:
      formflight init my.toml      a commented starter scenario
      formflight check my.toml     the paper's conditions, without flying
      formflight run my.toml       fly it: results/my/ (my.nc, figures, summary)
      formflight report results/my/my.nc    one HTML page to look at
      formflight animate results/my/my.nc   an MP4 (or --out my.gif)
    """
    # every command runs with one BLAS thread: cli.exits.friendly sets it around the
    # command's work, so that --help loads no BLAS library
    ctx.with_resource(command_logging(level_for(verbose, quiet)))  # formflight.cli.logs
