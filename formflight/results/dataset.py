"""The result dataset: its variables, built in memory or streamed to netCDF sample by sample."""

from __future__ import annotations

import os
from collections.abc import Iterator
from concurrent.futures import Future
from contextlib import contextmanager
from dataclasses import fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import h5netcdf
import numpy as np
import xarray as xr

from ..errors import OutputError
from ..scenario.bounds import sample_bytes
from ..scenario.serial import same_part
from ..version import __version__
from . import cf
from .hdf5_io import (
    FAILED_FILES,
    Chunked,
    PageCache,
    hdf5_reason,
    quiet_h5py,
    start_file,
    writer,
)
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
VARIABLES: dict[str, tuple[tuple[str, ...], str, str]] = {
    "p": (("time", "drone", "axis"), "position", "m"),
    "v": (("time", "drone", "axis"), "velocity", "m s-1"),
    "e": (("time", "drone", "axis"), "tracking error p_i - p_0 - p_fi", "m"),
    "u": (("time", "drone", "axis"), "control input (commanded acceleration)", "m s-2"),
    "p_hat": (("time", "drone", "axis"), "estimate of the leader path", "m"),
    "alpha": (("time", "drone", "coef"), "estimate of the leader's minimal polynomial", "1"),
    "p0": (("time", "axis"), "leader path", "m"),
}

#: The law's internal states, stored when ``simulation.save_internal`` (not by the swarm,
#: whose drones hold them in their own processes).
INTERNAL_VARIABLES: dict[str, tuple[tuple[str, ...], str, str]] = {
    "zeta": (
        ("time", "drone", "coef", "axis"),
        "observer state zeta_i (row coef = k + 1: k-th derivative of the estimated path)",
        "m",
    ),
    "z": (
        ("time", "drone", "axis", "state"),
        "internal-model state z_i (last component: the integral of the tracking error)",
        "m s",
    ),
}

#: Variables of runs whose plant is stepped outside the kernels: ``saturated`` where the
#: drones have actuator limits (or are RotorPy vehicles), the rest for RotorPy vehicles.
PLANT_VARIABLES: dict[str, tuple[tuple[str, ...], str, str]] = {
    "saturated": (
        ("time", "drone"),
        "command beyond an actuator limit (sampled: in the period before the sample)",
        "1",
    ),
    "attitude": (("time", "drone", "angle"), "attitude (roll, pitch, yaw; xyz Euler)", "rad"),
    "rotor_speeds": (("time", "drone", "rotor"), "rotor speeds", "rad s-1"),
    "thrust": (("time", "drone"), "collective rotor thrust", "N"),
    "wind": (("time", "drone", "axis"), "wind velocity at the drone", "m s-1"),
}


#: name -> (dims, long name, units) of the per-sample variables of a filtered run
FILTER_VARIABLES: dict[str, tuple[tuple[str, ...], str, str]] = {
    "filter_change": (
        ("time", "drone"),
        "largest change |u_applied - u| the safety filter made to the command in the "
        "period before the sample",
        "m s-2",
    ),
    "filter_active": (
        ("time", "drone"),
        "share of the controller ticks in the period before the sample on which the "
        "safety filter changed the command",
        "1",
    ),
    "filter_infeasible": (
        ("time", "drone"),
        "controller ticks in the period before the sample on which no command kept every "
        "barrier (the drone took the filter's fallback)",
        "1",
    ),
}

#: a show's variables (a scenario whose formation moves in flight)
SHOW_VARIABLES: dict[str, tuple[tuple[str, ...], str, str]] = {
    "p_f": (("time", "drone", "axis"), "formation offset p_fi(t), the drone's slot", "m"),
    "slot": (
        ("time", "drone"),
        "index of the point of the show's current shape the drone flies to (0-based)",
        "1",
    ),
}


def variables_for(
    scenario: Scenario, internal: bool = True
) -> dict[str, tuple[tuple[str, ...], str, str]]:
    """The time-dependent variables a run of ``scenario`` stores (name -> dims, long name,
    units): :data:`VARIABLES`, those of :data:`PLANT_VARIABLES` its plant has, and, when
    ``internal`` and ``simulation.save_internal``, :data:`INTERNAL_VARIABLES`."""
    out = dict(VARIABLES)
    if scenario.vehicle is not None:
        out.update(PLANT_VARIABLES)
    elif scenario.actuation.limited:
        out["saturated"] = PLANT_VARIABLES["saturated"]
    if scenario.safety.filter is not None:
        out.update(FILTER_VARIABLES)
    if internal and scenario.simulation.save_internal:
        out.update(INTERNAL_VARIABLES)
    if scenario.show is not None and scenario.show.moving:
        out.update(SHOW_VARIABLES)
    return out


def _var_attrs(name: str, phi: int) -> dict[str, Any]:
    """The CF attributes of a time-dependent variable (``phi``: the polynomial's degree)."""
    every = {
        **VARIABLES, **PLANT_VARIABLES, **INTERNAL_VARIABLES, **FILTER_VARIABLES,
        **SHOW_VARIABLES,
    }  # fmt: skip
    _, long_name, units = every[name]
    out: dict[str, Any] = {"long_name": long_name, "units": units}
    if name == "alpha":
        out["coef_units"] = cf.coef_units(phi)
        out["comment"] = (
            "coefficient a_k (coef = k) of s^phi + a_1 s^(phi-1) + ... + a_phi is in s-k; "
            "one variable has one units attribute, so units is 1 and coef_units lists "
            "each coefficient's"
        )
    elif name == "zeta":
        out["coef_units"] = cf.coef_units(phi, "m")
        out["comment"] = "row coef = k + 1 is in m s-k (units: that of row 1, p_hat)"
    elif name == "z":
        out["state_units"] = ", ".join(f"m s{phi + 1 - j}" for j in range(phi)) + ", m s"
        out["comment"] = "component state = j + 1 is in m s^(phi + 1 - j) (units: the last's)"
    elif name == "saturated":
        out["flag_values"] = np.array([0.0, 1.0])
        out["flag_meanings"] = "within_limit beyond_limit"
    return out


def coordinates(scenario: Scenario, t: np.ndarray) -> dict[str, tuple]:
    """The coordinates of a run's dataset, with their CF attributes."""
    attrs = cf.coordinate_attrs()
    phi = scenario.phi
    out: dict[str, tuple] = {
        "time": ("time", np.asarray(t, dtype=float), attrs["time"]),
        "drone": ("drone", np.arange(1, scenario.n_drones + 1), attrs["drone"]),
        "axis": ("axis", np.array(["x", "y", "z"]), attrs["axis"]),
        "axis2": ("axis2", np.array(["x", "y", "z"]), attrs["axis2"]),
        "coef": ("coef", np.arange(1, phi + 1), attrs["coef"]),
        "pair": ("pair", np.array([1, 2]), attrs["pair"]),
    }
    if scenario.simulation.save_internal:
        out["state"] = ("state", np.arange(1, phi + 2), attrs["state"])
    if scenario.vehicle is not None:
        rotors = scenario.vehicle.params["num_rotors"]
        out["angle"] = ("angle", np.array(["roll", "pitch", "yaw"]), attrs["angle"])
        out["rotor"] = ("rotor", np.arange(1, rotors + 1), attrs["rotor"])
    return out


def api_call(scenario: Scenario, function: str) -> str:
    """What ``history`` says of a run made from the Python API: the call."""
    return f"formflight.{function}(<Scenario {scenario.name!r}>)"


def dataset_attrs(
    scenario: Scenario,
    mode: str,
    wall: float,
    nfev: int = 0,
    gain_refreshes: int | None = None,
    call: str = "engines.simulate",
) -> dict[str, object]:
    """Run metadata: the CF global attributes (:func:`formflight.results.cf.provenance`;
    ``call``: the function of formflight that ran it, for ``history`` when not run from the
    command line), ``nfev`` counts ODE right-hand sides (continuous mode),
    ``gain_refreshes`` the drone ticks on which gains were recomputed (sampled modes);
    ``wall`` (s) is stored in a file only when ``simulation.record_timing``."""
    s = scenario.simulation
    attrs: dict[str, object] = {
        "title": f"formflight: {scenario.name}",
        **cf.provenance(api_call(scenario, call)),
        "comment": "a flight of the distributed formation-flying law of Gao, Li & Cai "
        "(2022) simulated by formflight; the scenario attribute is the whole run as JSON "
        "(formflight.scenario.Scenario.from_dataset rebuilds it)",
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


#: how a stream compresses its variables (as :func:`formflight.results.cf.encoding`, when
#: :func:`formflight.results.cf.compressed`)
_ZLIB: dict[str, Any] = {"compression": "gzip", "compression_opts": cf.COMPLEVEL, "shuffle": True}


#: samples gathered in memory before one HDF5 write of a stream (at most)
_BLOCK_BYTES = 32 * 2**20

#: the variables a stream also keeps in memory, whole, for the figures and the summary,
#: which read them whole (from the file: every block decompressed again, 1-1.5 s of CPU
#: each for 10,000 drones x 100 s); at most :data:`KEPT_BYTES` of them
KEPT = ("p", "e")
KEPT_BYTES = 1 << 30


def _sample_bytes(scenario: Scenario) -> int:
    """Bytes of one sample of every time-dependent variable."""
    rotors = 0 if scenario.vehicle is None else scenario.vehicle.params["num_rotors"]
    sizes = {"axis": 3, "angle": 3, "rotor": rotors}
    sizes.update(coef=scenario.phi, state=scenario.phi + 1)
    per_drone = sum(  # numbers per drone of the plant's and internal variables (time, drone, ...)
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
    n = scenario.n_drones
    static = 16 * scenario.graph.n_edges + 8 * n * 40 + 8 * scenario.phi
    return int(1.02 * (data + 8 * n_t + static)) + 2 * _stored_length(scenario) + 96 * 1024


#: the most characters a scenario's ``simulation`` settings take in its JSON
SETTINGS_JSON_MAX = 4096
#: scenarios' parts but their settings, and the length of one's JSON (the last few)
_STORED: list[tuple[tuple[object, ...], int]] = []


def _stored_length(scenario: Scenario) -> int:
    """At least the length of ``scenario.to_json()``, the stored scenario, measured once for
    scenarios that differ only in their settings (a command's scenario, the engine's copy
    of it, the stream's: ``to_json`` of 10,000 drones took 0.5 s): the length of one's JSON
    plus :data:`SETTINGS_JSON_MAX`."""
    parts = tuple(getattr(scenario, f.name) for f in fields(scenario) if f.name != "simulation")
    for known, length in _STORED:
        if len(known) == len(parts) and all(map(same_part, known, parts)):
            return length
    length = len(scenario.to_json()) + SETTINGS_JSON_MAX
    _STORED[:] = [*_STORED[-3:], (parts, length)]
    return length


def make_dataset(
    scenario: Scenario,
    t: np.ndarray,
    arrays: dict[str, np.ndarray],
    attrs: dict[str, object],
) -> xr.Dataset:
    """The result dataset from full arrays (shapes as in ``VARIABLES``), with its
    separation (:mod:`formflight.results.separation`) and the run's structure
    (:func:`formflight.results.cf.static_variables`)."""
    phi = scenario.phi
    data = {
        k: (dims, arrays[k], _var_attrs(k, phi))
        for k, (dims, _, _) in variables_for(scenario).items()
        if k in arrays or k not in INTERNAL_VARIABLES  # the swarm has no internal states
    }
    data.update(cf.static_variables(scenario))
    return add_separation(xr.Dataset(data, coords=coordinates(scenario, t), attrs=attrs))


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
        static = xr.Dataset(cf.static_variables(scenario), coords=coordinates(scenario, t))
        skeleton = static.to_netcdf(engine="h5netcdf", encoding=cf.encoding(static))
        self._record_timing = scenario.simulation.record_timing
        assert skeleton is not None
        stream = replace(scenario, simulation=replace(scenario.simulation, mode="sampled"))
        reserve = result_bytes(stream, block_bytes)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._atomic = AtomicFile(self.path)
        except OSError as exc:
            raise OutputError(self.path.parent, reason(exc)) from None
        try:
            start_file(self._atomic.tmp, skeleton, reserve)
            self._file = h5netcdf.File(self._atomic.tmp, "a")
            self._cache = PageCache(self._atomic.tmp, reserve)
        except OSError as exc:
            self._atomic.discard()
            detail = f"the dataset needs about {megabytes(reserve)}"
            raise OutputError(self.path.parent, reason(exc), detail) from None
        quiet_h5py()
        self._vars: dict[str, Chunked] = {}
        n, phi = scenario.n_drones, scenario.phi
        rotors = 0 if scenario.vehicle is None else scenario.vehicle.params["num_rotors"]
        sizes = {"drone": n, "axis": 3, "coef": phi, "angle": 3, "rotor": rotors, "state": phi + 1}
        variables = variables_for(scenario)
        shapes = {k: tuple(sizes[d] for d in dims[1:]) for k, (dims, _, _) in variables.items()}
        self._block = _block(_sample_bytes(scenario), t.size, block_bytes)
        packing = _ZLIB if cf.compressed(_sample_bytes(scenario) * t.size) else {}
        direct = not packing  # whole chunks written as they are (Chunked.put)
        # two sets of block buffers: one filled by write() while the writer thread writes
        # the other (no copy of a block to hand it over)
        self._buf, self._spare = (
            {k: np.empty((self._block, *shape)) for k, shape in shapes.items()} for _ in range(2)
        )
        self._start, self._count = 0, 0
        kept = 8 * t.size * sum(int(np.prod(shapes[k])) for k in KEPT)
        self._kept = {k: np.empty((t.size, *shapes[k])) for k in KEPT} if kept <= KEPT_BYTES else {}
        for name, (dims, _, _) in variables.items():
            chunks = (self._block, *shapes[name])
            var = self._file.create_variable(name, dims, dtype="f8", chunks=chunks, **packing)
            var.attrs.update(_var_attrs(name, phi))
            self._vars[name] = Chunked(var, direct)
        self._t = np.asarray(t, dtype=float)
        self._closest = Closest.none()  # of the samples written so far
        self._pending: Future[None] | None = None  # the block the writer thread writes
        self._sep: dict[str, Chunked] = {}  # computed per block from p, as it is written
        for name, (dims, sep_attrs) in SEPARATION_VARIABLES.items():
            kind = "f8" if name == "min_separation" else "i4"
            chunks = (self._block, *((2,) if len(dims) == 2 else ()))
            var = self._file.create_variable(name, dims, dtype=kind, chunks=chunks, **packing)
            var.attrs.update(sep_attrs)
            self._sep[name] = Chunked(var, direct)

    def write(self, k: int, arrays: dict[str, np.ndarray]) -> None:
        """Store sample ``k`` of every variable (shapes without the time axis)."""
        if self._count and (k != self._start + self._count or self._count == self._block):
            self.flush()
        if not self._count:
            self._start = k
        for name, value in arrays.items():
            self._buf[name][self._count] = value
        for name, whole in self._kept.items():
            whole[k] = self._buf[name][self._count]
        self._count += 1

    def flush(self) -> None:
        """Hand the gathered samples to the writer thread: their separation and the HDF5
        write (whose compression and I/O release the GIL) run beside the simulation. One
        block at a time: the previous one is finished first, so blocks land in order and
        at most two are in memory; a failed write is raised here or at :meth:`close`."""
        a, b = self._start, self._start + self._count
        if not self._count:
            return
        self._wait()  # the writer is done with the spare set: the next block fills it
        block = {name: buf[: self._count] for name, buf in self._buf.items()}
        self._buf, self._spare = self._spare, self._buf
        self._count = 0
        self._pending = writer().submit(self._write_block, a, b, block)

    def _wait(self) -> None:
        """Finish the block being written (raising its error, if any)."""
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def _write_block(self, a: int, b: int, block: dict[str, np.ndarray]) -> None:
        sep = separation_arrays(block["p"])
        with self._guard():
            for name, var in self._vars.items():
                var.put(a, b, block[name])
            for name, var in self._sep.items():
                var.put(a, b, sep[name])
        self._cache.drop()
        closest = Closest.of(self._t[a:b], sep["min_separation"], sep["closest_pair"])
        self._closest = self._closest.closer(closest)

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
            FAILED_FILES.append(self._file)  # never finalised: see hdf5_failed()
            self._atomic.discard()
            raise OutputError(self.path.parent, hdf5_reason(exc)) from None

    def close(self, attrs: dict[str, object], extra: dict[str, tuple] | None = None) -> Path:
        """Write the last samples, ``attrs`` and the ``extra`` variables (``name -> (dims,
        values, attrs)``, e.g. the per-link network statistics; a new dimension is made
        from its first variable's size), close the file and move it into place."""
        self.flush()
        self._wait()
        with self._guard():
            stored = cf.file_attrs({**attrs, **self._closest.attrs()}, self._record_timing)
            for key, value in stored.items():
                self._file.attrs[key] = value
            for name, (dims, values, var_attrs) in (extra or {}).items():
                values = np.asarray(values)
                for d, size in zip(dims, values.shape):
                    if d not in self._file.dimensions:
                        self._file.dimensions[d] = size
                packed = _ZLIB if values.ndim and values.dtype.kind in "fiub" else {}
                var = self._file.create_variable(name, dims, data=values, **packed)
                var.attrs.update(var_attrs)
            self._file.close()
        self._cache.close()
        try:
            return self._atomic.commit()
        except OSError as exc:
            raise OutputError(self.path.parent, reason(exc)) from None

    def dataset(self, path: Path) -> xr.Dataset:
        """The closed stream's file ``path`` (:meth:`close`), opened lazily, with the
        variables it kept (:data:`KEPT`) in memory: the same numbers as the file's."""
        ds = xr.open_dataset(path, engine="h5netcdf", decode_times=False)
        for name, whole in self._kept.items():
            ds[name] = ds[name].copy(data=whole)
        return ds

    def abort(self) -> None:
        """Remove the file (a stream whose write failed is not closed: see ``_guard``)."""
        try:
            self._wait()
        except BaseException:  # the stream is being discarded: its last error is moot
            pass
        try:
            if not self._failed:
                self._file.close()
        except (OSError, RuntimeError):
            pass
        finally:
            self._cache.close()
            self._atomic.discard()
