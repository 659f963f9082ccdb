"""The binary logs of a distributed run: one fixed-size record per tick, and the receipts.

Every node appends one record per tick to its log before it sends anything (one ``write``
system call, :class:`FileSink`), and the messages it accepted tick by tick (``RECEIPT``
records), so a killed process loses nothing it did. Lockstep runs keep the same records in
memory (:class:`MemorySink`). The launcher reads the files back with :func:`read_records`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from .netlayer import in_neighbours

if TYPE_CHECKING:
    from ..scenario.model import Scenario

#: One accepted message: kind, claimed sender, subject, seq, sender's stamp, arrival (s).
RECEIPT_DTYPE = np.dtype(
    [
        ("kind", "u1"),
        ("sender", "u2"),
        ("subject", "u2"),
        ("seq", "i8"),
        ("stamp", "f8"),
        ("arrival", "f8"),
    ]
)
#: One leader tick: the seq, wall clock at sending, lateness (s), whether it was sent (the
#: ``[network]`` send rate and dropouts may keep it back).
LEADER_DTYPE = np.dtype([("seq", "i8"), ("wall", "f8"), ("late", "f8"), ("sent", "?")])
#: ``sent`` bits of a drone tick: the message for ``t_{k+1}`` went out; (at tick 0, with a
#: ``[network]`` table) the one for ``t_0`` too.
SENT_NEXT, SENT_FIRST = 1, 2


#: What a drone with the safety filter adds to its tick record (:mod:`.sensing`).
SAFETY_FIELDS: list[tuple[Any, ...]] = [
    ("u_law", "f8", (3,)),  # the law's command, m/s^2 (``u``: the filtered one sent)
    ("sensed_seq", "i8"),  # seq of the sensed message used; -1: none for this tick
    ("filter_status", "i1"),  # safety.barrier.KEPT, CHANGED, FALLBACK or PULLED
    ("filter_change", "f8"),  # |u - u_law| m/s^2
    ("filter_missed", "?"),  # braked: the state or sensed message of the tick was missing
    ("model_miss", "f8"),  # the fitted model's largest miss so far, m/s^2
]


def drone_dtype(n_neighbours: int, phi: int, safety: bool = False) -> np.dtype:
    """One drone tick: when, which inputs (by sequence number), and the values
    (``safety``: and what its safety filter did, :data:`SAFETY_FIELDS`)."""
    fields: list[tuple[Any, ...]] = [
        ("tick", "i8"),
        ("wall", "f8"),  # wall clock at the start of the tick
        ("late", "f8"),  # start minus scheduled start (s)
        ("busy", "f8"),  # time from start to the record (s)
        ("elapsed", "i8"),  # periods since this drone's previous tick (>1: ticks skipped)
        ("state_seq", "i8"),
        ("nb_seq", "i8", (n_neighbours,)),  # -1: never heard
        ("leader_seq", "i8"),  # -1: never heard or does not hear the leader
        ("stale", "?", (n_neighbours + 1,)),  # neighbours, then the leader
        ("refreshed", "?"),
        ("sent", "u1"),  # SENT_NEXT | SENT_FIRST: which graph messages went out
        ("alpha", "f8", (phi,)),  # alpha_i(t_k), before the tick
        ("phat", "f8", (3,)),  # phat_i(t_k), before the tick
        ("u", "f8", (3,)),
        ("p", "f8", (3,)),
        ("v", "f8", (3,)),
    ]
    return np.dtype(fields + (SAFETY_FIELDS if safety else []))


def scenario_drone_dtype(scenario: Scenario, index: int) -> np.dtype:
    """:func:`drone_dtype` of drone ``index`` (1-based) of ``scenario``."""
    n = len(in_neighbours(scenario, index))
    return drone_dtype(n, scenario.phi, scenario.safety.filter is not None)


def plant_dtype(n: int, rotors: int = 0) -> np.dtype:
    """One plant tick of ``n`` drones: the states at ``t_k``, the controls applied, the
    actuator limits met; with ``rotors > 0`` (RotorPy vehicles of that many rotors) also
    the vehicle states at ``t_k`` the results keep (:data:`results.dataset.PLANT_VARIABLES`)."""
    fields: list[tuple[Any, ...]] = [
        ("tick", "i8"),
        ("wall", "f8"),
        ("late", "f8"),
        ("x", "f8", (n, 6)),  # x_i(t_k)
        ("u", "f8", (n, 3)),  # received on [t_k, t_{k+1}) (before the actuator limits)
        ("applied", "i8", (n,)),  # seq of the control applied; -1: none (zero command)
        ("clipped", "?", (n,)),  # the command met an actuator limit on [t_{k-1}, t_k)
        ("saturation", "f8", (n,)),  # fraction of the plant's steps at a limit, up to t_k
    ]
    if rotors > 0:
        fields += [
            ("attitude", "f8", (n, 3)),  # roll, pitch, yaw (rad; xyz Euler)
            ("rotor_speeds", "f8", (n, rotors)),  # rad/s
            ("thrust", "f8", (n,)),  # N
            ("wind", "f8", (n, 3)),  # m/s
        ]
    return np.dtype(fields)


def vehicle_rotors(scenario: Scenario) -> int:
    """Rotors of the scenario's RotorPy vehicles; 0 for the double integrators."""
    return 0 if scenario.vehicle is None else int(scenario.vehicle.params["num_rotors"])


def scenario_plant_dtype(scenario: Scenario) -> np.dtype:
    """:func:`plant_dtype` of the scenario's plant."""
    return plant_dtype(scenario.n_drones, vehicle_rotors(scenario))


class Sink(Protocol):
    """Where a node's records go."""

    def write(self, rec: np.ndarray) -> None: ...


class MemorySink:
    """Records kept in memory (lockstep runs)."""

    def __init__(self, dtype: np.dtype) -> None:
        self.dtype = dtype
        self.rows: list[np.ndarray] = []

    def write(self, rec: np.ndarray) -> None:
        self.rows.append(rec.copy())

    def array(self) -> np.ndarray:
        return np.concatenate(self.rows) if self.rows else np.zeros(0, self.dtype)


class FileSink:
    """Records appended to a file with one ``write`` system call each (survives SIGKILL)."""

    def __init__(self, path: Path, dtype: np.dtype) -> None:
        self.dtype = dtype
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)

    def write(self, rec: np.ndarray) -> None:
        os.write(self._fd, rec.tobytes())

    def fileno(self) -> int:
        """The file's descriptor (a compiled node writes its records itself)."""
        return self._fd

    def close(self) -> None:
        os.close(self._fd)


def write_receipts(sink: Sink, rows: list[tuple[int, int, int, int, float, float]]) -> None:
    """Append the receipts ``rows`` (``RECEIPT_DTYPE`` fields) to ``sink``, if there are any."""
    if rows:
        sink.write(np.array(rows, dtype=RECEIPT_DTYPE))


def read_records(path: Path, dtype: np.dtype) -> np.ndarray:
    """The whole records in a :class:`FileSink` file (a torn last record is dropped)."""
    raw = path.read_bytes() if path.exists() else b""
    n = len(raw) // dtype.itemsize
    return np.frombuffer(raw[: n * dtype.itemsize], dtype=dtype).copy()
