"""The result dataset: its variables, built in memory or streamed to netCDF sample by sample."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import h5netcdf
import numpy as np
import xarray as xr

from ..version import __version__
from .output import AtomicFile

if TYPE_CHECKING:
    from ..scenario.model import Scenario

#: name -> (dims, long name, units) of every result variable
VARIABLES: dict[str, tuple[tuple[str, ...], str, str | None]] = {
    "p": (("time", "drone", "axis"), "position", "m"),
    "v": (("time", "drone", "axis"), "velocity", "m/s"),
    "e": (("time", "drone", "axis"), "tracking error p_i - p_0 - p_fi", "m"),
    "u": (("time", "drone", "axis"), "control input", "m/s^2"),
    "p_hat": (("time", "drone", "axis"), "estimate of the leader path", "m"),
    "alpha": (("time", "drone", "coef"), "estimate of the leader's minimal polynomial", None),
    "p0": (("time", "axis"), "leader path", "m"),
}


def _var_attrs(name: str) -> dict[str, str]:
    _, long_name, units = VARIABLES[name]
    return {"long_name": long_name, **({"units": units} if units else {})}


def coordinates(scenario: Scenario, t: np.ndarray) -> dict[str, tuple]:
    return {
        "time": ("time", np.asarray(t, dtype=float), {"units": "s"}),
        "drone": ("drone", np.arange(1, scenario.n_drones + 1)),
        "axis": ("axis", np.array(["x", "y", "z"])),
        "coef": ("coef", np.arange(1, scenario.phi + 1)),
    }


def dataset_attrs(
    scenario: Scenario, mode: str, wall: float, nfev: int = 0, gain_refreshes: int | None = None
) -> dict[str, object]:
    """Run metadata: ``nfev`` counts ODE right-hand sides (continuous mode),
    ``gain_refreshes`` the drone ticks on which gains were recomputed (sampled modes)."""
    s = scenario.simulation
    attrs: dict[str, object] = {
        "title": f"formflight: {scenario.name}",
        "scenario_name": scenario.name,
        "scenario": scenario.to_json(),
        "alpha0": scenario.leader.alpha0.tolist(),
        "mode": mode,
        "sample_interval": s.sample_interval,
        "duration": s.duration,
        "riccati": s.riccati,
        "nfev": int(nfev),
        "wall_time_s": float(wall),
        "formflight_version": __version__,
    }
    if gain_refreshes is not None:
        attrs["gain_refreshes"] = int(gain_refreshes)
    if mode == "continuous":
        attrs.update(integrator=s.method, rtol=s.rtol, atol=s.atol)
    else:
        attrs.update(rate_hz=s.rate_hz, gain_tolerance=s.gain_tolerance)
    return attrs


def make_dataset(
    scenario: Scenario,
    t: np.ndarray,
    arrays: dict[str, np.ndarray],
    attrs: dict[str, object],
) -> xr.Dataset:
    """The result dataset from full arrays (shapes as in ``VARIABLES``)."""
    data = {k: (VARIABLES[k][0], arrays[k], _var_attrs(k)) for k in VARIABLES}
    return xr.Dataset(data, coords=coordinates(scenario, t), attrs=attrs)


class NetCDFStream:
    """Write the result dataset sample by sample, for swarms too large to hold in memory.

    Samples are gathered in memory in blocks of up to ``block_bytes`` (at least one
    sample, at most 256) and written block by block: one HDF5 write per sample costs
    about a millisecond, far more than a tick of a small swarm. The file is written under
    a temporary name beside ``path`` and moved into place by :meth:`close`
    (:class:`~formflight.results.output.AtomicFile`); :meth:`abort` removes it.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        scenario: Scenario,
        t: np.ndarray,
        block_bytes: int = 32 * 2**20,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._atomic = AtomicFile(self.path)
        tmp = self._atomic.tmp
        xr.Dataset(coords=coordinates(scenario, t)).to_netcdf(tmp, engine="h5netcdf")
        self._file = h5netcdf.File(tmp, "a")
        self._vars = {}
        n, phi = scenario.n_drones, scenario.phi
        sizes = {"drone": n, "axis": 3, "coef": phi}
        shapes = {k: tuple(sizes[d] for d in dims[1:]) for k, (dims, _, _) in VARIABLES.items()}
        per_sample = 8 * sum(int(np.prod(shape)) for shape in shapes.values())
        self._block = int(max(1, min(256, t.size, block_bytes // per_sample)))
        self._buf = {k: np.empty((self._block, *shape)) for k, shape in shapes.items()}
        self._start, self._count = 0, 0
        for name, (dims, _, _) in VARIABLES.items():
            chunks = (self._block, *shapes[name])
            var = self._file.create_variable(name, dims, dtype="f8", chunks=chunks)
            var.attrs.update(_var_attrs(name))
            self._vars[name] = var

    def write(self, k: int, arrays: dict[str, np.ndarray]) -> None:
        """Store sample ``k`` of every variable (shapes without the time axis)."""
        if self._count and (k != self._start + self._count or self._count == self._block):
            self.flush()
        if not self._count:
            self._start = k
        for name, value in arrays.items():
            self._buf[name][self._count] = value
        self._count += 1

    def flush(self) -> None:
        """Write the gathered samples to the file."""
        a, b = self._start, self._start + self._count
        for name, var in self._vars.items():
            var[a:b] = self._buf[name][: self._count]
        self._count = 0

    def close(self, attrs: dict[str, object]) -> Path:
        self.flush()
        for key, value in attrs.items():
            self._file.attrs[key] = value
        self._file.close()
        return self._atomic.commit()

    def abort(self) -> None:
        try:
            self._file.close()
        finally:
            self._atomic.discard()
