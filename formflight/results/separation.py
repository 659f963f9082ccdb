"""Separation between drones as a result: per-sample variables, the run's closest approach,
and the safety-radius warning.

Every result dataset (continuous, sampled, streamed, distributed, replayed) gets its
separation here, from its positions ``p`` (:func:`separation_arrays`: from
:data:`GRID_FROM` drones by the compiled grid
:func:`formflight.kernels.separation.closest_pairs_grid`, below by the numpy reference
:func:`formflight.core.separation.closest_pairs`; the same distances), when the dataset is made
(:func:`formflight.results.dataset.make_dataset`) or streamed block by block
(:class:`formflight.results.dataset.NetCDFStream`):

* ``min_separation`` (time): the smallest distance between two drones at each sample, m;
* ``closest_pair`` (time, pair): the two drones (numbers as in the ``drone`` coordinate,
  the smaller first) at that distance; 0 where a sample has fewer than two drones;
* global attributes ``min_separation`` (m), ``min_separation_pair`` ([i, j]) and
  ``min_separation_time`` (s): the run's closest approach (its first sample).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..core.separation import closest_pairs

if TYPE_CHECKING:  # (the figures' child draws a reduction without importing xarray)
    import xarray as xr

#: name -> (dims, attributes) of the separation variables of a result dataset
SEPARATION_VARIABLES: dict[str, tuple[tuple[str, ...], dict[str, str]]] = {
    "min_separation": (
        ("time",),
        {
            "long_name": "minimum distance between two drones",
            "units": "m",
            "comment": "the minimum over all pairs of drones of their distance",
        },
    ),
    "closest_pair": (
        ("time", "pair"),
        {
            "long_name": "the two drones at the minimum distance (0: fewer than two drones)",
            "units": "1",
        },
    ),
}
#: From this many drones on, :func:`separation_arrays` measures by the compiled grid
#: (``benchmarks/separation.py`` on the 2-core development machine, per sample: 1.2x
#: faster than the dense method at 12 drones, 2.6x at 25, 4.4x faster than the k-d tree
#: at 10,000).
GRID_FROM = 12
#: Bytes per sample of the separation variables (float64 distance, two int32 drones).
SEPARATION_BYTES = 8 + 2 * 4


def separation_arrays(p: np.ndarray) -> dict[str, np.ndarray]:
    """``min_separation`` (T,) in m and ``closest_pair`` (T, 2) drone numbers (1-based,
    int32, 0 for none) of positions ``p`` (T, N, 3) in m."""
    if p.ndim == 3 and p.shape[1] >= GRID_FROM and p.shape[2] == 3:
        from ..kernels.separation import closest_pairs_grid  # numba: loaded when needed

        dist, pair = closest_pairs_grid(np.ascontiguousarray(p, dtype=float))
    else:
        dist, pair = closest_pairs(p)
    return {"min_separation": dist, "closest_pair": (pair + 1).astype(np.int32)}


@dataclass(frozen=True)
class Closest:
    """A run's closest approach: ``distance`` (m; nan without two drones), the drones
    ``pair`` (numbers, smaller first; (0, 0) for none) and the ``time`` (s) of its first
    sample."""

    distance: float
    pair: tuple[int, int]
    time: float

    @classmethod
    def none(cls) -> Closest:
        return cls(float("nan"), (0, 0), float("nan"))

    @classmethod
    def of(cls, t: np.ndarray, dist: np.ndarray, pair: np.ndarray) -> Closest:
        """From the times (T,), ``min_separation`` (T,) and ``closest_pair`` (T, 2)."""
        finite = np.isfinite(dist)
        if not finite.any():
            return cls.none()
        k = int(np.argmin(np.where(finite, dist, np.inf)))
        return cls(float(dist[k]), (int(pair[k, 0]), int(pair[k, 1])), float(t[k]))

    def closer(self, other: Closest) -> Closest:
        """The closer of two approaches; on a tie the earlier."""
        if math.isnan(self.distance):
            return other
        if other.distance < self.distance or (
            other.distance == self.distance and other.time < self.time
        ):
            return other
        return self

    def attrs(self) -> dict[str, object]:
        """The dataset's global attributes of the closest approach."""
        return {
            "min_separation": self.distance,
            "min_separation_pair": list(self.pair),
            "min_separation_time": self.time,
        }

    @classmethod
    def from_dataset(cls, ds: xr.Dataset) -> Closest:
        """From the attributes of ``ds``, else its variables, else its positions."""
        if "min_separation" in ds.attrs:
            pair = np.asarray(ds.attrs["min_separation_pair"]).ravel()
            return cls(
                float(ds.attrs["min_separation"]),
                (int(pair[0]), int(pair[1])),
                float(ds.attrs["min_separation_time"]),
            )
        t = ds["time"].values
        if "min_separation" in ds:
            return cls.of(t, ds["min_separation"].values, ds["closest_pair"].values)
        arrays = separation_arrays(ds["p"].values)  # a dataset from before separation
        return cls.of(t, arrays["min_separation"], arrays["closest_pair"])

    def text(self) -> str:
        """``drones 2 and 3 came 0.84 m apart at t = 12.35 s``."""
        if math.isnan(self.distance):
            return "fewer than two drones"
        i, j = self.pair
        return f"drones {i} and {j} came {self.distance:.4g} m apart at t = {self.time:.2f} s"


def add_separation(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` with its separation variables and attributes (computed from ``ds.p``)."""
    arrays = separation_arrays(ds["p"].values)
    for name, (dims, attrs) in SEPARATION_VARIABLES.items():
        ds[name] = (dims, arrays[name], attrs)
    closest = Closest.of(ds["time"].values, arrays["min_separation"], arrays["closest_pair"])
    ds.attrs.update(closest.attrs())
    return ds


def safety_warning(ds: xr.Dataset, radius: float) -> str | None:
    """The one-line warning when the drones of ``ds`` came closer than ``radius`` (m; 0:
    no check), else None."""
    if not radius > 0:
        return None
    closest = Closest.from_dataset(ds)
    if not closest.distance < radius:
        return None
    name = ds.attrs.get("scenario_name", "")
    return (
        f"warning: {name}: {closest.text()}, closer than the safety radius {radius:g} m "
        "(the results were written)"
    )
