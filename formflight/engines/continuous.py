"""Continuous-time swarm simulation: the closed loop of all drones as one ODE.

The leader state is integrated inside the ODE (``r0' = S0 r0``); both Riccati equations of
every drone are solved at every right-hand-side evaluation, as the paper states. The ODE
state is ``(r0, p, v, alpha, zeta, z)``, each block stacked over drones.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.integrate
import xarray as xr
from tqdm.auto import tqdm

from ..core.controller import control
from ..core.law import drone_rates
from ..core.observer import estimate
from ..core.plant import plant_rates
from ..errors import RiccatiError, SimulationError
from ..gains import GainSolver
from ..kernels import BLEW_UP, OK, swarm_rhs
from ..results.dataset import dataset_attrs, make_dataset
from ..scenario.model import Scenario, SimulationSettings

#: Positions beyond this many metres count as a blown-up simulation.
BLOWUP_M = 1e9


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


def initial_state(scenario: Scenario) -> np.ndarray:
    """Flat initial state: leader ``r0(0)``, drones at rest where given, observers at zero."""
    lay = layout(scenario)
    n, phi = lay.n, lay.phi
    return lay.join(
        scenario.leader.r0,
        scenario.p_init,
        scenario.v_init,
        np.zeros((n, phi)),
        np.zeros((n, phi, 3)),
        np.zeros((n, 3, phi + 1)),
    )


def layout(scenario: Scenario) -> StateLayout:
    return StateLayout(scenario.n_drones, scenario.leader.q, scenario.phi)


def gain_solver(scenario: Scenario, method: str | None = None) -> GainSolver:
    plant = scenario.plant
    return GainSolver(
        plant.E_nom,
        plant.Gamma_nom,
        scenario.gains.kappa,
        method or scenario.simulation.riccati,  # type: ignore[arg-type]
    )


def closed_loop_rhs(
    scenario: Scenario, gains: GainSolver, internal_model: bool = True
) -> Callable[[float, np.ndarray], np.ndarray]:
    """``f(t, y)`` of the whole swarm: the per-drone law applied to all drones at once.

    With ``gains.method == "fast"`` this is the compiled kernel :func:`kernels.swarm_rhs`,
    else the plain numpy composition of :func:`law.drone_rates` (the reference). Both raise
    :class:`SimulationError` for a state that blew up or a Riccati equation not solved.
    ``internal_model=False`` freezes ``z`` (an ablation: the law without its internal model).
    """
    if gains.method == "fast":
        return _compiled_rhs(scenario, gains, internal_model)
    lay = layout(scenario)
    S0, W0 = scenario.leader.S0, scenario.leader.W0
    alpha0 = scenario.leader.alpha0
    graph = scenario.graph
    E, Gamma = scenario.plant.E, scenario.plant.Gamma
    pf = scenario.formation
    mu_a, mu_z = scenario.gains.mu_alpha, scenario.gains.mu_zeta

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        _check_state(lay, t, y)
        r0, p, v, alpha, zeta, z = lay.split(y)
        p0 = W0 @ r0
        phat = estimate(zeta)
        try:
            L, K = gains(alpha)
        except RiccatiError as exc:
            drone = exc.index[0] + 1 if exc.index else None
            raise SimulationError(str(exc), time=t, drone=drone) from None
        rates = drone_rates(
            p,
            v,
            alpha,
            zeta,
            z,
            graph.innovation(alpha, alpha0),
            graph.innovation(phat, p0),
            L,
            K,
            pf,
            mu_a,
            mu_z,
        )
        p_dot, v_dot = plant_rates(v, rates.u, E, Gamma)
        z_dot = rates.z_dot if internal_model else np.zeros_like(z)
        return lay.join(S0 @ r0, p_dot, v_dot, rates.alpha_dot, rates.zeta_dot, z_dot)

    return rhs


def _compiled_rhs(
    scenario: Scenario, gains: GainSolver, internal_model: bool
) -> Callable[[float, np.ndarray], np.ndarray]:
    lay = layout(scenario)
    n, phi = lay.n, lay.phi
    graph = scenario.graph
    Ad = graph.adjacency[1:, 1:]
    counts = (Ad != 0).sum(axis=1)
    dst, src = np.nonzero(Ad)  # sorted by receiver, then sender
    f64 = np.ascontiguousarray
    fixed = (
        n,
        lay.q,
        phi,
        f64(scenario.leader.S0, dtype=float),
        f64(scenario.leader.W0, dtype=float),
        f64(scenario.leader.alpha0, dtype=float),
        np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        src.astype(np.int64),
        f64(Ad[dst, src], dtype=float),
        f64(graph.leader_weights, dtype=float),
        f64(scenario.plant.E, dtype=float),
        f64(scenario.plant.Gamma, dtype=float),
        f64(scenario.formation, dtype=float),
        f64(scenario.gains.mu_alpha, dtype=float),
        f64(scenario.gains.mu_zeta, dtype=float),
        not internal_model,
    )
    rows = np.arange(n)
    status = np.zeros(n, dtype=np.int64)
    call: tuple[Any, ...] = ()  # every kernel argument after (y, dy)

    def restart(t: float, y: np.ndarray) -> None:
        """(Re)start the Riccati iterations of the drones with no solution to start from."""
        nonlocal call
        try:
            gains.prepare(lay.split(y)[3], rows)
        except RiccatiError as exc:
            drone = exc.index[0] + 1 if exc.index else None
            raise SimulationError(str(exc), time=t, drone=drone) from None
        call = (*fixed, gains.kernel_args(phi), status)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        y = np.ascontiguousarray(y)  # implicit methods pass strided columns for Jacobians
        dy = np.empty_like(y)
        fresh = False
        try:
            if call and swarm_rhs(y, dy, *call) == OK:  # the common case
                return dy
        except np.linalg.LinAlgError:  # a singular Lyapunov operator: restart everyone
            gains.invalidate(rows)
            fresh = True
        for attempt in range(2):
            if not call or attempt or fresh:
                restart(t, y)
            try:
                code = swarm_rhs(y, dy, *call)
            except np.linalg.LinAlgError as exc:
                raise SimulationError(f"Riccati iteration failed: {exc}", time=t) from None
            if code == OK:
                return dy
            bad = np.flatnonzero(status)
            if code == BLEW_UP:
                if bad.size == 0:
                    raise SimulationError("leader state is non-finite", time=t)
                raise SimulationError(
                    "state is non-finite or blew up", time=t, drone=int(bad[0]) + 1
                )
            gains.invalidate(bad)  # an iteration failed: restart those drones from scratch
        what = "observer" if status[bad[0]] == 1 else "controller"
        raise SimulationError(
            f"{what} Riccati iteration did not converge", time=t, drone=int(bad[0]) + 1
        )

    return rhs


def _check_state(lay: StateLayout, t: float, y: np.ndarray) -> None:
    parts = lay.split(y)
    if np.isfinite(y).all() and np.abs(parts[1]).max() < BLOWUP_M:
        return
    per_drone = [
        np.concatenate([part[i].ravel() for part in lay.split(y)[1:]]) for i in range(lay.n)
    ]
    for i, vals in enumerate(per_drone):
        if not np.all(np.isfinite(vals)) or np.abs(vals[:3]).max() >= BLOWUP_M:
            raise SimulationError("state is non-finite or blew up", time=t, drone=i + 1)
    raise SimulationError("leader state is non-finite", time=t)


def simulate_continuous(
    scenario: Scenario,
    settings: SimulationSettings | None = None,
    progress: bool = False,
    internal_model: bool = True,
) -> xr.Dataset:
    """Integrate the closed loop and return the sampled results as an ``xarray.Dataset``.

    Coordinates ``time`` (s), ``drone`` (1..N), ``axis`` (x, y, z), ``coef`` (1..phi);
    variables ``p, v, e, u, p_hat`` (time, drone, axis), ``alpha`` (time, drone, coef),
    ``p0`` (time, axis). Raises :class:`SimulationError` on any numerical failure.
    ``internal_model=False`` runs the ablation with ``z`` frozen at zero. With
    ``settings.mode == "sampled"`` this runs :func:`sampled.simulate_sampled`.
    """
    settings = settings or scenario.simulation
    scenario = replace(scenario, simulation=settings)
    if settings.mode == "sampled":
        raise ValueError("simulate_continuous runs continuous mode; use engines.simulate")
    lay = layout(scenario)
    gains = gain_solver(scenario)
    f = closed_loop_rhs(scenario, gains, internal_model)
    t_eval = settings.times
    nfev = 0
    bar = tqdm(
        total=settings.duration,
        unit="sim-s",
        disable=not progress,
        leave=False,
        bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} sim-s [{elapsed}<{remaining}, {rate_fmt}]",
    )
    reached = 0.0

    def counted(t: float, y: np.ndarray) -> np.ndarray:
        nonlocal nfev, reached
        nfev += 1
        if progress and t > reached + 0.01 * settings.duration:
            bar.update(t - reached)
            reached = t
        return f(t, y)

    start = _time.perf_counter()
    try:
        sol = scipy.integrate.solve_ivp(
            counted,
            (0.0, settings.duration),
            initial_state(scenario),
            method=settings.method,
            t_eval=t_eval,
            rtol=settings.rtol,
            atol=settings.atol,
        )
    finally:
        bar.close()
    wall = _time.perf_counter() - start
    if sol.status != 0:
        raise SimulationError(f"integrator failed: {sol.message}", time=float(sol.t[-1]))
    Y = sol.y.T  # (T, size)
    for k in (0, Y.shape[0] - 1):
        _check_state(lay, float(sol.t[k]), Y[k])
    return _dataset(scenario, sol.t, Y, gains, nfev=nfev, wall=wall)


def _dataset(
    scenario: Scenario, t: np.ndarray, Y: np.ndarray, gains: GainSolver, nfev: int, wall: float
) -> xr.Dataset:
    lay = layout(scenario)
    r0, p, v, alpha, zeta, z = lay.split(Y)
    p0 = r0 @ scenario.leader.W0.T
    _, K = gains(alpha)
    arrays = {
        "p": p,
        "v": v,
        "e": p - p0[:, None, :] - scenario.formation[None],
        "u": control(K, p, v, z),
        "p_hat": estimate(zeta),
        "alpha": alpha,
        "p0": p0,
    }
    return make_dataset(scenario, t, arrays, dataset_attrs(scenario, "continuous", wall, nfev=nfev))
