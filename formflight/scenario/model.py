"""The scenario: everything that defines one flight, immutable and validated on construction.

:func:`paper_scenario` is the paper's Section 5 exactly as section 7 of
``docs/paper-scheme.md`` writes it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from ..core.graph import Graph, paper_graph
from ..core.leader import Leader, paper_leader
from ..core.plant import Plant
from ..errors import ScenarioError

IntegratorMethod = Literal["DOP853", "RK45", "Radau", "BDF", "LSODA"]
INTEGRATORS: tuple[str, ...] = ("DOP853", "RK45", "Radau", "BDF", "LSODA")


def _positive(name: str, value: float, allow_zero: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(name, f"must be a number, got {value!r}") from None
    if not np.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        raise ScenarioError(
            name, f"must be a finite number {'>=' if allow_zero else '>'} 0, got {x:g}"
        )
    return x


@dataclass(frozen=True)
class SimulationSettings:
    """How to integrate: horizon and sampling (s), tolerances, integrator, Riccati path."""

    duration: float = 100.0
    sample_interval: float = 0.05
    rtol: float = 1e-8
    atol: float = 1e-10
    method: IntegratorMethod = "DOP853"
    riccati: Literal["reference", "fast"] = "fast"
    mode: Literal["continuous", "sampled"] = "continuous"
    rate_hz: float = 100.0  # controller rate of the sampled-data mode
    gain_tolerance: float = 1e-4  # sampled mode: refresh a drone's gains when alpha moved more

    def __post_init__(self) -> None:
        object.__setattr__(self, "duration", _positive("simulation.duration", self.duration))
        dt = _positive("simulation.sample_interval", self.sample_interval)
        if dt > self.duration:
            raise ScenarioError(
                "simulation.sample_interval",
                f"{dt:g} s is longer than the duration {self.duration:g} s",
            )
        object.__setattr__(self, "sample_interval", dt)
        object.__setattr__(self, "rtol", _positive("simulation.rtol", self.rtol))
        object.__setattr__(self, "atol", _positive("simulation.atol", self.atol))
        if self.method not in INTEGRATORS:
            raise ScenarioError(
                "simulation.method", f"unknown integrator {self.method!r}; use one of {INTEGRATORS}"
            )
        if self.riccati not in ("reference", "fast"):
            raise ScenarioError(
                "simulation.riccati", f"unknown {self.riccati!r}; use 'reference' or 'fast'"
            )
        if self.mode not in ("continuous", "sampled"):
            raise ScenarioError(
                "simulation.mode", f"unknown {self.mode!r}; use 'continuous' or 'sampled'"
            )
        rate = _positive("simulation.rate_hz", self.rate_hz)
        object.__setattr__(self, "rate_hz", rate)
        ticks = self.sample_interval * rate
        if self.mode == "sampled" and abs(ticks - round(ticks)) > 1e-9 * max(ticks, 1.0):
            raise ScenarioError(
                "simulation.sample_interval",
                f"{self.sample_interval:g} s is not a whole number of controller periods "
                f"(1/{rate:g} s); pick a multiple of {1 / rate:g} s",
            )
        object.__setattr__(
            self,
            "gain_tolerance",
            _positive("simulation.gain_tolerance", self.gain_tolerance, allow_zero=True),
        )

    @property
    def times(self) -> np.ndarray:
        """Sample times ``0, dt, 2 dt, ...`` up to and including the duration when it fits."""
        n = int(np.floor(self.duration / self.sample_interval + 1e-9))
        t = np.arange(n + 1) * self.sample_interval
        t[-1] = min(t[-1], self.duration)  # 6 * 0.05 may round to just above 0.3
        if self.duration - t[-1] > 1e-9 * self.duration:
            t = np.append(t, self.duration)
        return t


def _per_drone(name: str, value: object, n: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(name, f"must be a number or {n} numbers, got {value!r}") from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ScenarioError(
            name, f"must be a scalar or one value per drone ({n}); got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ScenarioError(name, f"every value must be finite and > 0, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def _vectors(name: str, value: object, n: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(name, f"must be {n} vectors of 3 numbers") from None
    if arr.shape != (n, 3):
        raise ScenarioError(
            name, f"must be {n} vectors of 3 numbers (shape ({n}, 3)); got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(name, "contains NaN or infinity; every entry must be finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Gains:
    """Observer gains ``mu_alpha, mu_zeta`` and controller gain ``kappa``, each (N,)."""

    mu_alpha: np.ndarray
    mu_zeta: np.ndarray
    kappa: np.ndarray

    @classmethod
    def of(cls, n: int, mu_alpha: object, mu_zeta: object, kappa: object) -> Gains:
        return cls(
            _per_drone("gains.mu_alpha", mu_alpha, n),
            _per_drone("gains.mu_zeta", mu_zeta, n),
            _per_drone("gains.kappa", kappa, n),
        )

    def permuted(self, perm: np.ndarray) -> Gains:
        return Gains(self.mu_alpha[perm], self.mu_zeta[perm], self.kappa[perm])


@dataclass(frozen=True, eq=False)
class Scenario:
    """One flight: leader, graph, formation, drones, gains and integration settings.

    ``formation`` (N, 3) offsets ``p_fi`` in m; ``p_init, v_init`` (N, 3) in m and m/s.
    Observer and internal-model states start at zero, as in the paper.
    """

    leader: Leader
    graph: Graph
    formation: np.ndarray
    plant: Plant
    p_init: np.ndarray
    v_init: np.ndarray
    gains: Gains
    simulation: SimulationSettings = field(default_factory=SimulationSettings)
    name: str = "scenario"

    def __post_init__(self) -> None:
        n = self.graph.n_drones
        if self.plant.n_drones != n:
            raise ScenarioError(
                "drones", f"{self.plant.n_drones} drones in the plant but {n} in the graph"
            )
        object.__setattr__(self, "formation", _vectors("formation.offsets", self.formation, n))
        object.__setattr__(self, "p_init", _vectors("drones.p_init", self.p_init, n))
        object.__setattr__(self, "v_init", _vectors("drones.v_init", self.v_init, n))
        for attr in ("mu_alpha", "mu_zeta", "kappa"):
            if getattr(self.gains, attr).shape != (n,):
                raise ScenarioError(f"gains.{attr}", f"needs one value per drone ({n})")

    @property
    def n_drones(self) -> int:
        return self.graph.n_drones

    @property
    def phi(self) -> int:
        return self.leader.phi

    def with_settings(self, **changes: Any) -> Scenario:
        """A copy with some :class:`SimulationSettings` fields replaced."""
        return replace(self, simulation=replace(self.simulation, **changes))

    def relabelled(self, perm: np.ndarray) -> Scenario:
        """The same flight with drone ``perm[k]`` (0-based) renamed drone ``k``."""
        perm = np.asarray(perm)
        return replace(
            self,
            graph=self.graph.relabel(perm),
            formation=self.formation[perm],
            plant=self.plant.permuted(perm),
            p_init=self.p_init[perm],
            v_init=self.v_init[perm],
            gains=self.gains.permuted(perm),
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain-data description (lists of numbers), stored with every result."""
        return {
            "name": self.name,
            "leader": self.leader.to_dict(),
            "graph": {"edges": [list(e) for e in self.graph.edges]},
            "formation": self.formation.tolist(),
            "drones": {
                "E_nom": self.plant.E_nom.tolist(),
                "Gamma_nom": self.plant.Gamma_nom.tolist(),
                "dE": self.plant.dE.tolist(),
                "dGamma": self.plant.dGamma.tolist(),
                "p_init": self.p_init.tolist(),
                "v_init": self.v_init.tolist(),
            },
            "gains": {
                "mu_alpha": self.gains.mu_alpha.tolist(),
                "mu_zeta": self.gains.mu_zeta.tolist(),
                "kappa": self.gains.kappa.tolist(),
            },
            "simulation": {
                "duration": self.simulation.duration,
                "sample_interval": self.simulation.sample_interval,
                "rtol": self.simulation.rtol,
                "atol": self.simulation.atol,
                "method": self.simulation.method,
                "riccati": self.simulation.riccati,
                "mode": self.simulation.mode,
                "rate_hz": self.simulation.rate_hz,
                "gain_tolerance": self.simulation.gain_tolerance,
            },
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict())


#: The paper's three gain sets ``(mu_alpha, mu_zeta, kappa)`` (page section 7).
PAPER_GAIN_SETS: dict[int, tuple[float, float, float]] = {
    1: (0.1, 5.0, 0.5),
    2: (1.0, 10.0, 0.5),
    3: (1.0, 10.0, 2.0),
}


def paper_scenario(gain_set: int = 1) -> Scenario:
    """The paper's Section 5 scenario with gain set 1, 2 or 3 (page section 7)."""
    if gain_set not in PAPER_GAIN_SETS:
        raise ScenarioError("gain_set", f"must be 1, 2 or 3, got {gain_set!r}")
    n = 5
    i = np.arange(1, n + 1, dtype=float)
    unc = i[:, None, None] * np.eye(3)  # dE_i = dGamma_i = i I3
    plant = Plant(
        E_nom=np.broadcast_to(-2.0 * np.eye(3), (n, 3, 3)),
        Gamma_nom=np.broadcast_to(np.eye(3), (n, 3, 3)),
        dE=unc,
        dGamma=unc,
    )
    formation = np.array([[0.0, 0, 0], [-5, -5, -1], [5, -5, -1], [-10, -10, -2], [10, -10, -2]])
    p_init = np.array([[0.0, -10, 10], [0, -5, 10], [0, 0, 10], [0, 5, 10], [0, 10, 10]])
    mu_a, mu_z, kappa = PAPER_GAIN_SETS[gain_set]
    return Scenario(
        leader=paper_leader(0.3),
        graph=paper_graph(),
        formation=formation,
        plant=plant,
        p_init=p_init,
        v_init=np.zeros((n, 3)),
        gains=Gains.of(n, mu_a, mu_z, kappa),
        simulation=SimulationSettings(),
        name=f"paper, gain set {gain_set}",
    )
