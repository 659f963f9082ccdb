"""The scenario: everything that defines one flight, immutable and validated on construction.

:class:`Scenario` holds its :class:`~.settings.SimulationSettings` (how to integrate, the one
owner of the settings), its :class:`Safety` and :class:`Gains`; the checks across its
tables are :mod:`.bounds`'s. :func:`paper_scenario` is the paper's Section 5.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..core.assumptions import finite_array
from ..core.graph import Graph, paper_graph
from ..core.leader import Leader, paper_leader
from ..core.plant import Plant
from ..errors import ScenarioError, control_character
from ..network import NetworkModel
from ..plants import Actuation, VehicleSpec
from ..safety import BarrierFilter
from ..shows.plan import ShowPlan
from .bounds import (
    network_error,
    per_drone_actuation,
    result_size_error,
    safety_error,
    vehicle_error,
)
from .serial import Finite, gc_paused, stored_dict, stored_graph, swarm_json
from .settings import Setting, SimulationSettings, bounded, setting_fields
from .show_model import show_dict, show_error, show_from_dict

#: Longest name of a run or a leader, in characters (plots and tables show it).
MAX_NAME = 200


#: What the safety radius means, to a file (``[safety] radius``) and to the command line
#: (``--safety-radius``); :class:`Safety` owns the setting.
SAFETY_RADIUS_DOC = (
    "safety radius in m (>= 0; 0, the default, checks nothing): a run whose drones come "
    "closer to each other than this warns and exits with status 3"
)
SAFETY_RADIUS_HELP = (
    "Warn and exit with status 3 (after writing every file) when two drones come closer "
    "than R m [default: the scenario's [safety] radius; 0 = no check]."
)


@dataclass(frozen=True)
class Safety:
    """The safety radius in m: two drones closer than it at any sample violate it (0: off);
    ``filter``: the per-drone barrier filter that keeps them apart (None: off, the law's
    commands fly as they are)."""

    radius: float = 0.0
    filter: BarrierFilter | None = None

    def __post_init__(self) -> None:
        object.__setattr__(
            self,
            "radius",
            bounded("safety.radius", self.radius, Setting("", "", minimum=0, inclusive=True)),
        )
        if self.filter is not None and self.radius <= 0.0:
            raise ScenarioError(
                "safety.radius",
                'the barrier filter (safety.filter = "barrier") keeps drones this far apart: '
                "set a radius > 0 m (or --safety-radius R)",
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain data; the filter's settings beside the radius."""
        return {"radius": self.radius, **({} if self.filter is None else self.filter.to_dict())}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Safety:
        """The safety :meth:`to_dict` describes."""
        return cls(float(d.get("radius", 0.0)), BarrierFilter.from_dict(d))


def _per_drone(name: str, value: Any, n: int) -> np.ndarray:
    """(n,) positive gains from one number for every drone or one per drone."""
    arr = finite_array(name, [value] * n if np.ndim(value) == 0 else value, (n,))
    if np.any(arr <= 0):
        raise ScenarioError(name, f"every value must be > 0, got {arr.tolist()}")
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
    safety: Safety = field(default_factory=Safety)
    network: NetworkModel | None = None  # unreliable links (sampled mode only)
    #: the drones' actuator limits and the law's anti-windup remedy
    actuation: Actuation = field(default_factory=Actuation)
    #: the true plant: None for the paper's double integrators, else RotorPy vehicles
    vehicle: VehicleSpec | None = None
    #: a show's plan: shapes flown in turn and who takes which slot (None: ``formation``)
    show: ShowPlan | None = None

    def __post_init__(self) -> None:
        n = self.graph.n_drones
        if self.plant.n_drones != n:
            raise ScenarioError(
                "drones", f"{self.plant.n_drones} drones in the plant but {n} in the graph"
            )
        object.__setattr__(
            self, "formation", finite_array("formation.offsets", self.formation, (n, 3))
        )
        object.__setattr__(self, "p_init", finite_array("drones.p_init", self.p_init, (n, 3)))
        object.__setattr__(self, "v_init", finite_array("drones.v_init", self.v_init, (n, 3)))
        for attr in ("mu_alpha", "mu_zeta", "kappa"):
            if getattr(self.gains, attr).shape != (n,):
                raise ScenarioError(f"gains.{attr}", f"needs one value per drone ({n})")
        if len(self.name) > MAX_NAME:
            raise ScenarioError("name", f"is {len(self.name)} characters long; at most {MAX_NAME}")
        for key, text in (("name", self.name), ("leader.name", self.leader.name)):
            bad = control_character(text)
            if bad is not None:
                raise ScenarioError(
                    key, f"contains the control character {bad}; use printable characters"
                )
        err = result_size_error(self.simulation, n, self.leader.phi)
        if err is not None:
            raise err
        if self.network is not None:
            network_error(self.network, self.simulation)
            cut = self.network.link_dropout_error(self.graph.src, self.graph.dst, n)
            if cut is not None:
                raise ScenarioError(f"network.dropouts[{cut[0]}].to", cut[1])
        u_max = self.actuation.u_max
        limited = u_max is not None and bool(np.isfinite(np.asarray(u_max, dtype=float)).all())
        safety_error(self.safety.filter, self.simulation, self.network is not None, limited)
        object.__setattr__(self, "actuation", per_drone_actuation(self.actuation, n))
        if self.vehicle is not None:
            vehicle_error(self.vehicle, self.simulation, self.actuation, self.plant)
        if self.show is not None:
            show_error(self.show, self.formation)

    @property
    def send_ratio(self) -> int:
        """Controller ticks per send slot (1 without a ``[network]`` table)."""
        if self.network is None or self.network.rate_hz is None:
            return 1
        return round(self.simulation.rate_hz / self.network.rate_hz)

    @property
    def n_drones(self) -> int:
        return self.graph.n_drones

    @property
    def phi(self) -> int:
        return self.leader.phi

    def with_settings(self, **changes: Any) -> Scenario:
        """A copy with some :class:`SimulationSettings` fields replaced."""
        return replace(self, simulation=replace(self.simulation, **changes))

    def with_safety_radius(self, radius: float | None) -> Scenario:
        """A copy with the safety radius ``radius`` (m); None keeps the scenario's."""
        return self if radius is None else replace(self, safety=replace(self.safety, radius=radius))

    def with_safety(self, radius: float | None = None, **changes: Any) -> Scenario:
        """A copy with the safety radius ``radius`` (m; None keeps the scenario's) and the
        ``[safety]`` keys ``changes`` (``filter``, ``sensing_radius``, ``gain``, ...)."""
        if radius is None and not changes:
            return self
        d = self.safety.to_dict()
        if radius is not None:
            d["radius"] = radius
        if changes.get("filter") == "none":
            d = {"radius": d["radius"]}
            changes = {k: v for k, v in changes.items() if k == "filter"}
        d.update(changes)
        return replace(self, safety=Safety.from_dict(d))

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
            actuation=self.actuation.permuted(perm),
            network=None if self.network is None else self.network.permuted(perm, self.n_drones),
            show=None if self.show is None else self.show.permuted(perm),
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain-data description (lists of numbers), stored with every result."""
        with gc_paused():
            return self._described(self._swarm_dict())

    def _swarm_dict(self) -> dict[str, Any]:
        """The entries of :meth:`to_dict` that grow with the swarm."""
        return {
            "graph": {"edges": [list(e) for e in self.graph.edges]},
            "formation": self.formation.tolist(),
            "drones": {
                "E_nom": self.plant.E_nom.tolist(),
                "Gamma_nom": self.plant.Gamma_nom.tolist(),
                "dE": self.plant.dE.tolist(),
                "dGamma": self.plant.dGamma.tolist(),
                "p_init": self.p_init.tolist(),
                "v_init": self.v_init.tolist(),
                **self.actuation.to_dict(),
            },
            "gains": {
                "mu_alpha": self.gains.mu_alpha.tolist(),
                "mu_zeta": self.gains.mu_zeta.tolist(),
                "kappa": self.gains.kappa.tolist(),
            },
        }

    def _swarm_arrays(self) -> dict[str, Any]:
        """:meth:`_swarm_dict` with its arrays as arrays (for :func:`.serial.dumps`)."""
        return {
            "graph": Finite({"edges": self.graph.edges}),  # (from, to, weight) tuples
            "formation": self.formation,
            "drones": {
                "E_nom": self.plant.E_nom,
                "Gamma_nom": self.plant.Gamma_nom,
                "dE": self.plant.dE,
                "dGamma": self.plant.dGamma,
                "p_init": self.p_init,
                "v_init": self.v_init,
                **self.actuation.to_dict(),
            },
            "gains": {
                "mu_alpha": self.gains.mu_alpha,
                "mu_zeta": self.gains.mu_zeta,
                "kappa": self.gains.kappa,
            },
        }

    def _described(self, swarm: dict[str, Any]) -> dict[str, Any]:
        """:meth:`to_dict` around the swarm's entries ``swarm`` (:meth:`_swarm_dict`)."""
        return {
            "name": self.name,
            "leader": self.leader.to_dict(),
            **swarm,
            "simulation": {
                f.name: getattr(self.simulation, f.name)
                for f in setting_fields()
                if not f.setting.stored_if_set or getattr(self.simulation, f.name) != f.default
            },
            "safety": self.safety.to_dict(),
            **({} if self.network is None else {"network": self.network.to_dict()}),
            "plant": {"model": "double-integrator"}
            if self.vehicle is None
            else self.vehicle.to_dict(),
            **show_dict(self.show),
        }

    def to_json(self) -> str:
        """:meth:`to_dict` as JSON (its values read back to the same bits; the swarm's
        arrays written by orjson, :func:`.serial.dumps`), the swarm's
        entries serialised once for the scenarios that share them (a command's, the
        engine's copy, the stream's: they differ in their settings alone; one
        serialisation of 100,000 drones took 4 s with ``json``, 0.6 s with orjson)."""
        parts = (self.graph, self.plant, self.gains, self.actuation)
        swarm = swarm_json((*parts, self.formation, self.p_init, self.v_init), self._swarm_arrays)
        items = self._described(swarm).items()
        return (
            "{"
            + ", ".join(
                f"{json.dumps(k)}: {swarm[k] if k in swarm else json.dumps(v)}" for k, v in items
            )
            + "}"
        )

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scenario:
        """The scenario :meth:`to_dict` describes, exactly (``from_dict(s.to_dict())`` flies
        as ``s`` does, bit for bit)."""
        drones, gains, n = d["drones"], d["gains"], len(d["formation"])
        known = {f.name for f in setting_fields()}
        plant = d.get("plant", {"model": "double-integrator"})
        return cls(
            leader=Leader.from_dict(d["leader"]),
            graph=stored_graph(n, d["graph"]["edges"]),
            formation=np.array(d["formation"], dtype=float),
            plant=Plant(*(np.array(drones[k], dtype=float) for k in _PLANT_KEYS)),
            p_init=np.array(drones["p_init"], dtype=float),
            v_init=np.array(drones["v_init"], dtype=float),
            gains=Gains.of(n, *(np.array(gains[k], dtype=float) for k in _GAIN_KEYS)),
            simulation=SimulationSettings(
                **{k: v for k, v in d["simulation"].items() if k in known}
            ),
            name=d["name"],
            safety=Safety.from_dict(d.get("safety", {})),
            network=None if "network" not in d else NetworkModel.from_dict(d["network"]),
            actuation=Actuation.from_dict(drones),
            vehicle=None if plant["model"] != "rotorpy" else VehicleSpec.from_dict(plant),
            show=show_from_dict(d),
        )

    @classmethod
    def from_dataset(cls, ds: Any) -> Scenario:
        """The scenario a result dataset (an ``xarray.Dataset``, or anything with its
        ``attrs``) was flown from, rebuilt from its ``scenario`` attribute."""
        return stored_scenario(ds.attrs)


_PLANT_KEYS = ("E_nom", "Gamma_nom", "dE", "dGamma")
_GAIN_KEYS = ("mu_alpha", "mu_zeta", "kappa")


def stored_scenario(attrs: Any, source: str | None = None, max_q: int | None = None) -> Scenario:
    """:meth:`Scenario.from_dataset` of a result's global attributes ``attrs``; with
    ``max_q``, a stored leader of more states is refused before it is built."""
    d = stored_dict(attrs, source)
    s0 = d.get("leader", {}).get("S0") if isinstance(d.get("leader"), dict) else None
    if max_q is not None and isinstance(s0, list) and len(s0) > max_q:
        raise ScenarioError(
            "leader.S0", f"the stored leader has q = {len(s0)}; at most {max_q}", source
        )
    try:
        with gc_paused():
            return Scenario.from_dict(d)
    except ScenarioError as exc:
        raise ScenarioError(exc.field, exc.message, source) from None
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ScenarioError(
            "scenario",
            f"the stored scenario cannot be read ({type(exc).__name__}: {exc}); was the file "
            "written by another version of formflight?",
            source,
        ) from None


#: The paper's three gain sets ``(mu_alpha, mu_zeta, kappa)`` of its Section 5.
PAPER_GAIN_SETS: dict[int, tuple[float, float, float]] = {
    1: (0.1, 5.0, 0.5),
    2: (1.0, 10.0, 0.5),
    3: (1.0, 10.0, 2.0),
}


def paper_scenario(gain_set: int = 1) -> Scenario:
    """The paper's Section 5 scenario with gain set 1, 2 or 3."""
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
