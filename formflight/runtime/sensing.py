"""The safety filter inside ``formflight swarm`` (``[safety] filter = "barrier"``,
``neighbours = "sensed"``): who senses, what each drone does with it, its log fields.

**Who senses.** The plant process is the world: it knows every drone's true state. Each
tick, right after the state messages, it sends every drone a sensed message of its own
(:data:`~.messages.Kind.SENSED`, authenticated like every other kind): the numbers,
positions and velocities of the drones within that drone's sensing radius at ``t_k``,
found by the engine's O(N) hashed grid (:func:`formflight.kernels.safety.sensed_neighbours`,
never all pairs), in ascending order (:class:`Sensing`).

**What a drone does.** After its law's tick it filters its own command
(:class:`DroneSafety`, over :class:`formflight.safety.single.DroneFilter`: the engine's
per-drone filter, compiled or reference as its gains) with its own fitted model
(:class:`formflight.safety.estimate.ModelEstimate` of one drone, from its own velocities
and the command the plant applies to it; RotorPy vehicles keep their nominal model, as in
the engine), and sends the filtered command to the plant. With every message on time this
is the sampled engine's command bit for bit (compiled backend).

**A missing or late sensed message.** The filter needs the state and the sensed message of
the tick itself (``seq == k``). A drone that has not both by its deadline does not filter
against what it does not know: it brakes (:meth:`DroneFilter.brake`: at the barrier's
``b`` along its velocity, within its limit, which keeps every one of its half-spaces at
once), counted as an infeasible tick (the filter's fallback) and as a sensing miss
(``filter_sensed_missed``), both in the results and the summary.

``neighbours = "links"`` (each drone hearing the others' states over the lossy
``[network]`` links) is not built in the swarm: :func:`swarm_filter_error` refuses it.
"""

from __future__ import annotations

import numpy as np

from ..engines.safety import barrier_params
from ..errors import ScenarioError
from ..kernels.safety import KEPT, sensed_neighbours
from ..plants import Actuation
from ..safety.estimate import ModelEstimate
from ..safety.single import DroneFilter
from ..scenario.model import Scenario
from .messages import Message, sensed_limit, sensed_message


def swarm_filter_error(scenario: Scenario) -> None:
    """Raise :class:`ScenarioError` for a filter the swarm does not fly: ``neighbours =
    "links"`` (the drones would need to publish their own states to those that sense
    them through the fault layer, which the swarm does not do yet)."""
    spec = scenario.safety.filter
    if spec is not None and spec.neighbours == "links":
        raise ScenarioError(
            "safety.neighbours",
            '"links" is not supported by formflight swarm yet (its drones do not send their '
            'states over the [network] links): use neighbours = "sensed" (the plant process '
            "tells each drone what it senses) or the sampled engine (formflight run)",
        )


class Sensing:
    """The plant's side: what every drone senses of the true states."""

    def __init__(self, scenario: Scenario) -> None:
        swarm_filter_error(scenario)
        self.radius = barrier_params(scenario).sensing  # m
        self.cap = sensed_limit(scenario.n_drones)
        # the grid search's kernel loaded now, not at the flight's first tick
        sensed_neighbours(np.zeros((2, 3)), self.radius)

    def messages(self, k: int, p: np.ndarray, v: np.ndarray, stamp: float) -> list[Message]:
        """Drone ``i``'s sensed message of tick ``k`` (seq ``k``) for each ``i``, from the
        true positions ``p`` and velocities ``v`` (N, 3); beyond :data:`~.messages.
        MAX_SENSED` drones in range, the nearest that many."""
        pc = np.ascontiguousarray(p, dtype=float)
        vc = np.ascontiguousarray(v, dtype=float)
        start, nbr = sensed_neighbours(pc, self.radius)
        out = []
        for i in range(pc.shape[0]):
            js = nbr[start[i] : start[i + 1]]
            if js.size > self.cap:
                near = np.argsort(np.linalg.norm(pc[js] - pc[i], axis=1), kind="stable")
                js = np.sort(js[near[: self.cap]])
            out.append(sensed_message(i + 1, k, js + 1, pc[js], vc[js], stamp))
        return out


class DroneSafety:
    """Drone ``index``'s (1-based) filter, its fitted model and what it did last tick;
    ``compiled``: the kernels' path (the drone's gains backend)."""

    def __init__(self, scenario: Scenario, index: int, compiled: bool) -> None:
        swarm_filter_error(scenario)
        i = index - 1
        prm = barrier_params(scenario)
        self.filter = DroneFilter(prm, i, compiled)
        self.estimate = ModelEstimate(
            prm.E_nom[i : i + 1], prm.G_nom[i : i + 1], prm.tick, compiled
        )
        #: a vehicle keeps its nominal model (its attitude loop's lag fools a static fit)
        self.fitted = scenario.vehicle is None
        act = scenario.actuation
        own = None if act.u_max is None else act.u_max[i : i + 1]
        self.actuation = Actuation(own, act.kind, act.anti_windup)  # the plant's clipping
        #: conditional anti-windup: the internal model holds while the filter acts
        self.freeze = act.anti_windup == "conditional"
        self._before: tuple[int, np.ndarray, np.ndarray] | None = None  # (seq, v, applied u)
        self.u_law = np.zeros(3)
        self.sensed_seq = -1
        self.status = KEPT
        self.change = 0.0
        self.missed = False

    def prepare(self) -> None:
        """Load the filter's and the fitted model's kernels now, on scratch copies (from
        numba's cache that takes a good part of a second, many controller periods)."""
        scratch = ModelEstimate(self.estimate.E_nom, self.estimate.G_nom, self.estimate.tick,
                                self.estimate.compiled)  # fmt: skip
        scratch.update(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)))
        E, G, d = scratch.model()
        near = np.array([[self.filter.params.radius, 0.0, 0.0]])
        other = np.array([0 if self.filter.index else 1])
        self.filter.apply(np.zeros(3), np.zeros(3), np.zeros(3), other, near, near * 0.0,
                          (E[0], G[0], d[0]))  # fmt: skip

    def apply(
        self, tick: int, state: Message, sensed: Message | None, u: np.ndarray
    ) -> tuple[np.ndarray, bool]:
        """``(u_applied (3,) m/s^2, filtered)`` at tick ``tick`` from the law's ``u``, the
        drone's ``state`` message and its ``sensed`` message (None: none arrived)."""
        p, v = np.array(state.position, dtype=float), np.array(state.velocity, dtype=float)
        before = self._before
        if self.fitted and before is not None and before[0] == state.seq - 1:
            self.estimate.update(v[None], before[1][None], before[2][None])
        E, G, d = self.estimate.model()
        model = (E[0], G[0], d[0])
        u = np.array(u, dtype=float)
        self.u_law = u
        on_time = state.seq == tick and sensed is not None and sensed.seq == tick
        self.sensed_seq = -1 if sensed is None else sensed.seq
        self.missed = not on_time
        if on_time:
            assert sensed is not None
            numbers, qp, qv = sensed.sensed
            out, self.change, self.status = self.filter.apply(
                p, v, u, numbers - 1, np.array(qp), np.array(qv), model
            )
        else:
            out, self.change, self.status = self.filter.brake(v, u, model)
        self._before = (state.seq, v, self.actuation.saturate(out[None])[0][0].copy())
        return out, self.status != KEPT

    def record(self, r: np.void) -> None:
        """This tick's :data:`~.records.SAFETY_FIELDS` into the drone's tick record ``r``."""
        r["u_law"], r["sensed_seq"] = self.u_law, self.sensed_seq
        r["filter_status"], r["filter_change"] = self.status, self.change
        r["filter_missed"] = self.missed
        r["model_miss"] = self.estimate.largest_miss
