"""The campaign tests' parts: real ``LocalCluster``s on loopback (no dashboard), and a
RotorPy scenario whose vehicle is a parameter file beside it."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from formflight.plants.vehicle import named_params
from tests.malformed import write_doc

ROOT = Path(__file__).resolve().parents[1]


def loopback_cluster(workers: int = 2, processes: bool = True) -> Any:
    """``workers`` of one thread each on 127.0.0.1 (processes under nannies, or threads of
    this process with ``processes=False``), the scheduler's health routes on a free port."""
    from dask.distributed import LocalCluster

    where = {"host": "127.0.0.1"} if processes else {}  # threads talk in-process
    return LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=processes,
        dashboard_address=None,
        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
        **where,
    )


def vehicle_file(tmp: Path, mass: float) -> None:
    """``tmp/quad.toml``: the Crazyflie's parameters with ``mass`` (kg)."""
    params = named_params("crazyflie")
    params = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in params.items()}
    params["rotor_pos"] = {k: np.asarray(v).tolist() for k, v in params["rotor_pos"].items()}
    params["mass"] = mass
    write_doc(tmp, "quad.toml", params)


def crazyflies(tmp: Path) -> dict[str, Any]:
    """The crazyflie example cut to two drones and 0.5 s, its vehicle ``quad.toml``."""
    doc = copy.deepcopy(tomllib.loads((ROOT / "examples" / "crazyflie.toml").read_text()))
    doc["simulation"]["duration"] = 0.5
    doc["graph"]["edges"] = [[0, 1], [1, 2]]
    doc["formation"] = {"offsets": [[0.0, 0.0, 0.0], [-0.5, -0.5, -0.1]]}
    doc["drones"]["count"] = 2
    doc["drones"]["p_init"] = [[0.0, -0.3, 0.2], [0.0, 0.3, 0.2]]
    doc["plant"]["physics_step"] = 0.005
    doc["plant"]["vehicle"] = "quad.toml"
    doc["plant"].pop("wind", None)
    doc.pop("safety", None)
    return doc


def vehicle_scenario(tmp: Path) -> Path:
    """:func:`crazyflies` written to ``tmp/cf.toml`` beside its ``quad.toml``."""
    vehicle_file(tmp, 0.03)
    return write_doc(tmp, "cf.toml", crazyflies(tmp))
