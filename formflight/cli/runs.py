"""The runs of ``formflight paper`` and ``run`` and their figures, side by side on several
cores.

With more than one core (:func:`formflight.engines.threads.thread_count`: the CPUs, or
``FORMFLIGHT_THREADS``) and continuous runs only, the work is shared with forked copies
of the process (:class:`formflight.cli.forked.Forked`), which start with the kernels
already loaded:

- the runs: every run but the last is flown by a child, at most one per core (its
  dataset and its file's bytes sent back), the last by the command itself
  (``formflight paper`` on 2 cores: gain sets 1 and 2 each in a child beside gain set 3,
  the one with the most right-hand-side evaluations: three processes on two cores end
  together, where one child flying sets 1 and 2 ended 0.4 s after the command); without
  a primed child (below) the command then imports matplotlib while the children finish;
- the figures: a child renders the errors figure (PNG and PDF) while the command
  serialises its own run's file and renders the paths figure.

Each child computes what the command would, so every file is the serial path's, bit for
bit (``tests/test_forked.py``); a child that fails is replaced by the command doing its
part itself. Sampled runs stream their samples to a file as they fly: they are flown one
at a time, then their figures are drawn side by side as above (errors by a child, paths by
the command), from their reductions (:func:`formflight.results.figure_data.figure_run`:
the drawn drones, the swarm's envelope and limits, at most a few MB at any size).

``formflight run`` and ``paper`` (from 2 cores, :data:`PRIME_FROM_CORES`) start the
drawing before anything else (:func:`figures_primed`): a child forked then imports
matplotlib (not xarray, not scipy) and draws both figures of a made-up run once (fonts,
mathtext and PDF writer set up) on the other core while the command imports, reads,
checks and flies. It is then sent the runs'
reductions, computed by the command from the runs in its memory, and draws as above (the
paths itself, the errors by a child of its own) while the command serialises its own
run's file or summarises the runs; the command imports no matplotlib. The figures are the
same bytes.
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from functools import partial
from typing import TYPE_CHECKING, Any, TypeVar

from ..cores import thread_count
from .exits import doing
from .forked import Forked, Primed, can_fork
from .waits import Wait

if TYPE_CHECKING:
    import xarray as xr

    from ..results.figure_data import Drawable, FigureRun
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
    outdir: OutputDir,
    scenarios: Sequence[Any],
    stems: Sequence[str],
    progress: bool,
    cores: int,
    ready: Callable[[], None] | None = None,
    meanwhile: Callable[[Sequence[xr.Dataset]], None] = lambda results: None,
) -> list[xr.Dataset]:
    """Each scenario's result dataset; its file ``{stem}.nc`` and the figures
    errors.{png,pdf} and paths.{png,pdf} staged in ``outdir``'s transaction, in that order
    (the order of the "wrote" lines). ``ready``: called before the first run's first tick
    (a sampled run's once its swarm is set up); what it raises ends the command.
    ``meanwhile``: called with the results while a child draws their figures (the
    summary), or after them."""
    side = side_by_side(scenarios, cores)
    if not side:
        results = []
        for sc, stem in zip(scenarios, stems):
            results.append(_fly_one(outdir, sc, stem, progress, ready))
            ready = None
        with _drawing(progress):
            _stage(outdir, _draw(results, cores, partial(meanwhile, results)))
        return results
    if ready is not None:
        ready()
    last = len(scenarios) - 1
    groups = _groups(last, cores)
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
        if not _PRIMED:
            for name in FIGURE_MODULES:  # while the children finish
                importlib.import_module(name)
        made: list[tuple[xr.Dataset, bytes]] = []
        for (lo, hi), child in zip(groups, forked):
            doing(f"simulating {', '.join(sc.name for sc in scenarios[lo:hi])}")
            made += child.result() or _fly(scenarios[lo:hi], False)
    results = [*(ds for ds, _ in made), own]
    from ..results.output import dataset_bytes

    with _drawing(progress):
        # the command's own file is serialised beside the figures: the runs' part is then
        # as long in the command as in the children
        primed = _ask_primed(results)
        figures = None
        if primed is not None:
            own_file = dataset_bytes(own)
            figures = primed.result()
        if figures is None:
            figures, own_file = _errors_beside(results, partial(dataset_bytes, own))
    files = [*(data for _, data in made), own_file]
    _stage(outdir, [*((f"{stem}.nc", data) for stem, data in zip(stems, files)), *figures])
    meanwhile(results)
    return results


#: the child drawing the figures, forked at the command's start (:func:`figures_primed`),
#: until :func:`_ask_primed` takes it
_PRIMED: list[Primed[list[FigureRun], list[tuple[str, bytes]]]] = []


#: whether this process has drawn :func:`_prime`'s figures (a warm server, before it forks)
_drawn_once: list[bool] = []


def _prime() -> None:
    """In the primed child before it is asked: what the figures need imported, and both
    figures drawn once, in both formats, of a made-up run of three drones (matplotlib's
    fonts, text layouts, mathtext parser and PDF writer are set up on first use: 1 s of a
    first drawing); nothing in a copy of a process that has done so (a warm server's).
    The child is sent reductions (:class:`FigureRun`): it imports neither xarray nor
    scipy."""
    if _drawn_once:
        return
    _drawn_once.append(True)
    for name in FIGURE_MODULES:
        importlib.import_module(name)
    import numpy as np

    from ..results.figure_data import FigureRun, point_bounds
    from ..results.separation import Closest

    t = np.linspace(0.0, 1.0, 3)
    p = np.arange(27.0).reshape(3, 3, 3)
    tiny = FigureRun(
        name="warm-up",
        n_drones=3,
        t=t,
        ids=np.arange(1, 4),
        e=np.exp(-p),
        p=p,
        p0=p[:, 0],
        offsets=p[0],
        links=((0, 1), (1, 2)),
        envelope=None,
        bounds=point_bounds(p, p[:, 0]),
        closest=(Closest(1.0, (1, 2), 0.0), p[0, :2]),
    )
    for stem in ("errors", "paths"):
        _render(_plot(stem), [tiny])


def _draw_these(runs: list[FigureRun]) -> list[tuple[str, bytes]]:
    """The figures (:func:`_errors_beside`) of the runs' reductions."""
    return _errors_beside(runs, _nothing)[0]


def _ask_primed(
    results: Sequence[xr.Dataset],
) -> Primed[list[FigureRun], list[tuple[str, bytes]]] | None:
    """The primed child (:func:`figures_primed`), sent the reductions of ``results``
    (:func:`_draw_these`); None when there is none."""
    if not _PRIMED:
        return None
    child = _PRIMED.pop()
    child.send(_reduced(results))
    return child


def _reduced(results: Sequence[xr.Dataset]) -> list[FigureRun]:
    """What the figures draw of each result (its variables read once)."""
    from ..results.figure_data import figure_run

    return [figure_run(ds) for ds in results]


#: the fewest cores (:func:`formflight.cores.thread_count`) with which a command's
#: figures are drawn by a primed child: it primes itself on the other core while the
#: command imports, reads and loads the kernels (1.4 s of CPU since it imports no xarray
#: nor scipy: it drew too when it took 2.2 s, and slowed ``paper``'s forked runs as much
#: as it saved; ``farm-bench`` on 2 cores, ``paper``: 4.13 s against 4.40 s without)
PRIME_FROM_CORES = {"run": 2, "paper": 2}


def prime_figures(command: str) -> None:
    """Fork the figures' primed child for ``command`` now, with at least
    :data:`PRIME_FROM_CORES` cores, unless there is one: the command line does so before
    it imports the command (and the engines), so that the child primes itself while the
    command imports and reads; before any thread."""
    if not _PRIMED and thread_count() >= PRIME_FROM_CORES[command] and can_fork():
        _PRIMED.append(Primed(_prime, _draw_these))


@contextmanager
def figures_primed(command: str) -> Iterator[None]:
    """Within the block, the primed child of ``command`` (:func:`prime_figures`, forked
    now if not yet and there are the cores) draws the figures (see the module's
    docstring); it is killed at the block's end unless it was asked. Entered before any
    thread of the command's."""
    prime_figures(command)
    try:
        yield
    finally:
        while _PRIMED:
            _PRIMED.pop().cancel()


def _draw(
    results: Sequence[xr.Dataset], cores: int, meanwhile: Callable[[], None]
) -> list[tuple[str, bytes]]:
    """The errors and paths figures of ``results``, each as PNG and PDF: with more than
    one core, by the primed child (:func:`figures_primed`, sent the results' reductions),
    else the errors figure by a forked child while the command draws the paths;
    ``meanwhile`` called while a child draws (on one core: after the figures).

    A streamed (sampled) result is a file opened lazily: the child, a copy of this
    process, shares its descriptor, so what the figures draw is read here first
    (:func:`_reduced`) and the child reads no file."""
    if cores < 2 or not can_fork():
        figures = [*_render(_plot("errors"), results), *_render(_plot("paths"), results)]
        meanwhile()
        return figures
    primed = _ask_primed(results)
    if primed is not None:
        meanwhile()
        drawn = primed.result()
        if drawn is not None:
            return drawn
        meanwhile = _nothing  # done
    for name in FIGURE_MODULES:  # imported once, here, for both processes
        importlib.import_module(name)
    figures, _ = _errors_beside(_reduced(results), meanwhile)
    return figures


def _nothing() -> None:
    pass


def _errors_beside(
    results: Sequence[Drawable], meanwhile: Callable[[], T]
) -> tuple[list[tuple[str, bytes]], T]:
    """The errors figure of ``results`` rendered by a forked child while the command calls
    ``meanwhile`` and renders the paths figure (the command renders the errors figure too
    if the child fails): the files, errors then paths, and ``meanwhile``'s value."""
    with Forked(partial(_render, _plot("errors"), results)) as errors:
        value = meanwhile()
        paths = _render(_plot("paths"), results)
        drawn = errors.result() or _render(_plot("errors"), results)
    return [*drawn, *paths], value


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


def _plot(stem: str) -> Callable[[Sequence[Drawable]], Any]:
    from ..results import plotting

    plot: Callable[[Sequence[Drawable]], Any] = getattr(plotting, f"plot_{stem}")
    return plot


def simulate_one(sc: Any, progress: bool) -> xr.Dataset:
    """One continuous run (:func:`formflight.engines.simulate`)."""
    from ..engines import simulate

    return simulate(sc, progress=progress)


def _fly_one(
    outdir: OutputDir, sc: Any, stem: str, progress: bool, ready: Callable[[], None] | None
) -> xr.Dataset:
    """The serial path: one run, its file staged (streamed there by a sampled run);
    ``ready`` called before its first tick."""
    from ..engines.sampled import simulate_sampled

    doing(f"simulating {sc.name}")
    if progress:
        log.info("simulating %s ...", sc.name)
    if sc.simulation.mode == "sampled":  # stream samples to disk as they come
        target = outdir.stream_target(f"{stem}.nc")
        ds = simulate_sampled(sc, progress=progress, stream_to=target, ready=ready)
        outdir.register(f"{stem}.nc")
        return ds
    if ready is not None:
        ready()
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
    plot: Callable[[Sequence[Drawable]], Any], results: Sequence[Drawable]
) -> list[tuple[str, bytes]]:
    """The figure ``plot`` draws of ``results`` in each of :data:`FIGURE_FORMATS`, named
    after it (``plot_errors``: ``errors.png``, ``errors.pdf``)."""
    from ..results.output import figure_bytes

    fig = plot(results)
    stem = plot.__name__.removeprefix("plot_")
    return [(f"{stem}.{ext}", figure_bytes(fig, ext)) for ext in FIGURE_FORMATS]
