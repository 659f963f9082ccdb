"""What the errors and paths figures draw of a run, reduced from its dataset.

A figure of a large swarm draws :data:`MAX_DRAWN` of its drones, with the whole swarm's
envelope of ``|e_i|`` and axis limits holding every drone; :class:`FigureRun` holds those
numbers alone (a few hundred kB at any swarm size, where 10,000 drones x 100 s of ``p`` and
``e`` are 0.5 GB), so the command computes them from the run in its memory and sends them
to the child that draws (:mod:`formflight.cli.runs`). The figures are drawn from a
:class:`FigureRun` whether the dataset is given (:func:`figure_run`) or its reduction:
the same numbers into the same drawing, the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Union

import numpy as np

from .describe import formation_offsets
from .metrics import BLOCK, lengths
from .separation import Closest

if TYPE_CHECKING:
    import xarray as xr

#: Figures of larger swarms draw this many drones, evenly spread over the numbering.
MAX_DRAWN = 60
#: Above MAX_DRAWN drones the log panel also shows the whole swarm's |e_i|: its maximum
#: and the band between these percentiles over the drones.
ENVELOPE_PERCENTILES = (50.0, 90.0)


def drawn(n: int) -> np.ndarray:
    """The indices of the drones a figure of ``n`` drones draws (all up to MAX_DRAWN)."""
    return np.unique(np.linspace(0, n - 1, min(n, MAX_DRAWN)).round().astype(int))


@dataclass(frozen=True)
class FigureRun:
    """One run as its figures draw it: ``T`` samples, ``N`` drones, ``M`` of them drawn.

    ``t`` (T,) s; ``ids`` (M,) the drawn drones' numbers; ``e``, ``p`` (T, M, 3) m, their
    errors and positions; ``p0`` (T, 3) m; ``offsets`` (M, 3) m, their formation offsets;
    ``links``: the pairs of drawn drones (as indices into the M) that the formation's
    links join (:func:`formation_links`); ``envelope``: the median, 90th percentile and
    maximum over all N drones of ``|e_i|`` (3, T) m, when ``N > M``; ``bounds``: the
    smallest and largest coordinate (2, 3) m of every finite point of ``p`` and ``p0``
    (None: none is finite); ``closest``: the closest approach and its two drones'
    positions (2, 3) m then (None: fewer than two drones)."""

    name: str
    n_drones: int
    t: np.ndarray
    ids: np.ndarray
    e: np.ndarray
    p: np.ndarray
    p0: np.ndarray
    offsets: np.ndarray
    links: tuple[tuple[int, int], ...]
    envelope: np.ndarray | None
    bounds: np.ndarray | None
    closest: tuple[Closest, np.ndarray] | None

    @property
    def title(self) -> str:
        """The run's name, and how many of its drones are drawn when not all."""
        n = self.n_drones
        return self.name + ("" if n <= MAX_DRAWN else f"\n({MAX_DRAWN} of {n} drones drawn)")


#: what the figures' functions take: result datasets, or their reductions
Drawable = Union["xr.Dataset", FigureRun]


def figure_run(ds: Drawable) -> FigureRun:
    """The reduction of result dataset ``ds`` (its variables ``time``, ``drone``, ``e``,
    ``p``, ``p0``, the formation offsets, the separation's), or ``ds`` itself when it is
    one. Each variable is read once, whole (a block of a streamed file holds every drone:
    a subset costs the whole read)."""
    if isinstance(ds, FigureRun):
        return ds
    t = np.asarray(ds["time"].values)
    n = int(ds.sizes["drone"])
    keep = drawn(n)
    e_all = np.asarray(ds["e"].values)
    p_all, p0 = np.asarray(ds["p"].values), np.asarray(ds["p0"].values)
    envelope = None if n <= keep.size else _envelope(e_all)
    ids = np.asarray(ds["drone"].values)
    offsets = formation_offsets(ds)[keep]
    return FigureRun(
        name=str(ds.attrs.get("scenario_name", "")),
        n_drones=n,
        t=t,
        ids=ids[keep],
        e=e_all[:, keep],
        p=p_all[:, keep],
        p0=p0,
        offsets=offsets,
        links=formation_links(offsets),
        envelope=envelope,
        bounds=point_bounds(p_all, p0),
        closest=_closest(ds, t, ids, p_all),
    )


def formation_links(offsets: np.ndarray) -> tuple[tuple[int, int], ...]:
    """Edges of the Euclidean minimum spanning tree of the formation offsets (M, 3) m.

    Drawn between drones at a few instants it shows the formation's shape (a V for the
    paper's wedge). Computed with the reduction, in the command: the child that draws
    then imports no scipy (0.45 s of its start).
    """
    if offsets.shape[0] < 2:
        return ()
    import scipy.sparse.csgraph

    diff = offsets[:, None, :] - offsets[None, :, :]
    d = np.sqrt((diff * diff).sum(axis=-1))  # as scipy's pdist: (u - v)^2 summed in order
    mst = scipy.sparse.csgraph.minimum_spanning_tree(d + 1e-12 * (d == 0) * (1 - np.eye(len(d))))
    i, j = mst.nonzero()
    return tuple((int(a), int(b)) for a, b in zip(i, j))


def _envelope(e: np.ndarray) -> np.ndarray:
    """The median, 90th percentile and maximum over the drones of ``|e_i|`` (3, T) of
    ``e`` (T, N, 3), a block of samples at a time (each sample's numbers its own: no
    whole-run temporary)."""
    out = np.empty((3, e.shape[0]))
    step = max(1, BLOCK // max(1, e.shape[1]))
    for lo in range(0, e.shape[0], step):
        norms = lengths(e[lo : lo + step])
        out[:2, lo : lo + step] = np.percentile(norms, ENVELOPE_PERCENTILES, axis=1)
        out[2, lo : lo + step] = norms.max(axis=1)
    return out


def point_bounds(p: np.ndarray, p0: np.ndarray) -> np.ndarray | None:
    """The smallest and largest coordinate (2, 3) of every finite point of ``p`` (T, N, 3)
    and ``p0`` (T, 3); None when there is none."""
    if np.isfinite(p).all() and np.isfinite(p0).all():
        # min and max are exact, so over time first (contiguous rows of every drone's
        # position: fast), then over the drones, they are those of every point at once
        parts = [x.reshape(x.shape[0], -1, 3) for x in (p, p0) if x.size]
        if not parts:
            return None
        mins = np.min([x.min(axis=0).min(axis=0) for x in parts], axis=0)
        maxs = np.max([x.max(axis=0).max(axis=0) for x in parts], axis=0)
        return np.stack([mins, maxs])
    pts = np.concatenate([p.reshape(-1, 3), p0])  # the points with a NaN or inf left out
    pts = pts[np.isfinite(pts).all(axis=1)]
    return np.stack([pts.min(axis=0), pts.max(axis=0)]) if pts.size else None


def _closest(
    ds: xr.Dataset, t: np.ndarray, ids: np.ndarray, p: np.ndarray
) -> tuple[Closest, np.ndarray] | None:
    """The closest approach of ``ds`` and its two drones' positions (2, 3) at the sample
    nearest its time; None when there is none."""
    c = Closest.from_dataset(ds)
    if np.isnan(c.distance):
        return None
    k = int(np.abs(t - c.time).argmin())
    drones = list(ids)
    return c, p[k, [drones.index(c.pair[0]), drones.index(c.pair[1])]]
