"""Continuous-time swarm simulation: the closed loop of all drones as one ODE.

The leader state is integrated inside the ODE (``r0' = S0 r0``); both Riccati equations of
every drone are solved at every right-hand-side evaluation, as the paper states. The ODE
state is ``(r0, p, v, alpha, zeta, z)``, each block stacked over drones.

Actuator limits (``scenario.actuation``): the plant's ``v'`` takes the saturated command
(:meth:`plants.Actuation.saturate`), and with ``anti_windup = "conditional"`` a drone's
``z' = 0`` while its command is beyond its limit (conditional integration in continuous
time). The right-hand side is then only piecewise smooth (Lipschitz in the state, and
with conditional integration discontinuous in ``z'``): the adaptive integrator still
converges, with more steps (rejected ones) where a drone enters or leaves its limit.

For large swarms the compiled right-hand side runs its drones in ranges over threads
(:mod:`engines.threads`), with the numbers of one thread bit for bit. The implicit
integrators (``method = "Radau"`` or ``"BDF"``) get the analytic sparse Jacobian of the
loop with the gains frozen (:func:`closed_loop_jacobian`) on the compiled backend.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable

import numpy as np
import scipy.integrate
import xarray as xr
from tqdm.auto import tqdm

from ..core.controller import control
from ..core.law import drone_rates
from ..core.observer import estimate
from ..core.plant import plant_rates
from ..errors import RiccatiError, SimulationError
from ..gains import CompiledGains, GainSolver, ReferenceGains
from ..kernels import BLEW_UP, BLOWUP_M, OK, GainArgs, bind, swarm_rhs
from ..results.dataset import dataset_attrs, make_dataset
from ..scenario.model import Scenario
from .jacobian import IMPLICIT_METHODS as IMPLICIT_METHODS
from .jacobian import closed_loop_jacobian as closed_loop_jacobian
from .loop import StateLayout as StateLayout
from .loop import continuous_loop as continuous_loop
from .loop import gain_solver as gain_solver
from .loop import initial_state as initial_state
from .loop import layout as layout
from .loop import model_start as model_start
from .loop import riccati_failed
from .show import moving_rhs, recorded_show
from .threads import over_ranges, ranges, thread_count

Rhs = Callable[[float, np.ndarray], np.ndarray]


def closed_loop_rhs(scenario: Scenario, gains: GainSolver, internal_model: bool = True) -> Rhs:
    """``f(t, y)`` of the whole swarm: the per-drone law applied to all drones at once.

    On the compiled backend this is the kernel :func:`kernels.swarm_rhs`, on the reference
    one the plain numpy composition of :func:`core.law.drone_rates`. Both raise
    :class:`SimulationError` for a state that blew up or a Riccati equation not solved.
    ``internal_model=False`` freezes ``z`` (an ablation: the law without its internal model).
    """
    pf = np.array(scenario.formation, dtype=float)  # the offsets read: p_f(t) in a show
    moving = scenario.show is not None and scenario.show.moving
    limits = not moving  # a show saturates the command with its feedforward (moving_rhs)
    rhs: Rhs = gains.pick(
        reference=lambda g: _reference_rhs(scenario, g, internal_model, pf, limits),
        compiled=lambda g: _compiled_rhs(scenario, g, internal_model, pf, limits),
    )
    if not moving:
        return rhs
    gains_at: Callable[[np.ndarray], np.ndarray] = gains.pick(
        reference=lambda g: lambda alpha: g(alpha)[1],
        compiled=lambda g: lambda alpha: g.kernel_args().memo.K,  # those rhs just formed
    )
    return moving_rhs(scenario, rhs, pf, gains_at, layout(scenario))


def _reference_rhs(
    scenario: Scenario,
    gains: ReferenceGains,
    internal_model: bool,
    pf: np.ndarray,
    limits: bool = True,
) -> Rhs:
    lay = layout(scenario)
    S0, W0 = scenario.leader.S0, scenario.leader.W0
    alpha0 = scenario.leader.alpha0
    graph = scenario.graph
    E, Gamma = scenario.plant.E, scenario.plant.Gamma
    mu_a, mu_z = scenario.gains.mu_alpha, scenario.gains.mu_zeta
    act = scenario.actuation
    limited, conditional = act.limited and limits, act.anti_windup == "conditional"

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        _check_state(lay, t, y)
        r0, p, v, alpha, zeta, z = lay.split(y)
        p0 = W0 @ r0
        phat = estimate(zeta)
        try:
            L, K = gains(alpha)
        except RiccatiError as exc:
            raise riccati_failed(exc, t) from None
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
        if not limited:
            p_dot, v_dot = plant_rates(v, rates.u, E, Gamma)
            z_dot = rates.z_dot if internal_model else np.zeros_like(z)
        else:
            u, clipped = act.saturate(rates.u)
            p_dot, v_dot = plant_rates(v, u, E, Gamma)
            z_dot = rates.z_dot.copy() if internal_model else np.zeros_like(z)
            if conditional:
                z_dot[clipped] = 0.0  # conditional integration: not while at the limit
        return lay.join(S0 @ r0, p_dot, v_dot, rates.alpha_dot, rates.zeta_dot, z_dot)

    return rhs


def _compiled_rhs(
    scenario: Scenario,
    gains: CompiledGains,
    internal_model: bool,
    pf: np.ndarray,
    limits: bool = True,
) -> Rhs:
    lay = layout(scenario)
    sw = continuous_loop(scenario, internal_model, pf, limits)
    rows = np.arange(lay.n)
    status = np.zeros(lay.n, dtype=np.int64)
    a0 = sum(lay.sizes[:3])
    a1 = a0 + lay.n * lay.phi
    threads = thread_count()
    parts = ranges(lay.n, threads)  # fixed for the run: the numbers do not depend on it
    kernel: list[Callable[..., int]] = []  # swarm_rhs bound to its argument types

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        y = np.ascontiguousarray(y)  # implicit methods pass strided columns for Jacobians
        dy = np.empty_like(y)

        def run(args: GainArgs) -> bool:
            if not kernel:
                kernel.append(bind(swarm_rhs, y, dy, sw, args, status, 0, lay.n))
            call = kernel[0]
            codes = over_ranges(
                lambda lo, hi: call(y, dy, sw, args, status, lo, hi), parts, threads
            )
            if BLEW_UP in codes:  # each range checked its drones before any gains
                bad = [
                    lo + np.flatnonzero(status[lo:hi])
                    for (lo, hi), code in zip(parts, codes)
                    if code == BLEW_UP
                ]
                first = np.concatenate(bad)
                if first.size == 0:
                    raise SimulationError("leader state is non-finite", time=t)
                raise SimulationError(
                    "state is non-finite or blew up", time=t, drone=int(first[0]) + 1
                )
            return all(code == OK for code in codes)

        try:
            gains.solve(run, y[a0:a1].reshape(lay.n, lay.phi), rows, status)
        except RiccatiError as exc:
            raise riccati_failed(exc, t) from None
        return dy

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
    scenario: Scenario, progress: bool = False, internal_model: bool = True
) -> xr.Dataset:
    """Integrate the closed loop of ``scenario`` (continuous mode) into the result dataset
    that :func:`formflight.engines.simulate` describes; ``internal_model=False`` runs the
    ablation with ``z`` frozen at zero."""
    settings = scenario.simulation
    if settings.mode == "sampled":
        raise ValueError("simulate_continuous runs continuous mode; use engines.simulate")
    lay = layout(scenario)
    gains = gain_solver(scenario)
    f = closed_loop_rhs(scenario, gains, internal_model)
    implicit = settings.method in IMPLICIT_METHODS
    jac = closed_loop_jacobian(scenario, gains, internal_model) if implicit else None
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
            initial_state(scenario, gains),
            method=settings.method,
            t_eval=t_eval,
            rtol=settings.rtol,
            atol=settings.atol,
            **({} if jac is None else {"jac": jac}),
        )
    finally:
        bar.close()
    wall = _time.perf_counter() - start
    if sol.status != 0:
        last = float(sol.t[-1]) if len(sol.t) else 0.0  # (none: failed before t_eval[0])
        raise SimulationError(f"integrator failed: {sol.message}", time=last)
    Y = sol.y.T  # (T, size)
    for k in (0, Y.shape[0] - 1):
        _check_state(lay, float(sol.t[k]), Y[k])
    work = {"nfev": nfev, "njev": int(sol.njev), "nlu": int(sol.nlu)}
    return _dataset(scenario, sol.t, Y, gains, work, wall=wall)


def _dataset(
    scenario: Scenario,
    t: np.ndarray,
    Y: np.ndarray,
    gains: GainSolver,
    work: dict[str, int],
    wall: float,
) -> xr.Dataset:
    lay = layout(scenario)
    r0, p, v, alpha, zeta, z = lay.split(Y)
    p0 = r0 @ scenario.leader.W0.T
    _, K = gains(alpha)
    u = control(K, p, v, z)
    pf = scenario.formation[None]
    show: dict[str, np.ndarray] = {}
    if scenario.show is not None and scenario.show.moving:
        pf, u = recorded_show(scenario, t, K, u, show)
    arrays = {
        "p": p,
        "v": v,
        "e": p - p0[:, None, :] - pf,
        "u": u,
        "p_hat": estimate(zeta),
        "alpha": alpha,
        "p0": p0,
    }
    if scenario.simulation.save_internal:
        arrays.update(zeta=zeta, z=z)
    arrays.update(show)
    attrs = dataset_attrs(scenario, "continuous", wall, nfev=work["nfev"])
    # the implicit integrators' Jacobians and LU factorisations (0 for the explicit ones)
    attrs.update(njev=work["njev"], nlu=work["nlu"])
    act = scenario.actuation
    if not act.limited:
        return make_dataset(scenario, t, arrays, attrs)
    # the recorded command against the limit at each saved sample
    saturated = np.array([act.saturate(uk)[1] for uk in u], dtype=float).reshape(u.shape[:2])
    arrays["saturated"] = saturated
    frac = saturated.mean(axis=0) if saturated.size else np.zeros(scenario.n_drones)
    attrs["saturation_max"] = float(frac.max())
    saturation = (
        ("drone",),
        frac,
        {
            "long_name": "fraction of the time at an actuator limit",
            "units": "1",
            "comment": "continuous mode: the fraction of the saved samples at which the "
            "command was beyond the limit (sampled mode: of the controller periods)",
        },
    )
    return make_dataset(scenario, t, arrays, attrs).assign(saturation=saturation)
