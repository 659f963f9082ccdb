"""A scenario file read and checked for form: plain arrays, not yet the core objects.

``formflight check`` reports on a :class:`ScenarioSpec` (every condition, with the
numbers); :meth:`ScenarioSpec.scenario` checks the paper's standing assumptions and builds
the :class:`~formflight.scenario.model.Scenario` that ``formflight run`` simulates.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core import assumptions
from ..core.graph import Graph
from ..core.leader import Leader
from ..core.plant import Plant
from ..errors import ScenarioError
from ..network import NetworkModel
from ..plants import Actuation, VehicleSpec
from ..shows.plan import ShowPlan
from .model import Gains, Safety, Scenario, SimulationSettings


@dataclass(frozen=True)
class SwarmKey:
    """The ``[swarm]`` table of a file: where ``formflight swarm`` gets the swarm key and,
    across machines, its routers and hosts.

    ``key_env``: the environment variable holding the hex key; ``key``: the key itself;
    ``routers``: Zenoh router endpoints; ``hosts``: ``(name, nodes)`` per machine (checked by
    :mod:`formflight.runtime.hosts`, which knows the node names).
    """

    key_env: str | None = None
    key: str | None = None
    routers: tuple[str, ...] = ()
    hosts: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True, eq=False)
class ScenarioSpec:
    """A scenario file read and checked for form, not yet for the standing assumptions.

    Arrays: ``S0`` (q, q), ``W0`` (3, q), ``r0`` (q,); ``graph`` the file's
    :class:`Graph` (its edges; Assumption 1 not yet enforced); ``formation``, ``p_init``,
    ``v_init`` (N, 3)
    in m and m/s; ``E_nom, Gamma_nom, dE, dGamma`` (N, 3, 3); gains (N,).
    ``graph_field`` is the field blamed when Assumption 1 fails.
    """

    name: str
    source: str | None
    settings: SimulationSettings
    S0: np.ndarray
    W0: np.ndarray
    r0: np.ndarray
    minpoly: np.ndarray | None
    leader_name: str
    graph: Graph
    graph_field: str
    formation: np.ndarray
    E_nom: np.ndarray
    Gamma_nom: np.ndarray
    dE: np.ndarray
    dGamma: np.ndarray
    gamma_per_drone: bool
    p_init: np.ndarray
    v_init: np.ndarray
    mu_alpha: np.ndarray
    mu_zeta: np.ndarray
    kappa: np.ndarray
    description: str = ""
    swarm: SwarmKey = field(default_factory=SwarmKey)
    safety: Safety = field(default_factory=Safety)
    network: NetworkModel | None = None
    actuation: Actuation = field(default_factory=Actuation)
    vehicle: VehicleSpec | None = None
    #: a show's plan (``[[formation.schedule]]``, ``formation.assign``), or None
    show: ShowPlan | None = None

    @classmethod
    def of(cls, sc: Scenario, source: str | None = None) -> ScenarioSpec:
        """The spec whose :meth:`scenario` is ``sc`` (a run re-flown from its result file)."""
        lead, plant, g = sc.leader, sc.plant, sc.gains
        return cls(
            name=sc.name,
            source=source,
            settings=sc.simulation,
            S0=lead.S0,
            W0=lead.W0,
            r0=lead.r0,
            minpoly=lead.minpoly,
            leader_name=lead.name,
            graph=sc.graph,
            graph_field="graph.edges",
            formation=sc.formation,
            E_nom=plant.E_nom,
            Gamma_nom=plant.Gamma_nom,
            dE=plant.dE,
            dGamma=plant.dGamma,
            gamma_per_drone=True,
            p_init=sc.p_init,
            v_init=sc.v_init,
            mu_alpha=g.mu_alpha,
            mu_zeta=g.mu_zeta,
            kappa=g.kappa,
            safety=sc.safety,
            network=sc.network,
            actuation=sc.actuation,
            vehicle=sc.vehicle,
            show=sc.show,
        )

    @property
    def n_drones(self) -> int:
        return int(self.formation.shape[0])

    # -- the standing assumptions (formflight.core.assumptions) -----------------------------
    def unreachable(self) -> list[int]:
        """Drones (1-based) with no directed path from the leader."""
        return self.graph.unreachable

    def decaying_modes(self) -> np.ndarray:
        """Eigenvalues of ``S0`` with ``Re < 0`` (beyond the tolerance of :class:`Leader`)."""
        return assumptions.decaying_modes(self.S0)

    def rank_deficient(self) -> list[int]:
        """Drones (1-based) whose ``Gamma_i^o`` has rank < 3."""
        return assumptions.rank_deficient(self.Gamma_nom)

    def violations(self) -> list[ScenarioError]:
        """Every violated standing assumption, as the error :meth:`scenario` would raise."""
        out = []
        bad = self.unreachable()
        if bad:
            out.append(assumptions.unreachable_error(bad, self.graph_field, self.source))
        dec = self.decaying_modes()
        if dec.size:
            out.append(assumptions.decaying_error(dec, self.source))
        rank = self.rank_deficient()
        if rank:
            where = (
                f"drones.Gamma_nom[{rank[0] - 1}]" if self.gamma_per_drone else "drones.Gamma_nom"
            )
            out.append(assumptions.rank_error(self.Gamma_nom, rank, where, self.source))
        return out

    def leader(self) -> Leader:
        return Leader(self.S0, self.W0, self.r0, name=self.leader_name, minpoly=self.minpoly)

    def scenario(self) -> Scenario:
        """The validated :class:`Scenario`; raises the first standing-assumption violation."""
        bad = self.violations()
        if bad:
            raise bad[0]
        try:
            return Scenario(
                leader=self.leader(),
                graph=self.graph,
                formation=self.formation,
                plant=Plant(self.E_nom, self.Gamma_nom, self.dE, self.dGamma),
                p_init=self.p_init,
                v_init=self.v_init,
                gains=Gains.of(self.n_drones, self.mu_alpha, self.mu_zeta, self.kappa),
                simulation=self.settings,
                name=self.name,
                safety=self.safety,
                network=self.network,
                actuation=self.actuation,
                vehicle=self.vehicle,
                show=self.show,
            )
        except ScenarioError as exc:
            raise ScenarioError(exc.field, exc.message, self.source) from None
