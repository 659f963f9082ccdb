"""Small real result files of each kind, made once per test session, for the tests of
``formflight animate`` and ``formflight report``.

Each is written the way the command line writes it: a continuous run serialised whole,
a sampled run streamed to its file sample by sample, a swarm by ``formflight swarm``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from formflight import paper_scenario, simulate
from formflight.engines.sampled import simulate_sampled
from formflight.network.model import NetworkModel, Switching
from formflight.plants.limits import Actuation
from formflight.results.output import OutputDir
from formflight.scenario import load_spec

ROOT = Path(__file__).resolve().parent.parent
KINDS = ("continuous", "network", "saturated", "switching", "swarm")
#: the graph that ``switching`` flies from 1 s on (a chain; the paper's graph before)
CHAIN = ((0, 1, 1.0), (1, 2, 1.0), (2, 3, 1.0), (3, 4, 1.0), (4, 5, 1.0))
_MADE: dict[str, Path] = {}


def result_file(kind: str, tmp_path_factory) -> Path:
    """The result file of ``kind`` (one of :data:`KINDS`), made on first use."""
    if kind not in _MADE:
        _MADE[kind] = _make(kind, tmp_path_factory.mktemp(f"result-{kind}"))
    return _MADE[kind]


def _make(kind: str, folder: Path) -> Path:
    if kind == "continuous":  # 4 s, 201 samples: more than the report's slider frames
        sc = paper_scenario(1).with_settings(duration=4.0, sample_interval=0.02)
        path = folder / "paper.nc"
        OutputDir(folder).write_dataset(path.name, simulate(sc))
        return path
    if kind == "network":  # lossy links (sampled mode, a [network] table)
        sc = load_spec(ROOT / "examples" / "lossy-paper.toml").scenario()
        sc = sc.with_settings(duration=4.0)
        path = folder / "lossy-paper.nc"
        simulate_sampled(sc, stream_to=path)
        return path
    if kind == "saturated":  # sampled mode, drones limited to 40 m/s^2: they saturate early
        sc = paper_scenario(1).with_settings(duration=4.0, mode="sampled", rate_hz=40.0)
        u_max = np.full(sc.n_drones, 40.0)
        sc = replace(sc, actuation=Actuation(u_max, "norm", "conditional"))
        path = folder / "limited.nc"
        simulate_sampled(sc, stream_to=path)
        return path
    if kind == "switching":  # sampled mode, the graph switches to a chain at 1 s
        sc = paper_scenario(1).with_settings(duration=2.0, mode="sampled", rate_hz=100.0)
        switching = Switching("schedule", (CHAIN,), times=(1.0,), order=(0,))
        sc = replace(sc, network=NetworkModel(switching=switching))
        path = folder / "switching.nc"
        simulate_sampled(sc, stream_to=path)
        return path
    if kind == "swarm":  # real node processes over Zenoh on loopback
        cmd = [sys.executable, "-m", "formflight", "swarm", "paper", "--duration", "3"]
        cmd += ["--rate", "50", "--out", str(folder)]
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-3000:]
        return folder / "swarm.nc"
    raise ValueError(f"unknown kind {kind!r}; use one of {', '.join(KINDS)}")
