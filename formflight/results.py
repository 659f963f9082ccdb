"""The result dataset: its variables, built in memory or streamed to netCDF sample by sample."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import h5netcdf
import numpy as np
import xarray as xr

from . import __version__

if TYPE_CHECKING:
    from .scenario import Scenario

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

    The file is written under a temporary name beside ``path`` and moved into place by
    :meth:`close`; :meth:`abort` removes it.
    """

    def __init__(self, path: str | os.PathLike[str], scenario: Scenario, t: np.ndarray) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent
        )
        os.close(fd)
        self._tmp = Path(tmp)
        xr.Dataset(coords=coordinates(scenario, t)).to_netcdf(self._tmp, engine="h5netcdf")
        self._file = h5netcdf.File(self._tmp, "a")
        self._vars = {}
        n, phi = scenario.n_drones, scenario.phi
        for name, (dims, _, _) in VARIABLES.items():
            chunks = tuple(
                1 if d == "time" else {"drone": n, "axis": 3, "coef": phi}[d] for d in dims
            )
            var = self._file.create_variable(name, dims, dtype="f8", chunks=chunks)
            var.attrs.update(_var_attrs(name))
            self._vars[name] = var

    def write(self, k: int, arrays: dict[str, np.ndarray]) -> None:
        """Store sample ``k`` of every variable (shapes without the time axis)."""
        for name, value in arrays.items():
            self._vars[name][k] = value

    def close(self, attrs: dict[str, object]) -> Path:
        for key, value in attrs.items():
            self._file.attrs[key] = value
        self._file.close()
        from .io import default_mode

        os.chmod(self._tmp, default_mode())
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        try:
            self._file.close()
        finally:
            self._tmp.unlink(missing_ok=True)
