"""Random valid scenarios for property tests: rooted graphs, Remark-1 leaders, uncertainties."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import scipy.linalg

from formflight.core.graph import Graph
from formflight.core.leader import Leader
from formflight.core.plant import Plant
from formflight.scenario.model import Gains, Scenario, SimulationSettings


def random_stabilisable(rng: np.random.Generator, M: int, n: int, m: int) -> tuple[np.ndarray, ...]:
    """``M`` random Riccati equations ``(A, B, Q, R)`` of order ``n`` with ``m`` inputs
    (stabilisable almost surely), ``Q > 0``, ``R = r I``."""
    A = rng.normal(size=(M, n, n))
    B = rng.normal(size=(M, n, m))
    Q = np.eye(n) + 0.1 * np.einsum("kij,klj->kil", *(2 * [rng.normal(size=(M, n, n))]))
    R = np.eye(m) * rng.uniform(0.5, 2.0)
    return A, B, Q, np.broadcast_to(R, (M, m, m))


def random_graph(rng: np.random.Generator, n: int, extra: int | None = None) -> Graph:
    """A random spanning tree rooted at the leader plus ``extra`` random edges."""
    A = np.zeros((n + 1, n + 1))
    order = rng.permutation(n) + 1
    reached = [0]
    for i in order:
        A[i, rng.choice(reached)] = rng.uniform(0.5, 2.0)
        reached.append(int(i))
    for _ in range(n if extra is None else extra):
        i, j = int(rng.integers(1, n + 1)), int(rng.integers(0, n + 1))
        if i != j:
            A[i, j] = rng.uniform(0.5, 2.0)
    return Graph(A)


def random_leader(rng: np.random.Generator) -> Leader:
    """A polynomial of degree 0..2 plus 0..2 sinusoids, per axis."""
    blocks, W_cols, r0 = [], [], []
    deg = int(rng.integers(0, 3))
    if deg >= 0:
        blocks.append(np.eye(deg + 1, k=1))
        W_cols.append(rng.normal(size=(3, deg + 1)) * np.array([1.0] + [1.0] * deg))
        r0.append(np.eye(deg + 1)[0] * 0 + rng.normal(size=deg + 1))
    for _ in range(int(rng.integers(0, 3))):
        w = rng.uniform(0.1, 0.8)
        blocks.append(np.array([[0.0, 1.0], [-(w**2), 0.0]]))
        W_cols.append(np.column_stack([rng.normal(size=3), np.zeros(3)]))
        r0.append(rng.normal(size=2))
    return Leader(scipy.linalg.block_diag(*blocks), np.hstack(W_cols), np.concatenate(r0))


def random_scenario(seed: int, n: int = 4, duration: float = 2.0, **settings) -> Scenario:
    """A random scenario whose theory conditions hold (kappa >= 1/2, mu_z > 1/min Re eig H)."""
    rng = np.random.default_rng(seed)
    graph = random_graph(rng, n)
    leader = random_leader(rng)
    e = -rng.uniform(0.5, 3.0, size=n)
    g = rng.uniform(0.5, 2.0, size=n)
    isotropic = bool(rng.integers(0, 2))
    if isotropic:
        E_nom, G_nom = e[:, None, None] * np.eye(3), g[:, None, None] * np.eye(3)
    else:
        E_nom = e[:, None, None] * np.eye(3) + 0.2 * rng.normal(size=(n, 3, 3))
        G_nom = g[:, None, None] * np.eye(3) + 0.1 * rng.normal(size=(n, 3, 3))
    plant = Plant(
        E_nom,
        G_nom,
        0.2 * rng.normal(size=(n, 3, 3)),
        0.1 * rng.uniform(size=n)[:, None, None] * np.eye(3),
    )
    mu_z = 1.5 / graph.min_re_eig_H
    return Scenario(
        leader=leader,
        graph=graph,
        formation=rng.normal(scale=3.0, size=(n, 3)),
        plant=plant,
        p_init=rng.normal(scale=3.0, size=(n, 3)),
        v_init=rng.normal(size=(n, 3)),
        gains=Gains.of(n, rng.uniform(0.5, 2.0), mu_z, rng.uniform(0.5, 2.0, size=n)),
        simulation=SimulationSettings(duration=duration, sample_interval=0.05, **settings),
        name=f"random {seed}",
    )


def with_random_show(sc: Scenario, seed: int, feedforward: str = "slot") -> Scenario:
    """``sc`` flying a random show: two more random shapes, moving from 0.2 s over 0.4 s
    and from 0.7 s over 0.4 s, the slots handed out in a random order."""
    from formflight.shows.plan import ShowPlan

    rng = np.random.default_rng(seed)
    n = sc.n_drones
    shapes = np.concatenate([sc.formation[None], rng.normal(scale=3.0, size=(2, n, 3))])
    assignment = np.stack([np.arange(n), rng.permutation(n), rng.permutation(n)])
    plan = ShowPlan(
        shapes, assignment, np.array([0.2, 0.7]), np.array([0.4, 0.4]), "index", feedforward
    )
    return replace(sc, show=plan)
