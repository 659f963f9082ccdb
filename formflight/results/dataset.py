"""The result dataset: its variables, built in memory or streamed to netCDF sample by sample."""

from __future__ import annotations

import errno
import os
import re
import sys
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import h5netcdf
import numpy as np
import xarray as xr

from ..errors import OutputError
from ..scenario.model import sample_bytes
from ..version import __version__
from .output import AtomicFile, megabytes, reason
from .separation import (
    SEPARATION_BYTES,
    SEPARATION_VARIABLES,
    Closest,
    add_separation,
    separation_arrays,
)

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

#: Variables of runs whose plant is stepped outside the kernels: ``saturated`` where the
#: drones have actuator limits (or are RotorPy vehicles), the rest for RotorPy vehicles.
PLANT_VARIABLES: dict[str, tuple[tuple[str, ...], str, str | None]] = {
    "saturated": (
        ("time", "drone"),
        "command beyond an actuator limit (sampled: in the period before the sample)",
        None,
    ),
    "attitude": (("time", "drone", "angle"), "attitude (roll, pitch, yaw; xyz Euler)", "rad"),
    "rotor_speeds": (("time", "drone", "rotor"), "rotor speeds", "rad/s"),
    "thrust": (("time", "drone"), "collective rotor thrust", "N"),
    "wind": (("time", "drone", "axis"), "wind velocity at the drone", "m/s"),
}


def variables_for(scenario: Scenario) -> dict[str, tuple[tuple[str, ...], str, str | None]]:
    """The time-dependent variables a run of ``scenario`` stores (name -> dims, long name,
    units): :data:`VARIABLES`, and those of :data:`PLANT_VARIABLES` its plant has."""
    out = dict(VARIABLES)
    if scenario.vehicle is not None:
        out.update(PLANT_VARIABLES)
    elif scenario.actuation.limited:
        out["saturated"] = PLANT_VARIABLES["saturated"]
    return out


def _var_attrs(name: str) -> dict[str, str]:
    _, long_name, units = {**VARIABLES, **PLANT_VARIABLES}[name]
    return {"long_name": long_name, **({"units": units} if units else {})}


def coordinates(scenario: Scenario, t: np.ndarray) -> dict[str, tuple]:
    return {
        "time": ("time", np.asarray(t, dtype=float), {"units": "s"}),
        "drone": ("drone", np.arange(1, scenario.n_drones + 1)),
        "axis": ("axis", np.array(["x", "y", "z"])),
        "coef": ("coef", np.arange(1, scenario.phi + 1)),
        "pair": ("pair", np.array([1, 2]), {"long_name": "member of the closest pair"}),
        **(
            {}
            if scenario.vehicle is None
            else {
                "angle": ("angle", np.array(["roll", "pitch", "yaw"])),
                "rotor": ("rotor", np.arange(1, scenario.vehicle.params["num_rotors"] + 1)),
            }
        ),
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
        "safety_radius": scenario.safety.radius,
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


#: samples gathered in memory before one HDF5 write of a stream (at most)
_BLOCK_BYTES = 32 * 2**20


def _sample_bytes(scenario: Scenario) -> int:
    """Bytes of one sample of every time-dependent variable."""
    rotors = 0 if scenario.vehicle is None else scenario.vehicle.params["num_rotors"]
    sizes = {"axis": 3, "angle": 3, "rotor": rotors}
    per_drone = sum(  # numbers per drone of the plant's variables (time, drone, ...)
        int(np.prod([sizes[d] for d in dims[2:]]))
        for name, (dims, _, _) in variables_for(scenario).items()
        if name not in VARIABLES
    )
    return sample_bytes(scenario.n_drones, scenario.phi) + 8 * scenario.n_drones * per_drone


def _block(per_sample: int, n_times: int, block_bytes: int) -> int:
    return int(max(1, min(256, n_times, block_bytes // per_sample)))


def result_bytes(scenario: Scenario, block_bytes: int = _BLOCK_BYTES) -> int:
    """About the size of the run's netCDF file (a little more, never much less).

    The data, rounded up to whole chunks when streamed (sampled mode), plus HDF5's headers,
    chunk index and the attributes (the scenario as JSON).
    """
    n_t = scenario.simulation.times.size
    per_sample = _sample_bytes(scenario) + SEPARATION_BYTES
    if scenario.simulation.mode == "sampled":
        block = _block(_sample_bytes(scenario), n_t, block_bytes)
        chunks = -(-n_t // block)
        n_vars = len(variables_for(scenario)) + len(SEPARATION_VARIABLES)
        data = per_sample * block * chunks + 1024 * chunks * n_vars
    else:
        data = per_sample * n_t
    return int(1.02 * (data + 8 * n_t)) + 2 * len(scenario.to_json()) + 96 * 1024


def make_dataset(
    scenario: Scenario,
    t: np.ndarray,
    arrays: dict[str, np.ndarray],
    attrs: dict[str, object],
) -> xr.Dataset:
    """The result dataset from full arrays (shapes as in ``VARIABLES``), with its
    separation (:mod:`formflight.results.separation`)."""
    data = {
        k: (dims, arrays[k], _var_attrs(k)) for k, (dims, _, _) in variables_for(scenario).items()
    }
    return add_separation(xr.Dataset(data, coords=coordinates(scenario, t), attrs=attrs))


#: streams' HDF5 files whose write failed, kept alive to the end of the process
_FAILED_FILES: list[object] = []


def hdf5_failed() -> bool:
    """Whether a stream's HDF5 write failed in this process (a disk full beyond the space
    reserved, on a file system without ``fallocate``). HDF5 is then in a state where
    freeing or closing that file, even at interpreter exit, can crash the process
    (segmentation fault): the command line then ends with ``os._exit`` after its message.
    """
    return bool(_FAILED_FILES)


def _hdf5_reason(exc: OSError | RuntimeError) -> str:
    """The operating system's words inside an HDF5 error, else HDF5's first phrase."""
    found = re.search(r"error message = '([^']+)'", str(exc))
    if found:
        return found.group(1)
    if isinstance(exc, OSError) and exc.errno:
        return os.strerror(exc.errno)
    return f"HDF5 failed to write ({str(exc).split('(')[0].strip()})"


def _from_h5py(tb: TracebackType | None) -> bool:
    files = [frame.f_code.co_filename for frame, _ in traceback.walk_tb(tb)]
    return bool(files) and all("h5py" in f for f in files)


def _quiet_h5py() -> None:
    """Silence the errors h5py prints while freeing the objects of a file whose write
    failed (a traceback each, from inside h5py only); the failure itself is reported
    once, as an OutputError. Any other error is printed as before."""
    if getattr(sys.unraisablehook, "_formflight", False):
        return
    unraisable, excepthook = sys.unraisablehook, sys.excepthook

    def on_unraisable(info: Any) -> None:
        if not ("h5py" in repr(info.object) or _from_h5py(info.exc_traceback)):
            unraisable(info)

    def on_except(kind: type[BaseException], value: BaseException, tb: Any) -> None:
        if not _from_h5py(tb):
            excepthook(kind, value, tb)

    on_unraisable._formflight = True  # type: ignore[attr-defined]
    sys.unraisablehook, sys.excepthook = on_unraisable, on_except


def _start_file(path: Path, head: bytes | memoryview, size: int) -> None:
    """Write ``head`` to the empty file ``path`` and reserve ``size`` bytes of disk for it."""
    fd = os.open(path, os.O_WRONLY)
    try:
        view = memoryview(head).cast("B")
        while view:
            view = view[os.write(fd, view) :]
        try:
            os.posix_fallocate(fd, 0, size)
        except OSError as exc:
            if exc.errno not in (errno.EINVAL, errno.EOPNOTSUPP, errno.ENOSYS):
                raise  # without fallocate (some file systems) there is no reservation
    finally:
        os.close(fd)


class NetCDFStream:
    """Write the result dataset sample by sample, for swarms too large to hold in memory.

    Samples are gathered in memory in blocks of up to ``block_bytes`` (at least one
    sample, at most 256) and written block by block: one HDF5 write per sample costs
    about a millisecond, far more than a tick of a small swarm. The file is written under
    a temporary name beside ``path`` and moved into place by :meth:`close`
    (:class:`~formflight.results.output.AtomicFile`); :meth:`abort` removes it.

    Disk space for the whole file is reserved at the start (``posix_fallocate``): a full
    disk is an :class:`~formflight.errors.OutputError` before the first tick, and HDF5,
    which crashes the process (segmentation fault) when it meets a full disk mid-file,
    never meets one. The skeleton file is built in memory and written by ``os.write``.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        scenario: Scenario,
        t: np.ndarray,
        block_bytes: int = _BLOCK_BYTES,
    ) -> None:
        self.path = Path(path)
        self._failed = False
        skeleton = xr.Dataset(coords=coordinates(scenario, t)).to_netcdf(engine="h5netcdf")
        assert skeleton is not None
        stream = replace(scenario, simulation=replace(scenario.simulation, mode="sampled"))
        reserve = result_bytes(stream, block_bytes)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._atomic = AtomicFile(self.path)
        except OSError as exc:
            raise OutputError(self.path.parent, reason(exc)) from None
        try:
            _start_file(self._atomic.tmp, skeleton, reserve)
            self._file = h5netcdf.File(self._atomic.tmp, "a")
        except OSError as exc:
            self._atomic.discard()
            detail = f"the dataset needs about {megabytes(reserve)}"
            raise OutputError(self.path.parent, reason(exc), detail) from None
        _quiet_h5py()
        self._vars = {}
        n, phi = scenario.n_drones, scenario.phi
        rotors = 0 if scenario.vehicle is None else scenario.vehicle.params["num_rotors"]
        sizes = {"drone": n, "axis": 3, "coef": phi, "angle": 3, "rotor": rotors}
        variables = variables_for(scenario)
        shapes = {k: tuple(sizes[d] for d in dims[1:]) for k, (dims, _, _) in variables.items()}
        self._block = _block(_sample_bytes(scenario), t.size, block_bytes)
        self._buf = {k: np.empty((self._block, *shape)) for k, shape in shapes.items()}
        self._start, self._count = 0, 0
        for name, (dims, _, _) in variables.items():
            chunks = (self._block, *shapes[name])
            var = self._file.create_variable(name, dims, dtype="f8", chunks=chunks)
            var.attrs.update(_var_attrs(name))
            self._vars[name] = var
        self._t = np.asarray(t, dtype=float)
        self._closest = Closest.none()  # of the samples flushed so far
        self._sep = {}  # computed per block from p, as the block is written
        for name, (dims, sep_attrs) in SEPARATION_VARIABLES.items():
            kind = "f8" if name == "min_separation" else "i4"
            chunks = (self._block, *((2,) if len(dims) == 2 else ()))
            var = self._file.create_variable(name, dims, dtype=kind, chunks=chunks)
            var.attrs.update(sep_attrs)
            self._sep[name] = var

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
        if not self._count:
            return
        sep = separation_arrays(self._buf["p"][: self._count])
        with self._guard():
            for name, var in self._vars.items():
                var[a:b] = self._buf[name][: self._count]
            for name, var in self._sep.items():
                var[a:b] = sep[name]
        block = Closest.of(self._t[a:b], sep["min_separation"], sep["closest_pair"])
        self._closest = self._closest.closer(block)
        self._count = 0

    @contextmanager
    def _guard(self) -> Iterator[None]:
        """An HDF5 write error ends the stream: the file is never touched again (HDF5
        after a failed write can crash the process), and the error is an OutputError."""
        if self._failed:
            raise OutputError(self.path.parent, "an earlier write to the file failed")
        try:
            yield
        except (OSError, RuntimeError) as exc:
            self._failed = True
            _FAILED_FILES.append(self._file)  # never finalised: see hdf5_failed()
            self._atomic.discard()
            raise OutputError(self.path.parent, _hdf5_reason(exc)) from None

    def close(self, attrs: dict[str, object], extra: dict[str, tuple] | None = None) -> Path:
        """Write the last samples, ``attrs`` and the ``extra`` variables (``name -> (dims,
        values, attrs)``, e.g. the per-link network statistics; a new dimension is made
        from its first variable's size), close the file and move it into place."""
        self.flush()
        with self._guard():
            for key, value in {**attrs, **self._closest.attrs()}.items():
                self._file.attrs[key] = value
            for name, (dims, values, var_attrs) in (extra or {}).items():
                values = np.asarray(values)
                for d, size in zip(dims, values.shape):
                    if d not in self._file.dimensions:
                        self._file.dimensions[d] = size
                var = self._file.create_variable(name, dims, data=values)
                var.attrs.update(var_attrs)
            self._file.close()
        try:
            return self._atomic.commit()
        except OSError as exc:
            raise OutputError(self.path.parent, reason(exc)) from None

    def abort(self) -> None:
        """Remove the file (a stream whose write failed is not closed: see ``_guard``)."""
        try:
            if not self._failed:
                self._file.close()
        except (OSError, RuntimeError):
            pass
        finally:
            self._atomic.discard()
