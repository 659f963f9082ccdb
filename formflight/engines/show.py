"""The engines' side of a show: each drone's moving slot at a time, and what it adds to
the drone's command (:mod:`formflight.shows`).

With a schedule the formation offset is ``p_f(t)`` (:class:`shows.schedule.SlotSchedule`):
the regulation error every drone's internal model integrates becomes ``p_i - phat_i -
p_fi(t)``, and the command gets the feedforward of :func:`shows.schedule.feedforward`
(``formation.feedforward``). The law's kernels are not changed: the engines write
``p_f(t)`` into the offsets the kernels read, and the feedforward is added to the
command the law returns (the plant being linear in it, the sampled tick's exact ZOH
adds ``Gam u_ff`` and the continuous right-hand side ``Gamma u_ff``); with actuator
limits the sum is saturated, in both engines.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..core.controller import control
from ..scenario.model import Scenario
from ..shows.schedule import SlotSchedule, feedforward
from .loop import StateLayout


class MovingSlots:
    """Every drone's slot schedule of ``scenario`` (whose ``show`` moves) and its
    feedforward; arrays (N, 3) over all drones at once."""

    def __init__(self, scenario: Scenario, drone: int | None = None) -> None:
        plan = scenario.show
        if plan is None or not plan.moving:
            raise ValueError("MovingSlots needs a scenario whose formation moves")
        rows = slice(None) if drone is None else slice(drone, drone + 1)
        self.plan = plan
        #: every drone's schedule, or (``drone``: 0-based) that drone's own alone (N = 1),
        #: what each drone process of the swarm runtime knows
        self.schedule = SlotSchedule(plan.times, plan.transitions, plan.slots[:, rows])
        self.assignment = plan.assignment[:, rows]
        self.start = self.schedule.slots[0]
        self.mode = plan.feedforward
        self.E_nom = np.asarray(scenario.plant.E_nom, dtype=float)[rows]
        self.Gamma_nom = np.asarray(scenario.plant.Gamma_nom, dtype=float)[rows]

    def at(
        self, t: float, K: np.ndarray | None, hold: float | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """``p_f(t)`` (N, 3) m and the feedforward (N, 3) m/s^2 at ``t`` s with the drones'
        gains ``K`` (N, 3, n) (:meth:`feed`); ``hold``: the command is held for that many
        seconds (a sampled law), its nominal-model term taken at the period's middle."""
        pf, pf_dot, pf_ddot = self.schedule.at(t)
        return pf, self.feed(t, pf, pf_dot, pf_ddot, K, hold)

    def feed(
        self,
        t: float,
        pf: np.ndarray,
        pf_dot: np.ndarray,
        pf_ddot: np.ndarray,
        K: np.ndarray | None,
        hold: float | None = None,
    ) -> np.ndarray | None:
        """The feedforward (N, 3) at ``t`` s of the slots ``pf`` and their derivatives
        (N, 3) with the gains ``K`` (N, 3, n), for a command held ``hold`` s (None: not
        held): None with ``feedforward = "none"`` and while nothing has moved yet (it
        would be zero)."""
        if self.mode == "none" or self.schedule.entry(t + (hold or 0.0)) == 0:
            return None
        if self.mode == "slot" and K is None:
            raise ValueError("feedforward = 'slot' needs the drones' gains")
        gain = K if self.mode == "slot" else None
        mid = None if hold is None else self.schedule.at(t + 0.5 * hold)[1:]
        return feedforward(
            pf, pf_dot, pf_ddot, self.start, self.E_nom, self.Gamma_nom, gain, model_at=mid
        )

    def record(self, t: float) -> dict[str, np.ndarray]:
        """The show's variables at ``t`` s (``results.dataset.SHOW_VARIABLES``)."""
        pf, _, _ = self.schedule.at(t)
        k = self.schedule.entry(t)
        return {"p_f": pf, "slot": self.assignment[k].astype(float)}

    def over(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``p_f`` (T, N, 3) and ``slot`` (T, N) at the sample ``times`` (T,) s."""
        rows = [self.record(float(t)) for t in times]  # one evaluation per sample time
        n = self.start.shape[0]
        if not rows:
            return np.zeros((0, n, 3)), np.zeros((0, n))
        return np.stack([r["p_f"] for r in rows]), np.stack([r["slot"] for r in rows])


def moving_rhs(
    scenario: Scenario,
    rhs: Callable[[float, np.ndarray], np.ndarray],
    pf: np.ndarray,
    gains_at: Callable[[np.ndarray], np.ndarray],
    lay: StateLayout,
) -> Callable[[float, np.ndarray], np.ndarray]:
    """The continuous engine's right-hand side of a show from ``rhs``, the closed loop
    without actuator limits: ``p_f(t)`` written into ``pf`` (N, 3), the offsets ``rhs``
    reads, before each call, and ``Gamma u_ff`` (the true ``Gamma``) added to the
    velocities' rates after it. ``gains_at(alpha)`` (N, 3, n): the gains ``rhs`` used at
    ``alpha`` (N, phi); ``lay``: the state's layout.

    With actuator limits the law's command and its feedforward are saturated together
    here (:meth:`plants.Actuation.saturate`, as the sampled engine's plant does): the
    velocities' rates get ``Gamma (sat(u + u_ff) - u)`` beside ``rhs``'s ``Gamma u``, and
    a drone clipped under ``anti_windup = "conditional"`` its ``z' = 0``. Saturating the
    law's command alone and adding the feedforward after would fly commands beyond
    ``u_max`` during every transition. (The implicit integrators' frozen-gain Jacobian,
    :mod:`engines.jacobian`, linearises the limit at the law's command alone: it shapes
    their Newton steps, not the solution.)
    """
    slots = MovingSlots(scenario)
    gamma = np.asarray(scenario.plant.Gamma, dtype=float)
    act = scenario.actuation
    limited, conditional = act.limited, act.anti_windup == "conditional"
    n, phi = pf.shape[0], lay.phi
    edges = np.cumsum((0, *lay.sizes))
    v_rows, a_rows = slice(edges[2], edges[3]), slice(edges[3], edges[4])
    z_rows = slice(edges[5], edges[6])

    def f(t: float, y: np.ndarray) -> np.ndarray:
        now, pf_dot, pf_ddot = slots.schedule.at(t)
        pf[:] = now
        dy = rhs(t, y)
        moved = slots.mode != "none" and slots.schedule.entry(t) > 0
        if not (moved or limited):
            return dy
        need_k = limited or slots.mode == "slot"
        K = gains_at(y[a_rows].reshape(n, phi)) if need_k else None
        ff = slots.feed(t, now, pf_dot, pf_ddot, K) if moved else None
        if not limited:
            assert ff is not None
            dy[v_rows] += np.einsum("nij,nj->ni", gamma, ff).reshape(-1)
            return dy
        assert K is not None
        _, p, v, _, _, z = lay.split(y)
        u = control(K, p, v, z)
        applied, clipped = act.saturate(u if ff is None else u + ff)
        dy[v_rows] += np.einsum("nij,nj->ni", gamma, applied - u).reshape(-1)
        if conditional and clipped.any():  # conditional integration: not at the limit
            dy[z_rows].reshape(n, -1)[clipped] = 0.0
        return dy

    return f


def recorded_show(
    scenario: Scenario, t: np.ndarray, K: np.ndarray, u: np.ndarray, out: dict[str, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """``p_f`` (T, N, 3) at the sample times ``t`` (T,) and the command ``u`` (T, N, 3)
    with the feedforward added (``K`` (T, N, 3, n) the gains at the samples); the show's
    variables into ``out``."""
    slots = MovingSlots(scenario)
    pf, slot = slots.over(t)
    out.update(p_f=pf, slot=slot)
    u = u.copy()
    for k, tk in enumerate(t):  # one evaluation per sample time
        _, d1, d2 = slots.schedule.at(float(tk))
        ff = slots.feed(float(tk), pf[k], d1, d2, K[k])
        if ff is not None:
            u[k] += ff
    return pf, u
