"""What both swarm engines share: the drones' gains backend, their neighbour lists, the
first internal models, and the continuous loop's state layout, start and fixed data.

The continuous engine (:mod:`engines.continuous`), its Jacobian (:mod:`engines.jacobian`)
and the sampled engine's tick (:mod:`engines.ticks`) build on these; neither engine
imports the other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.internal_model import slot_start
from ..errors import RiccatiError, SimulationError
from ..gains import GainSolver, RiccatiMethod, solver_for
from ..kernels import ContinuousLoop, Neighbours
from ..scenario.model import Scenario


def riccati_failed(exc: RiccatiError, t: float) -> SimulationError:
    """The simulation error of a Riccati equation not solved at time ``t`` (s), naming the
    first drone it failed for."""
    drone = int(exc.index[0]) + 1 if exc.index else None  # the gains' drone index
    return SimulationError(str(exc), time=t, drone=drone)


@dataclass(frozen=True)
class StateLayout:
    """Slices of the flat ODE state for ``N`` drones, a ``q``-state leader and degree ``phi``."""

    n: int
    q: int
    phi: int

    @property
    def sizes(self) -> tuple[int, ...]:
        n, phi = self.n, self.phi
        return (self.q, 3 * n, 3 * n, n * phi, n * phi * 3, n * 3 * (phi + 1))

    @property
    def size(self) -> int:
        return sum(self.sizes)

    def split(self, y: np.ndarray) -> tuple[np.ndarray, ...]:
        """Views ``r0 (..., q), p, v (..., N, 3), alpha (..., N, phi), zeta (..., N, phi, 3),
        z (..., N, 3, phi+1)`` of ``y (..., size)``."""
        n, phi = self.n, self.phi
        edges = np.cumsum((0, *self.sizes))
        parts = [y[..., a:b] for a, b in zip(edges[:-1], edges[1:])]
        lead = y.shape[:-1]
        return (
            parts[0],
            parts[1].reshape(*lead, n, 3),
            parts[2].reshape(*lead, n, 3),
            parts[3].reshape(*lead, n, phi),
            parts[4].reshape(*lead, n, phi, 3),
            parts[5].reshape(*lead, n, 3, phi + 1),
        )

    def join(self, *parts: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(x).reshape(-1) for x in parts])


def initial_state(scenario: Scenario, gains: GainSolver | None = None) -> np.ndarray:
    """Flat initial state: leader ``r0(0)``, drones where given, observers at zero, the
    internal models at zero or (``simulation.model_start = "slot"``, from the first
    ``gains``) at :func:`model_start`'s."""
    lay = layout(scenario)
    n, phi = lay.n, lay.phi
    z0 = np.zeros((n, 3, phi + 1))
    if scenario.simulation.model_start == "slot":
        if gains is None:
            gains = gain_solver(scenario)
        z0 = model_start(scenario, gains(np.zeros((n, phi)))[1])
    return lay.join(
        scenario.leader.r0,
        scenario.p_init,
        scenario.v_init,
        np.zeros((n, phi)),
        np.zeros((n, phi, 3)),
        z0,
    )


def model_start(scenario: Scenario, K: np.ndarray) -> np.ndarray:
    """(N, 3, phi+1): every drone's internal model at the start for ``model_start =
    "slot"`` from its first gains ``K`` (N, 3, n) (:func:`core.internal_model.slot_start`:
    the law's first command pulls the drone toward its slot, not the origin)."""
    try:
        return slot_start(K, scenario.formation)
    except np.linalg.LinAlgError:
        m = (K.shape[-1] - 6) // 3
        worst = np.linalg.cond(K[:, :, 6::m][:, :, :3])
        raise SimulationError(
            'simulation.model_start = "slot": the first gains give no constant internal-model '
            'mode to start from (singular); use model_start = "zero"',
            time=0.0,
            drone=int(np.argmax(~np.isfinite(worst) | (worst > 1e15))) + 1,
        ) from None


def layout(scenario: Scenario) -> StateLayout:
    """The ODE state's layout for ``scenario``."""
    return StateLayout(scenario.n_drones, scenario.leader.q, scenario.phi)


def gain_solver(scenario: Scenario, riccati: RiccatiMethod | None = None) -> GainSolver:
    """The drones' gains backend: ``riccati`` or else the scenario's ``simulation.riccati``."""
    plant = scenario.plant
    return solver_for(
        plant.E_nom, plant.Gamma_nom, scenario.gains.kappa, riccati or scenario.simulation.riccati
    )


def continuous_loop(
    scenario: Scenario,
    internal_model: bool = True,
    pf: np.ndarray | None = None,
    limits: bool = True,
) -> ContinuousLoop:
    """The fixed data of :func:`kernels.swarm_rhs` for ``scenario``; ``pf`` (N, 3): the
    offsets array it reads (default: a copy of the formation); ``limits=False``: the
    actuator limits left out (a show's right-hand side applies them to the command with
    its feedforward, :func:`engines.show.moving_rhs`)."""
    lay = layout(scenario)
    f64 = np.ascontiguousarray
    act = scenario.actuation
    unlimited = act.u_max is None or not limits
    u_max = np.full(lay.n, np.inf) if unlimited else f64(act.u_max, dtype=float)
    return ContinuousLoop(
        lay.n,
        lay.q,
        lay.phi,
        f64(scenario.leader.S0, dtype=float),
        f64(scenario.leader.W0, dtype=float),
        f64(scenario.leader.alpha0, dtype=float),
        neighbours(scenario),
        f64(scenario.plant.E, dtype=float),
        f64(scenario.plant.Gamma, dtype=float),
        np.array(scenario.formation, dtype=float) if pf is None else pf,
        f64(scenario.gains.mu_alpha, dtype=float),
        f64(scenario.gains.mu_zeta, dtype=float),
        not internal_model,
        u_max.copy(),
        act.kind == "axis",
        act.anti_windup == "conditional",
    )


def neighbours(scenario: Scenario) -> Neighbours:
    """The drones' in-neighbours and leader weights as the kernels take them."""
    graph = scenario.graph
    return Neighbours(
        *graph.in_neighbour_csr, np.ascontiguousarray(graph.leader_weights, dtype=float)
    )
