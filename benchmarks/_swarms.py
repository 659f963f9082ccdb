"""Large random swarms for the scale benchmarks (not part of the library API)."""

from __future__ import annotations

import numpy as np

from formflight.core.graph import Graph
from formflight.core.leader import paper_leader
from formflight.core.plant import Plant
from formflight.scenario.model import Gains, Scenario, SimulationSettings


def random_sparse_swarm(n: int, seed: int = 0, **settings: object) -> Scenario:
    """``n`` drones on a random sparse digraph following the paper's leader.

    Drone ``i`` hears one or two random earlier drones (drones 1..max(1, n/100) hear the
    leader), so Assumption 1 holds, ``H`` is triangular with ``min Re eig(H) = 1`` and
    the mean in-degree is about 2. Formation: a square grid with 5 m spacing; random
    per-drone uncertainties ``dE, dGamma`` in ``[0, 2] I3``.
    """
    rng = np.random.default_rng(seed)
    hear = max(1, n // 100)
    i = np.arange(1, n + 1)
    first = np.where(i <= hear, 0, 1 + (rng.random(n) * (i - 1)).astype(np.int64))
    second = 1 + (rng.random(n) * (i - 1)).astype(np.int64)
    two = (i > hear) & (i > 2) & (rng.random(n) < 0.5) & (second != first)
    src = np.concatenate([first, second[two]])
    dst = np.concatenate([i, i[two]])
    graph = Graph.from_arrays(n, src, dst, 1.0)
    side = int(np.ceil(np.sqrt(n)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
    formation = np.column_stack([5.0 * grid, np.zeros(n)])
    unc = rng.uniform(0, 2, n)[:, None, None] * np.eye(3)
    plant = Plant(-2.0 * np.eye(3), np.eye(3), unc, rng.uniform(0, 2, n)[:, None, None] * np.eye(3))
    return Scenario(
        leader=paper_leader(0.3),
        graph=graph,
        formation=formation,
        plant=plant,
        p_init=formation + rng.uniform(-5, 5, (n, 3)),
        v_init=np.zeros((n, 3)),
        gains=Gains.of(n, 1.0, 2.0, 1.0),
        simulation=SimulationSettings(**settings),  # type: ignore[arg-type]
        name=f"random sparse swarm, N = {n}",
    )
