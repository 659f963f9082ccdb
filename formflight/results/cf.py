"""What makes a result file self-describing under the CF-1.10 conventions.

The one owner of a result file's conventions (``docs/results.md``): the global attributes
(:func:`provenance`: ``Conventions``, ``history``, ``source``, ``references``,
``date_created``), the attributes of the coordinates (:func:`coordinate_attrs`), the
description of the run as variables (:func:`static_variables`: graph, formation, nominal
model and true uncertainty), how variables are stored (:func:`encoding`, zlib level
:data:`COMPLEVEL` with shuffle) and what a file leaves out unless asked
(:func:`file_attrs`: the wall time).

Time is elapsed time: the coordinate ``time`` is in seconds from the start of the flight
(:data:`TIME_UNITS`, ``"s"``), so a plain ``xarray.open_dataset(path)`` gives floats and
``ds.e.sel(time=50.0, method="nearest")`` works. A flight has no date, so the coordinate is
not a CF *time coordinate* (one with ``units = "X since DATE"``, ``standard_name = "time"``
or ``axis = "T"``, CF-1.10 section 4.4, which readers decode to dates): it is a coordinate
of a duration, which CF allows with any time unit. Files before this change say
``"seconds since 1970-01-01 00:00:00"`` (:data:`LEGACY_TIME_UNITS`, a placeholder date);
:func:`formflight.results.output.load_dataset` reads both as seconds.

Two identical runs give byte-identical files: nothing in a file depends on the run's
wall clock but ``date_created`` and the prefix of ``history``, which are the time of
``$SOURCE_DATE_EPOCH`` (the reproducible-builds convention) when it is set, else the
current time (UTC, whole seconds).
"""

from __future__ import annotations

import json
import os
import shlex
import sys
from collections.abc import Mapping
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..version import __version__

if TYPE_CHECKING:
    import xarray as xr

    from ..scenario.model import Scenario

CONVENTIONS = "CF-1.10"
#: The paper the law is from (the files' ``references``).
REFERENCES = (
    "Gao, Li & Cai, Fully Distributed Robust Formation Flying Control of Drones Swarm "
    "Based on Minimal Virtual Leader Information, Drones 2022, 6(10), 266, "
    "doi:10.3390/drones6100266"
)
#: The units of the time coordinate: seconds from the start of the flight (a duration).
TIME_UNITS = "s"
#: The time units of files written before time became elapsed seconds (placeholder date).
LEGACY_TIME_UNITS = "seconds since 1970-01-01 00:00:00"
#: zlib level of every data variable (with the shuffle filter).
COMPLEVEL = 4
#: Largest dataset (its variables' bytes before compression) stored compressed. Larger
#: ones are stored plain: many drones' float64 trajectories shrink by only 10-20 % while
#: deflate runs at about 45 MB/s (a third of a 1,000-drone sampled run's time; 0.3 s of a
#: 10,000-drone 1 s run's 17 MB, at its close, for 12 %); small datasets compress well
#: (the paper's: 1.02 MB against 1.65 MB) and cheaply (at most ~0.1 s).
COMPRESS_MAX_BYTES = 4 * 2**20


def compressed(data_bytes: int) -> bool:
    """Whether a dataset of ``data_bytes`` (before compression) is stored compressed."""
    return data_bytes <= COMPRESS_MAX_BYTES


#: Global attributes that differ between identical runs; left out of a file unless
#: ``simulation.record_timing`` (they stay on the dataset in memory, for the summary).
TIMING_ATTRS = ("wall_time_s",)
#: Packages whose versions a file's ``source`` names.
_PACKAGES = ("numpy", "scipy", "numba", "xarray", "h5netcdf", "h5py")


def timestamp() -> datetime:
    """The time a file is stamped with: ``$SOURCE_DATE_EPOCH`` when set, else now (UTC)."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if epoch:
        try:
            return datetime.fromtimestamp(int(epoch), UTC)
        except (ValueError, OverflowError, OSError):
            pass  # not a whole number of seconds: ignored, as reproducible builds do
    return datetime.now(UTC).replace(microsecond=0)


def command_line() -> str | None:
    """``formflight ARGS`` when this process is the command line, else None."""
    argv = sys.argv
    if not argv or not argv[0]:
        return None
    first = Path(argv[0])
    if first.name == "formflight" or first.parts[-2:] == ("formflight", "__main__.py"):
        return shlex.join(["formflight", *argv[1:]])
    return None


def source() -> str:
    """formflight's version and those of the packages that made the numbers and the file."""
    versions = []
    for name in _PACKAGES:
        try:
            versions.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            continue
    return f"formflight {__version__} ({', '.join(versions)})"


def provenance(call: str) -> dict[str, str]:
    """The CF global attributes that say where a file comes from.

    ``history``: the time stamp and the command line that made the file, or, from the
    Python API, ``call`` (e.g. ``formflight.engines.simulate(<scenario 'x'>)``).
    """
    stamp = timestamp().strftime("%Y-%m-%dT%H:%M:%SZ")
    return {
        "Conventions": CONVENTIONS,
        "history": f"{stamp} {command_line() or call}",
        "source": source(),
        "references": REFERENCES,
        "date_created": stamp,
        "institution": "formflight (open-source software)",
    }


def coordinate_attrs() -> dict[str, dict[str, str]]:
    """name -> attributes of every coordinate a result may have."""
    return {
        "time": {
            "long_name": "time since the start of the flight",
            "units": TIME_UNITS,
            "comment": "elapsed seconds: t = 0 is the start of the flight, which has no date",
        },
        "drone": {"long_name": "drone number (graph node; 0 is the virtual leader)"},
        "axis": {"long_name": "world axis (x, y, z; z up)"},
        "axis2": {"long_name": "column of a 3 x 3 matrix (x, y, z)"},
        "coef": {"long_name": "index k of the coefficient a_k of the minimal polynomial"},
        "state": {"long_name": "index of a component of the internal model's state z_i"},
        "edge": {"long_name": "edge of the communication graph"},
        "pair": {"long_name": "member of the closest pair"},
        "angle": {"long_name": "Euler angle (roll, pitch, yaw; xyz)"},
        "rotor": {"long_name": "rotor number"},
    }


def elapsed_time(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` (read with ``decode_times=False``) with the time coordinate's attributes of
    this version: a file written before time became elapsed seconds
    (:data:`LEGACY_TIME_UNITS`) holds the same numbers under a placeholder date."""
    if "time" in ds.coords and ds["time"].attrs.get("units") == LEGACY_TIME_UNITS:
        ds["time"].attrs = coordinate_attrs()["time"]
    return ds


def coef_units(phi: int, base: str = "") -> str:
    """The units of coefficients 1..phi of a polynomial in ``s`` times ``base``, comma
    separated: ``s-1, s-2, ...`` (``base="m"``: ``m, m s-1, ...`` for derivatives)."""
    if base:
        return ", ".join(base if k == 0 else f"{base} s-{k}" for k in range(phi))
    return ", ".join(f"s-{k}" for k in range(1, phi + 1))


def static_variables(scenario: Scenario) -> dict[str, tuple[tuple[str, ...], Any, dict[str, Any]]]:
    """The run's structure as variables (name -> dims, values, attributes): the graph as
    an edge list, the formation, the nominal model and the true uncertainty."""
    g = scenario.graph  # edges sorted by receiver, then sender (Graph.edges' order)
    src, dst = g.src, g.dst
    matrix = ("drone", "axis", "axis2")
    plant = scenario.plant
    return {
        "edge_source": (
            ("edge",),
            src.astype(np.int32),
            {"long_name": "sending node of the edge (0: the virtual leader)", "units": "1"},
        ),
        "edge_target": (
            ("edge",),
            dst.astype(np.int32),
            {"long_name": "receiving drone of the edge", "units": "1"},
        ),
        "edge_weight": (
            ("edge",),
            np.asarray(g.weight),
            {"long_name": "weight a_ij of the edge j -> i", "units": "1"},
        ),
        "leader_weight": (
            ("drone",),
            np.asarray(scenario.graph.leader_weights),
            {"long_name": "weight a_i0 of the leader's edge to the drone (0: none)", "units": "1"},
        ),
        "formation_offset": (
            ("drone", "axis"),
            np.asarray(scenario.formation),
            {"long_name": "formation offset p_fi from the leader", "units": "m"},
        ),
        "E_nom": (
            matrix,
            plant.E_nom,
            {"long_name": "nominal damping matrix E_i^o (row axis, column axis2)", "units": "s-1"},
        ),
        "Gamma_nom": (
            matrix,
            plant.Gamma_nom,
            {"long_name": "nominal input gain Gamma_i^o (row axis, column axis2)", "units": "1"},
        ),
        "dE": (
            matrix,
            plant.dE,
            {"long_name": "true uncertainty of the damping, E_i - E_i^o", "units": "s-1"},
        ),
        "dGamma": (
            matrix,
            plant.dGamma,
            {"long_name": "true uncertainty of the input gain, Gamma_i - Gamma_i^o", "units": "1"},
        ),
        "alpha0": (
            ("coef",),
            np.asarray(scenario.leader.alpha0),
            {
                "long_name": "the leader's minimal polynomial s^phi + a_1 s^(phi-1) + ... + a_phi",
                "units": "1",
                "coef_units": coef_units(scenario.phi),
                "comment": "coefficient a_k (coef = k) is in s-k; one variable has one units "
                "attribute, so units is 1 and coef_units lists each coefficient's",
            },
        ),
    }


def encoding(ds: xr.Dataset) -> dict[str, dict[str, Any]]:
    """How :func:`formflight.results.output.OutputDir.write_dataset` stores each variable:
    coordinates without ``_FillValue`` (CF), numeric data compressed (zlib, shuffle) unless
    the dataset is larger than :data:`COMPRESS_MAX_BYTES`."""
    out: dict[str, dict[str, Any]] = {}
    pack = compressed(int(ds.nbytes))
    for name, var in ds.variables.items():
        enc: dict[str, Any] = {}
        if name in ds.coords:
            enc["_FillValue"] = None
        elif pack and var.ndim and var.dtype.kind in "fiub":
            enc.update(zlib=True, complevel=COMPLEVEL, shuffle=True)
        out[str(name)] = enc
    return out


def file_attrs(attrs: Mapping[str, Any], record_timing: bool) -> dict[str, Any]:
    """The global attributes a file stores: ``attrs`` without :data:`TIMING_ATTRS`
    unless ``record_timing``."""
    return {k: v for k, v in attrs.items() if record_timing or k not in TIMING_ATTRS}


def records_timing(attrs: Mapping[str, Any]) -> bool:
    """Whether the run whose global attributes are ``attrs`` asked to store its wall time
    (``simulation.record_timing`` of the stored scenario)."""
    text = attrs.get("scenario")
    if not isinstance(text, str):
        return True  # not a run's dataset (a campaign's): stored as given
    settings = json.loads(text).get("simulation", {})
    return bool(settings.get("record_timing", False))
