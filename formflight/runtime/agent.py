"""The nodes of the distributed swarm as objects: one drone's controller, the leader, the plant.

:class:`DroneAgent` holds only its own controller state ``(alpha_i, zeta_i, z_i)`` and its
own parameters (nominal ``E_i^o, Gamma_i^o``, gains, formation offset, its row of the
graph); it never sees the true plant. Each :meth:`DroneAgent.step` is one tick of the
sampled-data law exactly as :class:`engines.sampled.SampledSwarm` runs it, through the same
per-drone functions (refresh of the gains when ``alpha_i`` moved more than the tolerance,
then ``u_i`` and one period of the observer and internal model), those of the drone's
gains backend (:class:`gains.GainSolver`: the compiled :func:`kernels.drone_gains`,
:func:`kernels.drone_model` and :func:`kernels.drone_tick`, or their numpy references
:func:`core.law.controller_model` and :func:`core.law.controller_tick` with
``riccati = "reference"``), with the consensus terms formed from the inbox by
:func:`core.graph.local_innovation`. With actuator limits and ``anti_windup =
"conditional"`` (double integrators) a drone tells from its own limit ``u_max_i`` whether
its command is clipped (the plant's rule, :meth:`plants.Actuation.saturate`) and then keeps
its internal model ``z_i`` as it was before the tick, as the engine does. RotorPy vehicles
saturate in their motors, which only the plant process sees: the swarm refuses conditional
integration for them (:func:`swarm_plant_error`).

:class:`SwarmPlant` is the plant process's true plant, the :mod:`formflight.plants` layer's
(the unlimited double integrators as a :class:`~formflight.plants.LinearPlant` without
limit).

Timing convention (that of the engine): the message a node sends at tick ``k`` carries its
values for ``t_{k+1}`` and has sequence number ``k + 1``; at tick ``k`` a drone uses, from
each in-neighbour, the newest message with sequence number ``<= k``. Before anything is
heard from a neighbour its term of the consensus sum is zero (the drone uses its own value
in place of the neighbour's); at ``t_0`` this is exactly the engine's convention that every
drone starts from ``alpha = 0, phat = 0``.

:class:`Inbox` (:mod:`.inbox`) stores what a node's gate accepted.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..core.controller import internal_model_effect
from ..core.graph import local_innovation
from ..core.internal_model import slot_start
from ..core.law import ControllerModel, gains_moved
from ..core.observer import estimate
from ..core.zoh import zoh
from ..engines.links import extrapolated
from ..engines.show import MovingSlots
from ..errors import RiccatiError, ScenarioError, SimulationError
from ..gains import solver_for
from ..kernels import DroneLaw, DroneState
from ..plants import Actuation, LinearPlant, PlantModel, make_plant
from ..plants.limits import held_integration
from ..safety.conditioning import condition_model
from ..scenario.model import Scenario
from .compiled_tick import CompiledTick
from .inbox import Inbox as Inbox
from .inbox import InboxView as InboxView
from .messages import PLANT_ID, Kind, Message, Source, drone_message, leader_message
from .netlayer import GraphClock, Incoming, SendRules, hears_leader, in_neighbours


def swarm_plant_error(scenario: Scenario) -> None:
    """Raise :class:`ScenarioError` for a plant the distributed runtime cannot fly as the
    engine does: conditional integration on RotorPy vehicles. There the motors' saturation
    is known only to the plant process, after the drone's tick; the swarm applies
    conditional integration only to the double integrators, whose drones know their own
    limit ``u_max_i``."""
    if scenario.vehicle is not None and scenario.actuation.anti_windup == "conditional":
        raise ScenarioError(
            "drones.anti_windup",
            '"conditional" is not supported by formflight swarm with RotorPy vehicles (only '
            'the plant sees motor saturation); use anti_windup = "none" or the sampled engine '
            "(formflight run)",
        )


class DroneAgent:
    """Drone ``index`` (1-based) of ``scenario``: its controller and only its own state.

    ``stale_after``: ticks of silence after which a neighbour is flagged stale (its last
    value is still used: a silent neighbour is held, never dropped from the sum).
    """

    def __init__(self, scenario: Scenario, index: int, stale_after: int = 20) -> None:
        swarm_plant_error(scenario)
        n = scenario.n_drones
        if not 1 <= index <= n:
            raise ValueError(f"drone index {index} out of range 1..{n}")
        i = index - 1
        sc, graph = scenario, scenario.graph
        self.index = index
        self.phi = sc.phi
        self.dt = 1.0 / sc.simulation.rate_hz
        self.neighbours: tuple[int, ...] = tuple(in_neighbours(sc, index))
        base = dict(zip(graph.in_neighbours(index), graph.in_weights(index).tolist()))
        self.weights = np.array([base.get(j, 0.0) for j in self.neighbours])
        self.leader_weight = float(graph.leader_weights[i])
        self.degree = float(graph.in_degree[i])
        #: the ``[network]`` model (None: perfect links): the graph over time, the drone's
        #: in-links at the receiver and its own sending rules
        self.graphs: GraphClock | None = None
        self.links: dict[int, Incoming] = {}  # neighbour (0: the leader) -> its link
        self.rules: SendRules | None = None
        self.hold = "hold"
        self.graph = -1  # the graph the drone's weights and model are of
        self.can_hear_leader = self.leader_weight > 0
        if sc.network is not None:
            self.graphs = GraphClock(sc)
            self.can_hear_leader = hears_leader(sc, index)
            self.rules = SendRules(sc, index)
            self.hold = sc.network.hold
            for j in self.neighbours:
                self.links[j] = Incoming(sc, (Kind.DRONE, j, j), j, index, self.graphs)
            if self.can_hear_leader:
                self.links[0] = Incoming(sc, (Kind.LEADER, 0, 0), 0, index, self.graphs)
        self.formation = np.array(sc.formation[i])  # (the law reads p_f(t) here in a show)
        #: this drone's own slot schedule in a show (``formation.schedule``), or None
        self.slots = MovingSlots(sc, i) if sc.show is not None and sc.show.moving else None
        self.start_at_slot = sc.simulation.model_start == "slot"
        self.mu_alpha = float(sc.gains.mu_alpha[i])
        self.mu_zeta = float(sc.gains.mu_zeta[i])
        self.tol = sc.simulation.gain_tolerance
        self.stale_after = int(stale_after)
        self.solver = solver_for(
            np.array(sc.plant.E_nom[i]),
            np.array(sc.plant.Gamma_nom[i]),
            np.asarray(float(sc.gains.kappa[i])),
            sc.simulation.riccati,
        )
        self.law = DroneLaw(self.degree, self.mu_alpha, self.mu_zeta, self.formation)
        #: the compiled backend's tick and its working arrays (None: the reference law)
        self._compiled = self.solver.pick(
            lambda g: None, lambda g: CompiledTick(self.phi, self.weights, self.law)
        )
        self.alpha = np.zeros(self.phi)
        self.zeta = np.zeros((self.phi, 3))
        self.z = np.zeros((3, self.phi + 1))
        self.model: ControllerModel | None = None
        self._dt: float | None = None
        self.refreshes = 0
        #: conditional integration (``anti_windup = "conditional"``) of a double integrator
        #: with a limit: the drone's own limit, by which it tells itself whether its command
        #: is clipped (:meth:`plants.Actuation.saturate`, the plant's rule); None: never
        self.actuation: Actuation | None = None
        act = sc.actuation
        if act.anti_windup == "conditional" and act.u_max is not None and sc.vehicle is None:
            own = act.u_max[i : i + 1]
            if np.isfinite(own).all():
                self.actuation = Actuation(own, act.kind, act.anti_windup)
        #: whether this drone's command of its last tick was clipped (its z was then kept)
        self.clipped = False
        self.conditional = act.anti_windup == "conditional"
        #: ``[safety] conditioning = "back_calculation"``: z conditioned while filtered
        spec = sc.safety.filter
        self.conditioned = spec is not None and spec.conditioning == "back_calculation"

    @property
    def hears_leader(self) -> bool:
        """Whether the drone listens to the leader (over the run, with switching graphs)."""
        return self.can_hear_leader

    def _set_graph(self, g: int) -> None:
        """Weights, degree and law of graph ``g`` (-1: the scenario's own)."""
        assert self.graphs is not None
        gc, i = self.graphs, self.index
        self.graph = g
        self.weights = np.array([gc.weight(g, i, j) for j in self.neighbours])
        self.leader_weight = gc.weight(g, i, 0)
        self.degree = gc.degree(g, i)
        self.law = DroneLaw(self.degree, self.mu_alpha, self.mu_zeta, self.formation)
        if self._compiled is not None:
            self._compiled.set_law(self.weights, self.degree)

    def sends(self, seq: int, alpha: np.ndarray, phat: np.ndarray) -> bool:
        """Whether this drone's message for ``t_seq`` goes out (always, without a network)."""
        return True if self.rules is None else self.rules.sends(seq, alpha, phat)

    @property
    def phat(self) -> np.ndarray:
        return estimate(self.zeta)

    def sources(self) -> list[Source]:
        """What this drone listens to: in-neighbours, the leader if it hears it, its state."""
        src: list[Source] = [(Kind.DRONE, j, j) for j in self.neighbours]
        if self.hears_leader:
            src.append((Kind.LEADER, 0, 0))
        src.append((Kind.STATE, PLANT_ID, self.index))
        return src

    def read(
        self,
        inbox: Inbox,
        tick: int,
        floor: int = 0,
        force: dict[int, int] | None = None,
    ) -> InboxView:
        """The view of ``inbox`` at ``tick``. ``force`` (neighbour -> seq, 0 for the leader,
        -1 for nothing) picks given messages instead of the newest (replays)."""
        msgs: list[Message | None] = []
        stale: list[bool] = []

        def pick(src: Source, who: int) -> Message | None:
            if force is not None and who in force:
                return None if force[who] < 0 else inbox.exact(src, force[who])
            link = self.links.get(who)
            if link is not None:  # the network model: what the link delivered by now
                return link.update(inbox.since(src, link.seen), tick)
            return inbox.latest(src, tick)

        for j in self.neighbours:
            m = pick((Kind.DRONE, j, j), j)
            msgs.append(m)
            stale.append(tick - (floor if m is None else m.seq) > self.stale_after)
        lead = pick((Kind.LEADER, 0, 0), 0) if self.hears_leader else None
        lead_stale = self.hears_leader and tick - (floor if lead is None else lead.seq) > (
            self.stale_after
        )
        return InboxView(tick, tuple(msgs), tuple(stale), lead, bool(lead_stale))

    def _model(self, alpha: np.ndarray, L: np.ndarray, K: np.ndarray, dt: float) -> ControllerModel:
        return self.solver.drone_model(alpha, L, K, self.law, dt)

    def _form(self, dt: float) -> ControllerModel:
        try:
            L, K = self.solver(self.alpha)
        except RiccatiError as exc:
            raise SimulationError(str(exc), drone=self.index) from None
        return self._model(self.alpha.copy(), L, K, dt)

    def prepare(self, dt: float) -> None:
        """Form the gains and load the compiled tick now (the compiled backend's was bound
        when the agent was built; the reference one ticks scratch copies), so that the first
        real tick is not slower than the others: loading a kernel from numba's cache takes a
        good part of a second, far more than a controller period."""
        self._refresh(dt)
        assert self.model is not None
        if self._compiled is not None:
            return
        x = DroneState(np.zeros(3), np.zeros(3), self.alpha.copy(), self.zeta.copy(), self.z.copy())
        self.solver.drone_tick(self.model, x, np.zeros(self.phi), np.zeros(3), self.law, dt)

    def _refresh(self, dt: float) -> bool:
        """Re-form the gains if ``alpha`` moved more than the tolerance (as the engine).

        A period ``dt`` other than the last one (a tick that had to be skipped) only
        re-discretises the model, with the gains it has.
        """
        if self.model is None:
            self.model, self._dt = self._form(dt), dt
            if self.start_at_slot:  # from the first gains, as the engine
                self.z = slot_start(self.model.K, self.formation)
            return True
        moved = bool(gains_moved(self.alpha, self.model.alpha, self.tol))
        if moved:
            self.model, self._dt = self._form(dt), dt
            self.refreshes += 1
        elif self._dt != dt:
            m = self.model
            self.model = self._model(m.alpha, m.L, m.K, dt)
            self._dt = dt
        return moved

    def _used(self, m: Message | None, k: int, phat: np.ndarray) -> np.ndarray:
        """The position estimate used at tick ``k`` from message ``m`` (None: nothing heard,
        the drone's own): held, or with ``hold = "extrapolate"`` carried forward over its
        age by this drone's own exosystem estimate (the engine's arithmetic)."""
        if m is None:
            return phat
        if self.hold != "extrapolate" or m.seq >= k:
            return m.position
        tau = np.array([(k - m.seq) * self.dt])
        return extrapolated(m.position[None], self.alpha[None], self.zeta[None], tau)[0]

    def _law(
        self, t: float, p: np.ndarray, v: np.ndarray, inbox: InboxView, dt: float
    ) -> np.ndarray:
        """The sampled-data law of one period ``dt`` at ``t`` from the measured ``p, v``
        (3,) and what ``inbox`` holds: the command ``u`` (3,), the controller state advanced
        (in place on the compiled backend, :class:`~.compiled_tick.CompiledTick`)."""
        assert self.model is not None
        k = inbox.tick
        phat = self.phat
        heard = [None if m is None else (m.alpha, self._used(m, k, phat)) for m in inbox.neighbours]
        lead = None
        if self.hears_leader and inbox.leader is not None:
            lead = (self.leader_weight, inbox.leader.alpha, self._used(inbox.leader, k, phat))
        ff = None
        if self.slots is not None:  # its slot now, and what its motion adds (engines.show)
            pf, ff = self.slots.at(t, self.model.K[None], self.dt)
            self.formation[:] = pf[0]
        ct = self._compiled
        if ct is not None:
            if self.alpha is not ct.alpha or self.zeta is not ct.zeta or self.z is not ct.z:
                ct.load(self.alpha, self.zeta, self.z)  # state set from outside (a restart)
                self.alpha, self.zeta, self.z = ct.alpha, ct.zeta, ct.z
            u = ct.tick(self.model, p, v, heard, lead, dt).copy()
        else:
            na = np.stack([self.alpha if h is None else h[0] for h in heard] or [self.alpha[:0]])
            npos = np.stack([phat if h is None else h[1] for h in heard] or [phat[:0]])
            lw, la, lp = (0.0, None, None) if lead is None else lead
            ia = local_innovation(self.alpha, na.reshape(-1, self.phi), self.weights, lw, la)
            ip = local_innovation(phat, npos.reshape(-1, 3), self.weights, lw, lp)
            x = DroneState(p, v, self.alpha, self.zeta, self.z)
            u, x = self.solver.drone_tick(self.model, x, ia, ip, self.law, dt)
            self.alpha, self.zeta, self.z = x.alpha, x.zeta, x.z
        return u if ff is None else np.asarray(u) + ff[0]

    def step(
        self,
        t: float,
        dt: float,
        own_state: tuple[np.ndarray, np.ndarray],
        inbox: InboxView,
        shield: Callable[[np.ndarray], tuple[np.ndarray, bool]] | None = None,
    ) -> tuple[np.ndarray, Message]:
        """One controller tick at ``t``: the control ``u_i`` to hold until ``t + dt`` and the
        message (``alpha_i, phat_i`` for the next tick, sequence number ``inbox.tick + 1``)
        to send to the out-neighbours.

        ``dt`` is the time since this drone's previous tick: one controller period, or a
        multiple of it after ticks it had to skip (the controller state is then advanced
        exactly over that longer interval, with the inputs held). ``shield``: the safety
        filter, ``u -> (u_applied, filtered)`` (:mod:`~.sensing`); the command returned is
        then the filtered one, and with conditional anti-windup ``z_i`` holds while it
        changes the command, as in the engine.
        """
        # copies: received arrays are read-only, which numba would compile the tick for anew
        p, v = (np.array(x, dtype=float) for x in own_state)
        k = inbox.tick
        if self.graphs is not None:
            g = self.graphs.at(k)
            if g != self.graph:
                self._set_graph(g)
                # as the engine: re-formed at a switch after t_0 (at t_0 the law changes,
                # the model formed before the start stays until its next refresh)
                if k > 0 and self.model is not None:
                    self.model, self._dt = self._form(dt), dt
                    self.refreshes += 1
        self._refresh(dt)
        assert self.model is not None
        conditioned = shield is not None and self.conditioned
        freeze = self.actuation is not None or (
            shield is not None and self.conditional and not conditioned
        )
        z_before = self.z.copy() if freeze else self.z  # the tick may write in place
        u = self._law(t, p, v, inbox, dt)
        filtered, law = False, np.asarray(u)
        if shield is not None:
            u, filtered = shield(law)
        if freeze:
            # conditional integration, as the engine (plants.limits.held_integration):
            # while the command is clipped, or the safety filter changes it and
            # integrating winds the law's command further from it, the internal model
            # does not integrate (z_i keeps its value of before the tick)
            if self.actuation is not None:
                self.clipped = bool(self.actuation.saturate(np.asarray(u)[None])[1][0])
            held = self.clipped
            if filtered and self.conditional and not conditioned:
                du = internal_model_effect(self.model.K[None], self.z[None], z_before[None])
                change = (np.asarray(u) - law)[None]
                held = bool(held_integration(np.array([held]), np.array([True]), du, change)[0])
            if held:
                self.z = z_before
        if filtered and conditioned and not (freeze and self.clipped):
            # as the engine: z given the error that would have made the law command what
            # was applied (safety.conditioning)
            z = self.z[None]
            gap = (np.asarray(u) - law)[None]
            condition_model(z, self.model.K[None], gap, np.array([True]), law[None])
            self.z = z[0]
        return u, drone_message(self.index, inbox.tick + 1, self.alpha, self.phat)


class LeaderAgent:
    """The virtual leader: sends ``alpha_0`` and ``p0(t_k)`` (only these leave it).

    ``r0`` is advanced tick by tick with the exact one-period transition, as the engine
    does, so ``p0(t_k)`` is bit-for-bit the engine's.
    """

    def __init__(self, scenario: Scenario) -> None:
        lead = scenario.leader
        self.alpha0 = np.array(lead.alpha0)
        self.W0 = np.array(lead.W0)
        self.S0 = np.array(lead.S0)
        self.r0 = np.array(lead.r0, dtype=float)
        self._dt: float | None = None
        self._Phi = np.eye(lead.q)
        self._k = 0
        self._r = self.r0.copy()

    def p0(self, tick: int, dt: float) -> np.ndarray:
        """``p0(t_k)`` with ``t_k = tick * dt``."""
        if self._dt != dt or tick < self._k:
            self._dt, self._k, self._r = dt, 0, self.r0.copy()
            self._Phi, _ = zoh(self.S0, np.zeros((self.S0.shape[0], 1)), dt)
        while self._k < tick:
            self._r = self._Phi @ self._r
            self._k += 1
        return self.W0 @ self._r

    def message(self, tick: int, dt: float) -> Message:
        """The leader's message for ``t_k`` (sequence number ``tick``)."""
        return leader_message(tick, self.alpha0, self.p0(tick, dt))

    def step(self, t: float, dt: float) -> Message:
        """At tick ``t``: the message for ``t + dt`` (the same one-ahead convention as drones)."""
        return self.message(round(t / dt) + 1, dt)


def true_plant(scenario: Scenario, dt: float) -> PlantModel:
    """The plant the scenario flies, stepped one period ``dt`` at a time: the
    :mod:`~formflight.plants` layer's (actuator limits, RotorPy vehicles), else the
    unlimited double integrators as :class:`~formflight.plants.LinearPlant` with no limit
    (the same exact zero-order hold the engine's tick integrates)."""
    sc = scenario
    plant = make_plant(sc.plant, sc.actuation, sc.vehicle, sc.p_init, sc.v_init, dt)
    return plant if plant is not None else LinearPlant(sc.plant, Actuation(), dt)


class SwarmPlant:
    """The TRUE dynamics of all drones, stepped over one period with ``u`` held.

    Lives in the plant process; the drones' controllers never see ``E, Gamma`` (nor the
    vehicle). ``p, v`` (N, 3) are the states at the current tick; :attr:`clipped` (N,)
    the drones whose command met an actuator limit in the last period.
    """

    def __init__(self, scenario: Scenario, dt: float) -> None:
        self.model = true_plant(scenario, dt)
        self.dt = dt
        self.p = np.array(scenario.p_init, dtype=float)
        self.v = np.array(scenario.v_init, dtype=float)
        self.clipped = np.zeros(scenario.n_drones, dtype=bool)
        self.tick = 0
        self.sample()  # what it imports (RotorPy: scipy's rotations) is loaded before the flight

    @property
    def x(self) -> np.ndarray:
        """(N, 6) ``[p, v]`` now."""
        return np.concatenate([self.p, self.v], axis=1)

    def sample(self) -> dict[str, np.ndarray]:
        """The plant's states beside ``p, v`` now (RotorPy: attitude, rotor speeds, ...)."""
        return self.model.sample()

    @property
    def saturation_fraction(self) -> np.ndarray:
        return self.model.saturation_fraction

    def step(self, u: np.ndarray) -> np.ndarray:
        """Advance every drone by one period under ``u`` (N, 3) from ``t_k = k dt`` (the
        plant clips it to the actuator limits); returns the new state (N, 6)."""
        self.clipped = self.model.advance(self.tick * self.dt, self.p, self.v, u)
        self.tick += 1
        return self.x
