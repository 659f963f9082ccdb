"""``formflight animate`` and ``formflight report``: a result file for people to look at.

Both rebuild what they show from the netCDF result alone (``formflight run``, ``paper``,
``swarm``, any mode or plant). matplotlib, plotly and the result readers are imported
inside the commands, so that ``formflight --help`` starts quickly.
"""

from __future__ import annotations

import stat
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import click

from ..errors import ScenarioError
from .exits import friendly, stoppable
from .options import FORCE_HELP

if TYPE_CHECKING:
    import xarray as xr

_RESULT = click.Path(dir_okay=False, path_type=Path)
_OUT = click.Path(dir_okay=False, path_type=Path)
_FIELD = "RESULT"
_FIX = "pass a .nc file written by formflight run, paper or swarm"


def open_result(path: Path) -> xr.Dataset:
    """The result dataset in ``path``; a missing file, or one that is not a formflight
    result, is a :class:`~formflight.errors.ScenarioError` naming RESULT (exit status 2)."""
    from ..results.dataset import VARIABLES
    from ..results.describe import scenario_dict
    from ..results.output import load_dataset
    from ..scenario.read import check_stored

    if not path.exists():
        raise ScenarioError(_FIELD, f"{path} does not exist; {_FIX}")
    if path.is_dir():
        raise ScenarioError(_FIELD, f"{path} is a folder; {_FIX} (e.g. {path}/NAME.nc)")
    if not stat.S_ISREG(path.stat().st_mode):  # a FIFO would block the reading for ever
        raise ScenarioError(_FIELD, f"{path} is not a regular file (a FIFO or device); {_FIX}")
    try:
        ds = load_dataset(path)
    except (OSError, ValueError, KeyError, AttributeError, RuntimeError, TypeError) as exc:
        reason = str(exc).split("(")[0].strip() or type(exc).__name__
        raise ScenarioError(_FIELD, f"{path} is not a netCDF file ({reason}); {_FIX}") from None
    try:
        check_stored(ds.attrs.get("scenario"), str(path))  # (its size and nesting)
        scenario_dict(ds)
    except ScenarioError as exc:
        raise ScenarioError(_FIELD, f"{path}: {exc.message}; {_FIX}") from None
    except ValueError as exc:
        raise ScenarioError(_FIELD, f"{path}: {exc}; {_FIX}") from None
    missing = [name for name in (*VARIABLES, "min_separation") if name not in ds]
    if missing:
        raise ScenarioError(
            _FIELD,
            f"{path} lacks the variables {', '.join(missing)} of a formflight result; {_FIX}",
        )
    return ds


def output_path(result: Path, out: Path | None, suffixes: tuple[str, ...]) -> Path:
    """``out``, or ``result`` with the first of ``suffixes``; an ``out`` with another
    suffix is a :class:`~formflight.errors.ScenarioError` naming --out."""
    target = out if out is not None else result.with_suffix(suffixes[0])
    if target.suffix.lower() not in suffixes:
        raise ScenarioError(
            "--out",
            f"unknown file type {target.suffix or '(none)'!r} of {target}; "
            f"end the name in {' or '.join(suffixes)}",
        )
    return target


def write_atomically(target: Path, force: bool, write: Callable[[Path], object]) -> Path:
    """Call ``write(staged)`` to make the file, then move it to ``target`` in one rename.

    Through :class:`~formflight.results.output.OutputDir`: an existing file formflight did
    not write (or that changed since) is refused before any work unless ``force``; on an
    error or ctrl-c nothing is left behind.
    """
    from ..results.output import OutputDir

    outdir = OutputDir(target.parent, force=force)
    with outdir.transaction([target.name]) as tx:
        write(tx.stage(target.name))
        tx.add(target.name)
    return target


@click.command(
    short_help="Animate the run in RESULT (a .nc file) as an MP4 or a GIF: the swarm in "
    "3-D, its graph and its tracking errors."
)
@click.argument("result", type=_RESULT)
@click.option(
    "--out",
    type=_OUT,
    default=None,
    help="The animation file: .mp4 (H.264) or .gif [default: RESULT with .mp4].",
)
@click.option(
    "--fps",
    type=click.IntRange(1, 100),
    default=None,
    help="Frames per second of the video [default: 20 for an MP4, 10 for a GIF].",
)
@click.option(
    "--speed",
    type=click.FloatRange(0.0, min_open=True),
    default=None,
    metavar="X",
    help="Simulated seconds per second of video [default: the run lasts about 20 s].",
)
@click.option("--force", is_flag=True, help=FORCE_HELP)
@click.option("--no-progress", is_flag=True, help="Hide the progress bar.")
@stoppable
@friendly
def animate(
    result: Path,
    out: Path | None,
    fps: int | None,
    speed: float | None,
    force: bool,
    no_progress: bool,
) -> None:
    """Animate the run in RESULT (a .nc file): the swarm in 3-D with fading trails, the
    leader, the communication graph (sender to receiver), and the tracking error |e_i| over
    time with a cursor.

    Writes an MP4 (needs nothing installed beyond formflight: ffmpeg comes with
    imageio-ffmpeg) or a GIF, beside RESULT unless --out says where.
    """
    from tqdm.auto import tqdm

    from ..results.animate import FORMATS, render

    ds = open_result(result)
    target = output_path(result, out, tuple(FORMATS))

    def write(path: Path) -> None:
        def bar(frames: Iterable[int]) -> Iterable[int]:
            return tqdm(frames, unit="frame", desc="rendering", leave=False, disable=no_progress)

        render(ds, path, fps=fps, speed=speed, progress=bar)

    click.echo(f"wrote {write_atomically(target, force, write)}", err=True)


@click.command(
    short_help="Write one self-contained HTML report of the run in RESULT (a .nc file), "
    "viewable offline."
)
@click.argument("result", type=_RESULT)
@click.option(
    "--out", type=_OUT, default=None, help="The report file (.html) [default: RESULT with .html]."
)
@click.option("--force", is_flag=True, help=FORCE_HELP)
@stoppable
@friendly
def report(result: Path, out: Path | None, force: bool) -> None:
    """Write one self-contained HTML report of the run in RESULT (a .nc file), viewable
    offline: the summary, 3-D paths with a time slider, the tracking errors, the observers'
    convergence, the separation, and link statistics and saturation when the run has them.
    """
    from ..results.output import write_bytes
    from ..results.report_page import report_html

    ds = open_result(result)
    target = output_path(result, out, (".html", ".htm"))
    page = report_html(ds).encode("utf-8")
    click.echo(f"wrote {write_atomically(target, force, lambda p: write_bytes(p, page))}", err=True)
