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
from dataclasses import dataclass

import numpy as np
import scipy.integrate
import scipy.sparse
import xarray as xr
from tqdm.auto import tqdm

from ..core.controller import control
from ..core.internal_model import slot_start
from ..core.law import drone_rates
from ..core.observer import estimate
from ..core.plant import plant_rates
from ..errors import RiccatiError, SimulationError
from ..gains import CompiledGains, GainSolver, ReferenceGains, RiccatiMethod, solver_for
from ..kernels import (
    BLEW_UP,
    BLOWUP_M,
    OK,
    ContinuousLoop,
    GainArgs,
    Neighbours,
    bind,
    jacobian_starts,
    swarm_jacobian,
    swarm_rhs,
)
from ..results.dataset import dataset_attrs, make_dataset
from ..scenario.model import Scenario
from .show import moving_rhs, recorded_show
from .threads import over_ranges, ranges, thread_count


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


Rhs = Callable[[float, np.ndarray], np.ndarray]


def closed_loop_rhs(scenario: Scenario, gains: GainSolver, internal_model: bool = True) -> Rhs:
    """``f(t, y)`` of the whole swarm: the per-drone law applied to all drones at once.

    On the compiled backend this is the kernel :func:`kernels.swarm_rhs`, on the reference
    one the plain numpy composition of :func:`core.law.drone_rates`. Both raise
    :class:`SimulationError` for a state that blew up or a Riccati equation not solved.
    ``internal_model=False`` freezes ``z`` (an ablation: the law without its internal model).
    """
    pf = np.array(scenario.formation, dtype=float)  # the offsets read: p_f(t) in a show
    rhs: Rhs = gains.pick(
        reference=lambda g: _reference_rhs(scenario, g, internal_model, pf),
        compiled=lambda g: _compiled_rhs(scenario, g, internal_model, pf),
    )
    if scenario.show is None or not scenario.show.moving:
        return rhs
    lay = layout(scenario)
    edges = np.cumsum((0, *lay.sizes))
    gains_at: Callable[[np.ndarray], np.ndarray] = gains.pick(
        reference=lambda g: lambda alpha: g(alpha)[1],
        compiled=lambda g: lambda alpha: g.kernel_args().memo.K,  # those rhs just formed
    )
    rows = (slice(edges[2], edges[3]), slice(edges[3], edges[4]))
    return moving_rhs(scenario, rhs, pf, gains_at, rows)


def _reference_rhs(
    scenario: Scenario, gains: ReferenceGains, internal_model: bool, pf: np.ndarray
) -> Rhs:
    lay = layout(scenario)
    S0, W0 = scenario.leader.S0, scenario.leader.W0
    alpha0 = scenario.leader.alpha0
    graph = scenario.graph
    E, Gamma = scenario.plant.E, scenario.plant.Gamma
    mu_a, mu_z = scenario.gains.mu_alpha, scenario.gains.mu_zeta
    act = scenario.actuation
    limited, conditional = act.limited, act.anti_windup == "conditional"

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        _check_state(lay, t, y)
        r0, p, v, alpha, zeta, z = lay.split(y)
        p0 = W0 @ r0
        phat = estimate(zeta)
        try:
            L, K = gains(alpha)
        except RiccatiError as exc:
            raise _failed(exc, t) from None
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


def _failed(exc: RiccatiError, t: float) -> SimulationError:
    return SimulationError(str(exc), time=t, drone=exc.index[0] + 1 if exc.index else None)


def continuous_loop(
    scenario: Scenario, internal_model: bool = True, pf: np.ndarray | None = None
) -> ContinuousLoop:
    """The fixed data of :func:`kernels.swarm_rhs` for ``scenario``; ``pf`` (N, 3): the
    offsets array it reads (default: a copy of the formation)."""
    lay = layout(scenario)
    f64 = np.ascontiguousarray
    act = scenario.actuation
    u_max = np.full(lay.n, np.inf) if act.u_max is None else f64(act.u_max, dtype=float)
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


def _compiled_rhs(
    scenario: Scenario, gains: CompiledGains, internal_model: bool, pf: np.ndarray
) -> Rhs:
    lay = layout(scenario)
    sw = continuous_loop(scenario, internal_model, pf)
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
            raise _failed(exc, t) from None
        return dy

    return rhs


#: the integrators that take the frozen-gain Jacobian (:func:`closed_loop_jacobian`)
IMPLICIT_METHODS = ("Radau", "BDF")

Jacobian = Callable[[float, np.ndarray], scipy.sparse.csc_matrix]


def closed_loop_jacobian(
    scenario: Scenario, gains: GainSolver, internal_model: bool = True
) -> Jacobian | None:
    """``J(t, y)``: the sparse Jacobian (size x size, CSC) of :func:`closed_loop_rhs` with
    the gains frozen (:mod:`kernels.jacobian` says exactly what is frozen), for the
    implicit integrators; ``gains`` must be those of the right-hand side (they share the
    drones' gain caches).

    The compiled backend has it (:func:`kernels.swarm_jacobian`, its drone ranges over
    threads as the right-hand side's); the reference backend returns None: its
    integrators estimate the Jacobian by finite differences of the reference right-hand
    side, so that the reference path stays plain numpy and scipy.
    """
    return gains.pick(
        reference=lambda g: None,
        compiled=lambda g: _compiled_jacobian(scenario, g, internal_model),
    )


@dataclass(frozen=True)
class _Pattern:
    """Where each entry of :func:`kernels.swarm_jacobian` lands in the CSC arrays."""

    slot: np.ndarray  # (entries,) position in ``data`` (repeated positions add)
    indices: np.ndarray  # (nnz,) CSC row indices
    indptr: np.ndarray  # (size+1,)

    @classmethod
    def of(cls, rows: np.ndarray, cols: np.ndarray, size: int) -> _Pattern:
        key = cols * size + rows  # column-major: sorted keys are CSC order
        uniq, slot = np.unique(key, return_inverse=True)
        indptr = np.zeros(size + 1, dtype=np.int64)
        np.cumsum(np.bincount(uniq // size, minlength=size), out=indptr[1:])
        return cls(slot.reshape(-1), uniq % size, indptr)


def _compiled_jacobian(scenario: Scenario, gains: CompiledGains, internal_model: bool) -> Jacobian:
    lay = layout(scenario)
    sw = continuous_loop(scenario, internal_model)
    drones = np.arange(lay.n)
    status = np.zeros(lay.n, dtype=np.int64)
    start = jacobian_starts(sw)
    entries = int(start[-1])
    rows = np.full(entries, -1, dtype=np.int64)
    cols = np.full(entries, -1, dtype=np.int64)
    vals = np.zeros(entries)
    a0 = sum(lay.sizes[:3])
    a1 = a0 + lay.n * lay.phi
    threads = thread_count()
    parts = ranges(lay.n, threads)
    kernel: list[Callable[..., int]] = []
    pattern: list[_Pattern] = []  # built from the first call's entries (they never move)

    def jac(t: float, y: np.ndarray) -> scipy.sparse.csc_matrix:
        y = np.ascontiguousarray(y)

        def run(args: GainArgs) -> bool:
            if not kernel:
                kernel.append(
                    bind(swarm_jacobian, y, sw, args, status, start, rows, cols, vals, 0, lay.n)
                )
            call = kernel[0]
            codes = over_ranges(
                lambda lo, hi: call(y, sw, args, status, start, rows, cols, vals, lo, hi),
                parts,
                threads,
            )
            return all(code == OK for code in codes)

        try:
            gains.solve(run, y[a0:a1].reshape(lay.n, lay.phi), drones, status)
        except RiccatiError as exc:
            raise _failed(exc, t) from None
        if not pattern:
            pattern.append(_Pattern.of(rows, cols, lay.size))
        pat = pattern[0]
        data = np.bincount(pat.slot, weights=vals, minlength=pat.indices.size)
        shape = (lay.size, lay.size)
        return scipy.sparse.csc_matrix((data, pat.indices.copy(), pat.indptr.copy()), shape)

    return jac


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
