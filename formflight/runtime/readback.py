"""A distributed run's logs read back: every node's records (:mod:`~formflight.runtime.records`)
into the arrays of the whole run, the ticks a running drone skipped, the receipts and
metadata of each node's incarnations."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..scenario.model import Scenario
from .events import SwarmError
from .lockstep import Incarnation, Timing
from .records import (
    LEADER_DTYPE,
    RECEIPT_DTYPE,
    read_records,
    scenario_drone_dtype,
    scenario_plant_dtype,
)
from .spec import RunSpec


@dataclass
class Logs:
    """The logs of every node of a run, read back (``T`` ticks, ``N`` drones)."""

    #: ``x`` (T, N, 6), ``u`` (T, N, 3), ``applied`` (T, N) from the plant, ``alpha``
    #: (T, N, phi) and ``phat`` (T, N, 3) from the drones (NaN where a drone was down; the
    #: values it held where it skipped a tick), ``skipped`` (T, N) those skipped ticks,
    #: ``plant`` the plant's records
    arrays: dict[str, np.ndarray]
    timing: Timing
    recv: dict[str, np.ndarray]  # "<node>.<incarnation>" -> its receipts
    meta: dict[str, dict[str, Any]]  # "<node>.<incarnation>" -> its metadata file
    leader: np.ndarray  # the leader's records
    refreshes: int  # drone ticks with a gain refresh, over every incarnation


def read_json(path: Path) -> dict[str, Any]:
    """A node's metadata file (``{}`` if it is missing or damaged)."""
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, ValueError):
        return {}


def gather(sc: Scenario, run_dir: Path, spec: RunSpec) -> Logs:
    """The logs of the whole run from the children's files, and which inputs they used."""
    n, phi = sc.n_drones, sc.phi
    T = spec.n_ticks + 1
    plant = read_records(run_dir / "plant.0.ticks", scenario_plant_dtype(sc))
    if plant.size < T or not np.array_equal(plant["tick"][:T], np.arange(T)):
        raise SwarmError(f"the plant logged {plant.size} of {T} ticks; the run did not complete")
    plant = plant[:T]
    alpha = np.full((T, n, phi), np.nan)
    phat = np.full((T, n, 3), np.nan)
    drones: dict[int, list[Incarnation]] = {}
    recv: dict[str, np.ndarray] = {}
    meta: dict[str, dict[str, Any]] = {}
    refreshes = 0
    for i in range(1, n + 1):
        dtype = scenario_drone_dtype(sc, i)
        incs = []
        m = 0
        while (run_dir / f"drone-{i}.{m}.ticks").exists():
            stem = f"drone-{i}.{m}"
            recs = read_records(run_dir / f"{stem}.ticks", dtype)
            recs = recs[recs["tick"] < T]
            if recs.size:
                incs.append(Incarnation(int(recs["tick"][0]), recs))
                alpha[recs["tick"], i - 1] = recs["alpha"]
                phat[recs["tick"], i - 1] = recs["phat"]
            recv[stem] = read_records(run_dir / f"{stem}.recv", RECEIPT_DTYPE)
            meta[stem] = read_json(run_dir / f"{stem}.json")
            refreshes += int(meta[stem].get("refreshes", 0))
            m += 1
        drones[i] = incs
    recv["plant.0"] = read_records(run_dir / "plant.0.recv", RECEIPT_DTYPE)
    meta["plant.0"] = read_json(run_dir / "plant.0.json")
    meta["leader.0"] = read_json(run_dir / "leader.0.json")
    leader = read_records(run_dir / "leader.0.ticks", LEADER_DTYPE)
    timing = Timing(drones, plant["applied"])
    skipped = skipped_ticks(timing, T, n)
    arrays = {
        "x": plant["x"],
        "u": plant["u"],
        "applied": plant["applied"],
        "alpha": hold_skipped(alpha, skipped),
        "phat": hold_skipped(phat, skipped),
        "skipped": skipped,
        "plant": plant,
    }
    return Logs(arrays, timing, recv, meta, leader, refreshes)


def skipped_ticks(timing: Timing, T: int, n: int) -> np.ndarray:
    """(T, n): the ticks a running drone jumped over (between two ticks of one process
    lifetime); not the ticks before, between or after its lifetimes (it was down)."""
    mask = np.zeros((T, n), dtype=bool)
    for i, incs in timing.drones.items():
        for inc in incs:
            tk = inc.ticks["tick"]
            tk = tk[tk < T]
            for a, b in zip(tk[:-1], tk[1:]):
                mask[a + 1 : b, i - 1] = True
    return mask


def hold_skipped(values: np.ndarray, skipped: np.ndarray) -> np.ndarray:
    """``values`` (T, n, ...) with each skipped tick given what the drone held then: its
    value before the next tick it ran (a drone's state does not move between its ticks)."""
    out = values.copy()
    for k in np.flatnonzero(skipped.any(axis=1))[::-1]:  # backwards: runs of skipped ticks
        m = skipped[k]
        out[k, m] = out[k + 1, m]
    return out


# ---------------------------------------------------------------------------------------
# The dataset
