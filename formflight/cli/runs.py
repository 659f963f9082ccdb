"""The runs of ``formflight paper`` and ``run`` and their figures, side by side on several
cores.

With more than one core (:func:`formflight.engines.threads.thread_count`: the CPUs, or
``FORMFLIGHT_THREADS``) and continuous runs only, the work is shared with forked copies
of the process (:class:`formflight.cli.forked.Forked`), which start with the kernels
already loaded:

- the runs: every run but the last is flown by a child (its dataset and its file's bytes
  sent back), the last by the command itself, which then imports matplotlib while the
  children finish (``formflight paper``: gain sets 1 and 2 beside gain set 3, the one with
  the most right-hand-side evaluations);
- the figures: a child renders the errors figure (PNG and PDF) while the command
  serialises its own run's file and renders the paths figure.

Each child computes what the command would, so every file is the serial path's, bit for
bit (``tests/test_forked.py``); a child that fails is replaced by the command doing its
part itself. Sampled runs stream their samples to a file as they fly: they are flown one
at a time, then their figures are drawn side by side as above (errors by a child, paths by
the command), from their variables loaded into memory first.
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from functools import partial
from typing import TYPE_CHECKING, Any, TypeVar

from .exits import doing
from .forked import Forked, can_fork
from .waits import Wait

if TYPE_CHECKING:
    import xarray as xr

    from ..results.output import OutputDir

log = logging.getLogger(__name__)
T = TypeVar("T")

#: the figures a run writes, by stem: (errors, paths), each as PNG and PDF
FIGURE_FORMATS = ("png", "pdf")
#: the modules of matplotlib the figures need, imported while the children fly
FIGURE_MODULES = (
    "matplotlib.figure",
    "matplotlib.backends.backend_agg",
    "matplotlib.backends.backend_pdf",
    "mpl_toolkits.mplot3d",
)


def side_by_side(scenarios: Sequence[Any], cores: int) -> bool:
    """Whether the runs of ``scenarios`` and their figures share ``cores`` cores."""
    return cores > 1 and can_fork() and all(sc.simulation.mode != "sampled" for sc in scenarios)


def fly_and_draw(
    outdir: OutputDir, scenarios: Sequence[Any], stems: Sequence[str], progress: bool, cores: int
) -> list[xr.Dataset]:
    """Each scenario's result dataset; its file ``{stem}.nc`` and the figures
    errors.{png,pdf} and paths.{png,pdf} staged in ``outdir``'s transaction, in that order
    (the order of the "wrote" lines)."""
    side = side_by_side(scenarios, cores)
    if not side:
        results = [_fly_one(outdir, sc, stem, progress) for sc, stem in zip(scenarios, stems)]
        with _drawing(progress):
            _stage(outdir, _draw(results, cores))
        return results
    last = len(scenarios) - 1
    groups = _groups(last, cores - 1)
    with ExitStack() as children:
        forked = []
        for lo, hi in groups:
            if progress:
                for sc in scenarios[lo:hi]:
                    log.info("simulating %s (in a process of its own) ...", sc.name)
            forked.append(children.enter_context(Forked(partial(_fly, scenarios[lo:hi], False))))
        doing(f"simulating {scenarios[last].name}")
        if progress:
            log.info("simulating %s ...", scenarios[last].name)
        own = simulate_one(scenarios[last], progress)
        for name in FIGURE_MODULES:  # while the children finish
            importlib.import_module(name)
        made: list[tuple[xr.Dataset, bytes]] = []
        for (lo, hi), child in zip(groups, forked):
            doing(f"simulating {', '.join(sc.name for sc in scenarios[lo:hi])}")
            made += child.result() or _fly(scenarios[lo:hi], False)
    results = [*(ds for ds, _ in made), own]
    from ..results.output import dataset_bytes

    with _drawing(progress):
        # the command's own file is serialised beside the child's figure: the runs' part
        # is then as long in the command as in the children
        figures, own_file = _errors_beside(results, partial(dataset_bytes, own))
    files = [*(data for _, data in made), own_file]
    _stage(outdir, [*((f"{stem}.nc", data) for stem, data in zip(stems, files)), *figures])
    return results


def _draw(results: Sequence[xr.Dataset], cores: int) -> list[tuple[str, bytes]]:
    """The errors and paths figures of ``results``, each as PNG and PDF: with more than
    one core, the errors figure by a forked child while the command draws the paths.

    A streamed (sampled) result is a file opened lazily: the child, a copy of this
    process, shares its descriptor, so every variable the figures read
    (:data:`FIGURE_VARIABLES`) is loaded here first and the child reads no file."""
    if cores < 2 or not can_fork():
        return [*_render(_plot("errors"), results), *_render(_plot("paths"), results)]
    for name in FIGURE_MODULES:  # imported once, here, for both processes
        importlib.import_module(name)
    figures, _ = _errors_beside([_in_memory(ds) for ds in results], lambda: None)
    return figures


def _errors_beside(
    results: Sequence[xr.Dataset], meanwhile: Callable[[], T]
) -> tuple[list[tuple[str, bytes]], T]:
    """The errors figure of ``results`` rendered by a forked child while the command calls
    ``meanwhile`` and renders the paths figure (the command renders the errors figure too
    if the child fails): the files, errors then paths, and ``meanwhile``'s value."""
    with Forked(partial(_render, _plot("errors"), results)) as errors:
        value = meanwhile()
        paths = _render(_plot("paths"), results)
        drawn = errors.result() or _render(_plot("errors"), results)
    return [*drawn, *paths], value


#: the result variables the errors and paths figures read (with the dataset's attributes)
FIGURE_VARIABLES = ("e", "p", "p0", "formation_offset", "min_separation", "closest_pair")


def _in_memory(ds: xr.Dataset) -> xr.Dataset:
    """The variables of ``ds`` the figures read, with its coordinates and attributes, all
    in memory (those a stream kept there are not read again)."""
    view = ds[[name for name in FIGURE_VARIABLES if name in ds.variables]]
    return view.load()


@contextmanager
def _drawing(progress: bool) -> Iterator[None]:
    """The figures' part: its mark, and its wait said (not with --no-progress)."""
    doing("drawing the figures")
    with Wait(count=progress) as wait:
        if progress:  # as "simulating ...": not with --no-progress
            wait("drawing the figures (errors and paths, PNG and PDF)")
        yield


def _stage(outdir: OutputDir, files: Sequence[tuple[str, bytes]]) -> None:
    for name, data in files:
        outdir.write_bytes(name, data)


def _plot(stem: str) -> Callable[[Sequence[xr.Dataset]], Any]:
    from ..results import plotting

    plot: Callable[[Sequence[xr.Dataset]], Any] = getattr(plotting, f"plot_{stem}")
    return plot


def simulate_one(sc: Any, progress: bool) -> xr.Dataset:
    """One continuous run (:func:`formflight.engines.simulate`)."""
    from ..engines import simulate

    return simulate(sc, progress=progress)


def _fly_one(outdir: OutputDir, sc: Any, stem: str, progress: bool) -> xr.Dataset:
    """The serial path: one run, its file staged (streamed there by a sampled run)."""
    from ..engines.sampled import simulate_sampled

    doing(f"simulating {sc.name}")
    if progress:
        log.info("simulating %s ...", sc.name)
    if sc.simulation.mode == "sampled":  # stream samples to disk as they come
        target = outdir.stream_target(f"{stem}.nc")
        ds = simulate_sampled(sc, progress=progress, stream_to=target)
        outdir.register(f"{stem}.nc")
        return ds
    ds = simulate_one(sc, progress)
    outdir.write_dataset(f"{stem}.nc", ds)
    return ds


def _fly(scenarios: Sequence[Any], progress: bool) -> list[tuple[xr.Dataset, bytes]]:
    """Continuous runs: each one's dataset and its file's bytes."""
    from ..results.output import dataset_bytes

    out = []
    for sc in scenarios:
        ds = simulate_one(sc, progress)
        out.append((ds, dataset_bytes(ds)))
    return out


def _groups(n: int, parts: int) -> list[tuple[int, int]]:
    """``range(n)`` cut into at most ``parts`` contiguous ranges of sizes differing by at
    most one."""
    parts = max(1, min(parts, n))
    edges = [round(k * n / parts) for k in range(parts + 1)]
    return [(lo, hi) for lo, hi in zip(edges, edges[1:]) if hi > lo]


def _render(
    plot: Callable[[Sequence[xr.Dataset]], Any], results: Sequence[xr.Dataset]
) -> list[tuple[str, bytes]]:
    """The figure ``plot`` draws of ``results`` in each of :data:`FIGURE_FORMATS`, named
    after it (``plot_errors``: ``errors.png``, ``errors.pdf``)."""
    from ..results.output import figure_bytes

    fig = plot(results)
    stem = plot.__name__.removeprefix("plot_")
    return [(f"{stem}.{ext}", figure_bytes(fig, ext)) for ext in FIGURE_FORMATS]
