"""Every compiled mirror (formflight.kernels) against its numpy reference (formflight.core,
the engines' reference paths): one test, parametrised over the pairs of docs/theory.md.

Inputs are a hypothesis space where they are cheap (one matrix, one drone) and fixed seeds
where one example is a whole simulation. Tolerances, with ``eps = 2.2e-16``:

* assembly of system matrices copies and negates entries: exact equality; a product of
  ``k`` terms summed in another order differs by at most ``k eps`` times the sum of the
  magnitudes of its terms;
* matrix exponentials: both are Taylor series truncated below ``2^-56`` relative after
  scaling to 1-norm 1/2 and squared back ``s`` times; rounding grows by ``~2^s``, far below
  ``1e-12`` of the largest entry for the norms drawn here;
* Riccati solutions: the reference (scipy) and the chord iteration each reach a residual
  at rounding, so their solutions differ by up to ``cond(X) eps`` relative; random companion
  matrices give ``cond(X)`` up to ~1e5, hence the ``1e-8``..``1e-6`` relative bounds of the
  gains and of everything computed from them.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formflight.core.care import (
    care_residual,
    lyapunov_operator,
    solve_care_hamiltonian,
    solve_care_scipy,
)
from formflight.core.controller import augmented_system, axis_system, control
from formflight.core.internal_model import internal_model_matrix
from formflight.core.law import ControllerModel, controller_model, controller_tick
from formflight.core.leader import companion
from formflight.core.observer import observer_care
from formflight.core.separation import closest_pairs
from formflight.core.zoh import zoh
from formflight.engines.continuous import closed_loop_rhs, gain_solver, initial_state, layout
from formflight.engines.sampled import SampledSwarm
from formflight.gains import solver_for
from formflight.kernels import Chord, DroneLaw, DroneState, Neighbours, drone_model, drone_tick
from formflight.kernels._args import CareCache
from formflight.kernels.care import _lyapunov_inverse, care_chord_batch, packing
from formflight.kernels.drone import (
    _augmented_system,
    _axis_system,
    _companion_at,
    _innovations,
    _observer_system,
)
from formflight.kernels.drone_zoh import _zoh_into
from formflight.kernels.separation import closest_pairs_grid
from tests.random_scenarios import (
    random_graph,
    random_scenario,
    random_stabilisable,
    with_random_show,
)
from tests.test_batched_fleet import legacy_stream_pair, quadrotor_step_pair

EPS = np.finfo(float).eps
seeds = st.integers(0, 2**31)


def _alpha(rng: np.random.Generator, phi: int) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, phi)


# -- per-drone system matrices --------------------------------------------------------


@given(seed=seeds, phi=st.integers(1, 8))
def companion_pair(seed, phi):
    c = _alpha(np.random.default_rng(seed), phi)
    out = np.zeros((phi, phi))
    _companion_at(out, 0, c, phi)
    np.testing.assert_array_equal(out, companion(c))


@given(seed=seeds, phi=st.integers(1, 8))
def observer_care_pair(seed, phi):
    alpha = _alpha(np.random.default_rng(seed), phi)
    A, B, Q, R = observer_care(alpha)
    Ak, Gk, Qk = (np.empty((phi, phi)) for _ in range(3))
    _observer_system(alpha, Ak, Gk, Qk)
    np.testing.assert_array_equal(Ak, A)
    np.testing.assert_array_equal(Gk, B @ B.T / R[0, 0])
    np.testing.assert_array_equal(Qk, Q)


@given(seed=seeds, phi=st.integers(1, 7))
def internal_model_pair(seed, phi):
    alpha = _alpha(np.random.default_rng(seed), phi)
    g = np.zeros((phi + 1, phi + 1))
    _companion_at(g, 0, alpha, phi + 1)
    np.testing.assert_array_equal(g, internal_model_matrix(alpha))


@given(seed=seeds, phi=st.integers(1, 7))
def controller_systems_pair(seed, phi):
    rng = np.random.default_rng(seed)
    alpha = _alpha(rng, phi)
    e, gamma = -rng.uniform(0.2, 4.0), rng.uniform(0.3, 3.0)
    a, b = axis_system(alpha, np.float64(e), np.float64(gamma))
    n = a.shape[-1]
    Ak, Gk, Qk = (np.empty((n, n)) for _ in range(3))
    _axis_system(alpha, e, gamma, Ak, Gk, Qk)
    np.testing.assert_array_equal(Ak, a)
    np.testing.assert_array_equal(Gk, b @ b.T)  # one product: exact
    np.testing.assert_array_equal(Qk, np.eye(n))
    E, Gam = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    Abar, Bbar = augmented_system(alpha, E, Gam)
    n = Abar.shape[-1]
    Ak, Bk, Gk, Qk = np.empty((n, n)), np.empty((n, 3)), np.empty((n, n)), np.empty((n, n))
    _augmented_system(alpha, E, Gam, Ak, Bk, Gk, Qk)
    np.testing.assert_array_equal(Ak, Abar)
    np.testing.assert_array_equal(Bk, Bbar)
    bound = 3 * EPS * (np.abs(Bbar) @ np.abs(Bbar).T)  # 3-term sums, any order
    assert (np.abs(Gk - Bbar @ Bbar.T) <= bound).all()
    np.testing.assert_array_equal(Qk, np.eye(n))


# -- Riccati ------------------------------------------------------------------------------


@given(seed=seeds, n=st.integers(1, 8), m=st.integers(1, 3))
def care_chord_pair(seed, n, m):
    """The chord kernel reaches the stabilising solution (scipy's) from near it."""
    rng = np.random.default_rng(seed)
    A, B, Q, R = random_stabilisable(rng, 3, n, m)
    ref = solve_care_scipy(A, B, Q, R)
    G = B @ np.linalg.solve(R, np.swapaxes(B, -1, -2))
    # start near the solution (as after an earlier call at nearby parameters)
    X = ref + 1e-4 * np.abs(ref).max(axis=(1, 2), keepdims=True) * rng.normal(size=ref.shape)
    X = np.ascontiguousarray(0.5 * (X + np.swapaxes(X, -1, -2)))
    pack = packing(n)
    ns = pack.iu.size
    cache = CareCache(X, np.zeros((3, ns, ns)), np.ones(3, dtype=bool), pack)
    A, Q = np.ascontiguousarray(A), np.ascontiguousarray(Q)
    status, out = care_chord_batch(A, G, Q, cache, np.arange(3), Chord(1e-13, 30, 1e-3))
    assert not cache.fresh.any()
    ok = status == 0
    # a failure is allowed (the caller then restarts from the Hamiltonian solver) only for
    # badly conditioned equations; whatever is reported converged must be the solution
    cond = np.linalg.cond(ref)
    assert ok[cond < 1e4].all()
    assert (care_residual(A, B, Q, R, out)[ok] < 1e-12).all()
    for k in np.flatnonzero(ok):
        assert np.linalg.eigvals(A[k] - G[k] @ out[k]).real.max() < 0  # the stabilising one
        scale = np.abs(ref[k]).max()
        assert np.abs(out[k] - ref[k]).max() <= 1e-10 * cond[k] * scale


def lyapunov_pair():
    """The operator the kernel inverts is the numpy reference's lyapunov_operator, both at a
    Hamiltonian solution as the chord kernel forms it and on random matrices directly."""
    rng = np.random.default_rng(9)
    A, B, Q, R = random_stabilisable(rng, 2, 4, 1)
    X = solve_care_hamiltonian(A, B, Q, R)
    G = B @ np.swapaxes(B, -1, -2) / R[:, :1, :1]
    pack = packing(4)
    ns = pack.iu.size
    cache = CareCache(np.ascontiguousarray(X), np.zeros((2, ns, ns)), np.ones(2, dtype=bool), pack)
    Ac, Gc, Qc = (np.ascontiguousarray(M) for M in (A, G, Q))
    care_chord_batch(Ac, Gc, Qc, cache, np.arange(2), Chord(1e-13, 30, 1e-3))
    assert np.isfinite(cache.Jinv).all()
    np.testing.assert_allclose(
        np.linalg.inv(cache.Jinv), lyapunov_operator(A - G @ X), rtol=1e-7, atol=1e-9
    )
    for n in (1, 3, 6, 12):  # both branches of lyapunov_operator (SMALL_N = 10)
        Ac = rng.normal(size=(n, n)) - 3 * np.eye(n)
        M = lyapunov_operator(Ac)
        # each entry of M is a sum of at most two entries of Ac: exact, so only the
        # inversion rounds, by cond(M) eps relative
        np.testing.assert_allclose(
            _lyapunov_inverse(Ac, packing(n)) @ M,
            np.eye(M.shape[0]),
            atol=100 * np.linalg.cond(M) * EPS,
        )


@given(
    seed=seeds,
    n=st.integers(1, 6),
    phi=st.integers(1, 6),
    isotropic=st.booleans(),
)
def gains_pair(seed, n, phi, isotropic):
    """The compiled drone_gains (GainSolver "fast") against scipy's solutions per drone."""
    rng = np.random.default_rng(seed)
    e = -rng.uniform(0.2, 4.0, n)
    g = rng.uniform(0.3, 3.0, n) * rng.choice([-1.0, 1.0], n)
    E = e[:, None, None] * np.eye(3)
    G = g[:, None, None] * np.eye(3)
    if not isotropic:
        E = E + 0.3 * rng.normal(size=(n, 3, 3))
        G = G + 0.2 * rng.normal(size=(n, 3, 3))
    kappa = rng.uniform(0.5, 5.0, n)
    fast = solver_for(E, G, kappa, "fast")
    ref = solver_for(E, G, kappa, "reference")
    alpha = rng.uniform(-1.0, 1.0, (n, phi))
    # Random companion matrices can make these equations ill conditioned (cond(X) ~ 1e5
    # for phi = 6): both solvers reach residuals ~1e-16, yet differ by ~1e-8 relative.
    for step in range(3):  # cold start, then warm-started chord iterations
        a = alpha + step * 1e-3 * rng.normal(size=alpha.shape)
        L, K = fast(a)
        L_ref, K_ref = ref(a)
        np.testing.assert_allclose(L, L_ref, rtol=1e-6, atol=1e-9 * np.abs(L_ref).max())
        np.testing.assert_allclose(K, K_ref, rtol=1e-6, atol=1e-8 * np.abs(K_ref).max())
    # a subset refresh (sampled mode) agrees too
    idx = np.arange(n)[::2]
    L_sub, K_sub = fast(alpha[idx], idx)
    np.testing.assert_allclose(L_sub, ref(alpha)[0][idx], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(
        K_sub, ref(alpha)[1][idx], rtol=1e-6, atol=1e-8 * np.abs(K_ref).max()
    )


# -- one drone's sampled-data law -------------------------------------------------------


@given(seed=seeds, n=st.integers(1, 10), m=st.integers(1, 3))
def zoh_pair(seed, n, m):
    rng = np.random.default_rng(seed)
    F = rng.normal(size=(n, n)) * rng.uniform(0.1, 30.0)
    G = rng.normal(size=(n, m))
    dt = float(rng.choice([0.001, 0.01, 0.1]))
    Phi, Gam = np.empty((n, n)), np.empty((n, m))
    _zoh_into(F, G, dt, Phi, Gam)
    Phi_ref, Gam_ref = zoh(F, G, dt)
    scale = max(1.0, np.abs(Phi_ref).max(), np.abs(Gam_ref).max())
    assert np.abs(Phi - Phi_ref).max() < 1e-12 * scale
    assert np.abs(Gam - Gam_ref).max() < 1e-12 * scale


def _drone(rng: np.random.Generator, phi: int) -> tuple:
    alpha = _alpha(rng, phi)
    L = rng.normal(size=phi)
    K = rng.normal(size=(3, 6 + 3 * (phi + 1)))
    degree, mu_z, dt = rng.uniform(0.5, 3.0), rng.uniform(0.5, 3.0), 0.01
    return alpha, L, K, degree, mu_z, dt


@given(seed=seeds, phi=st.integers(1, 6))
def drone_model_pair(seed, phi):
    alpha, L, K, degree, mu_z, dt = _drone(np.random.default_rng(seed), phi)
    m = 2 * phi + 1
    Phi, Gam = np.empty((m, m)), np.empty((m, 2))
    drone_model(alpha, L, degree, mu_z, dt, Phi, Gam)
    ref = controller_model(alpha, L, K, degree, mu_z, dt)
    scale = max(1.0, np.abs(ref.Phi).max(), np.abs(ref.Gam).max())
    assert np.abs(Phi - ref.Phi).max() < 1e-12 * scale  # as zoh_pair
    assert np.abs(Gam - ref.Gam).max() < 1e-12 * scale


@given(seed=seeds, phi=st.integers(1, 6))
def drone_tick_pair(seed, phi):
    rng = np.random.default_rng(seed)
    alpha, L, K, degree, mu_z, dt = _drone(rng, phi)
    model = controller_model(alpha, L, K, degree, mu_z, dt)
    p, v, pf, ip = (rng.normal(size=3) for _ in range(4))
    zeta, z, ia = rng.normal(size=(phi, 3)), rng.normal(size=(3, phi + 1)), rng.normal(size=phi)
    mu_a = rng.uniform(0.5, 3.0)
    u_ref = control(K, p, v, z)
    ref = controller_tick(model, alpha, zeta, z, p, pf, ia, ip, degree, mu_a, dt)
    x = DroneState(p, v, alpha.copy(), zeta.copy(), z.copy())
    u = np.empty(3)
    drone_tick(model.Phi, model.Gam, K, x, ia, ip, DroneLaw(degree, mu_a, mu_z, pf), dt, u)
    # each result is a sum of k products, summed in another order (and exp from another
    # library for alpha's step): at most 4 k eps times the sum of the terms' magnitudes
    m = 2 * phi + 1
    xz = np.abs(np.concatenate([p, v, z.ravel()]))
    assert (np.abs(u - u_ref) <= 4 * xz.size * EPS * (np.abs(K) @ xz)).all()
    s_in = np.abs(np.concatenate([zeta, z.T], axis=0))
    w_in = np.abs(np.stack([ip + degree * zeta[0], p - pf]))
    size = np.abs(model.Phi) @ s_in + np.abs(model.Gam) @ w_in  # (m, 3)
    assert (np.abs(x.zeta - ref[1]) <= 4 * (m + 2) * EPS * size[:phi]).all()
    assert (np.abs(x.z - ref[2]) <= 4 * (m + 2) * EPS * size[phi:].T).all()
    step = np.abs(ref[0] - alpha)
    assert (np.abs(x.alpha - ref[0]) <= 8 * EPS * (np.abs(alpha) + step)).all()


@given(seed=seeds, n=st.integers(1, 8), phi=st.integers(1, 5))
def innovations_pair(seed, n, phi):
    rng = np.random.default_rng(seed)
    graph = random_graph(rng, n)
    alpha, zeta = rng.normal(size=(n, phi)), rng.normal(size=(n, phi, 3))
    alpha0, p0 = rng.normal(size=phi), rng.normal(size=3)
    nb = Neighbours(*graph.in_neighbour_csr, np.ascontiguousarray(graph.leader_weights))
    ref_a, ref_p = graph.innovation(alpha, alpha0), graph.innovation(zeta[:, 0], p0)
    ia, ip = np.empty((1, phi)), np.empty((1, 3))
    weight = np.abs(graph.adjacency[1:]).sum(axis=1)  # sum_j a_ij + a_i0
    for i in range(n):
        _innovations(i, alpha, zeta, alpha0, p0, nb, ia, ip, 0)
        # the same differences, summed in another order: (degree + 1) eps of their size
        bound = (len(graph.in_neighbours(i + 1)) + 2) * EPS * weight[i] * 2
        assert np.abs(ia[0] - ref_a[i]).max() <= bound * max(
            np.abs(alpha).max(), np.abs(alpha0).max()
        )
        assert np.abs(ip[0] - ref_p[i]).max() <= bound * max(np.abs(zeta).max(), np.abs(p0).max())


# -- whole-swarm loops ---------------------------------------------------------------------


def swarm_rhs_pair():
    """The compiled right-hand side against the numpy composition of the per-drone law,
    at random states (isotropic and general nominal plants, random graphs and leaders),
    and without internal model (z frozen)."""
    for seed in range(8):
        sc = random_scenario(seed, n=int(np.random.default_rng(seed).integers(1, 7)))
        lay = layout(sc)
        rng = np.random.default_rng(100 + seed)
        f_fast = closed_loop_rhs(sc, gain_solver(sc, "fast"))
        f_ref = closed_loop_rhs(sc, gain_solver(sc, "reference"))
        y = initial_state(sc)
        for k in range(4):
            yk = y + (0.0 if k == 0 else 0.3) * rng.normal(size=y.shape)
            alpha = lay.split(yk)[3]
            alpha[:] = sc.leader.alpha0 + 0.1 * rng.normal(size=alpha.shape) * (k > 0)
            d_fast, d_ref = f_fast(float(k), yk), f_ref(float(k), yk)
            scale = np.abs(d_ref).max()
            np.testing.assert_allclose(d_fast, d_ref, rtol=1e-8, atol=1e-10 * scale)
    sc = random_scenario(3, n=3)
    lay = layout(sc)
    y = initial_state(sc) + 0.1
    f_fast = closed_loop_rhs(sc, gain_solver(sc, "fast"), internal_model=False)
    f_ref = closed_loop_rhs(sc, gain_solver(sc, "reference"), internal_model=False)
    d_fast = f_fast(0.0, y)
    assert not lay.split(d_fast)[5].any()
    np.testing.assert_allclose(d_fast, f_ref(0.0, y), rtol=1e-8, atol=1e-10)


def sampled_swarm_pair():
    """Tick for tick, the compiled engine (swarm_refresh, swarm_innovations, swarm_drones)
    against the numpy composition of the per-drone law (random graphs, leaders, uncertainties;
    isotropic and general nominal plants), refreshing on every change or on a tolerance."""
    for seed in (0, 2, 5):
        for gain_tolerance in (0.0, 1e-4):
            sc = random_scenario(seed, n=5, duration=1.0, mode="sampled", rate_hz=40.0)
            sc = sc.with_settings(gain_tolerance=gain_tolerance)
            fast = SampledSwarm(sc)
            ref = SampledSwarm(sc, gain_solver(sc, "reference"))
            assert fast.gains.name == "fast" and ref.gains.name == "reference"
            for _ in range(50):
                u_fast, u_ref = fast.step(), ref.step()
                # random equations can be ill conditioned: the two Riccati solvers then
                # agree to ~1e-8 relative (gains_pair)
                np.testing.assert_allclose(u_fast, u_ref, rtol=1e-6, atol=1e-8)
            assert fast.refreshes == ref.refreshes
            for name in ("p", "v", "alpha", "zeta", "z", "r0"):
                a, b = getattr(fast.state, name), getattr(ref.state, name)
                np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9, err_msg=name)
            assert fast.state.t == pytest.approx(ref.state.t)
            out_f, out_r = fast.outputs(), ref.outputs()
            for name in out_f:
                np.testing.assert_allclose(out_f[name], out_r[name], rtol=1e-6, atol=1e-8)
            assert isinstance(fast.model, ControllerModel)


def sampled_show_pair():
    """The compiled tick against the reference tick in a show (moving slots written into
    the offsets the kernels read, the feedforward added to the command and the plant), each
    feedforward, through two entries (one of them mid-transition at the end)."""
    for seed, feedforward in ((1, "slot"), (4, "model"), (6, "none")):
        sc = random_scenario(seed, n=5, duration=1.5, mode="sampled", rate_hz=40.0)
        sc = with_random_show(sc, seed, feedforward)
        fast = SampledSwarm(sc)
        ref = SampledSwarm(sc, gain_solver(sc, "reference"))
        for _ in range(50):
            np.testing.assert_allclose(fast.step(), ref.step(), rtol=1e-6, atol=1e-8)
        for name in ("p", "v", "alpha", "zeta", "z"):
            a, b = getattr(fast.state, name), getattr(ref.state, name)
            np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9, err_msg=name)
        out_f, out_r = fast.outputs(), ref.outputs()
        assert "p_f" in out_f and "slot" in out_f
        for name in out_f:
            np.testing.assert_allclose(out_f[name], out_r[name], rtol=1e-6, atol=1e-8)


def continuous_show_pair():
    """The compiled right-hand side against the reference one in a show, at times before,
    inside and after the transitions (the offsets p_f(t) and the feedforward's Gamma u_ff)."""
    for seed in range(3):
        sc = with_random_show(random_scenario(seed, n=4), seed, ("slot", "model", "none")[seed])
        f_fast = closed_loop_rhs(sc, gain_solver(sc, "fast"))
        f_ref = closed_loop_rhs(sc, gain_solver(sc, "reference"))
        y = initial_state(sc) + 0.1
        for t in (0.1, 0.3, 0.65, 0.9, 1.5):
            d_fast, d_ref = f_fast(t, y), f_ref(t, y)
            scale = np.abs(d_ref).max()
            np.testing.assert_allclose(d_fast, d_ref, rtol=1e-8, atol=1e-10 * scale)


def saturate_pair():
    """The kernels' per-drone clip against ``plants.Actuation.saturate``, both kinds, on
    random commands and limits (inside, on and beyond the limit)."""
    from formflight.kernels.swarm import _saturate
    from formflight.plants import Actuation

    rng = np.random.default_rng(11)
    for kind in ("norm", "axis"):
        u = rng.normal(scale=10.0, size=(200, 3))
        limit = rng.uniform(0.1, 20.0, size=200)
        u[:5] = limit[:5, None] * np.eye(3)[[0, 1, 2, 0, 1]]  # exactly at the limit
        ref, clipped = Actuation(limit, kind).saturate(u)
        for i in range(u.shape[0]):
            ui = u[i].copy()
            assert _saturate(ui, limit[i], kind == "axis") == clipped[i]
            np.testing.assert_allclose(ui, ref[i], rtol=1e-15, atol=0)


# -- separation ---------------------------------------------------------------------


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 400),
    layout=st.sampled_from(["ball", "plane", "line", "clusters", "lattice"]),
)
def separation_pair(seed, n, layout):
    """The grid's hard cases: flat and thin swarms (a thin axis), far-apart clusters (the
    first cells too fine: they coarsen), exact lattices (ties, pairs on cell borders)."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(2, n, 3)) * 20.0
    if layout == "plane":
        p[..., 2] = 0.0
    elif layout == "line":
        p[..., 1:] = 1e-9 * p[..., 1:]
    elif layout == "clusters":
        p = 1e-3 * p
        p[:, n // 2 :] += 1e4
    elif layout == "lattice":
        side = int(np.ceil(n ** (1 / 3)))
        p[:] = 5.0 * np.stack(np.unravel_index(np.arange(n), (side,) * 3), -1)
    dist, pair = closest_pairs_grid(p)
    want, _ = closest_pairs(p, "pairs")
    np.testing.assert_allclose(dist, want, rtol=1e-12)
    for t in range(2):
        i, j = pair[t]
        assert 0 <= i < j < n
        # the pair's own distance (numpy may sum the three squares in another order)
        assert np.sqrt(np.sum((p[t, i] - p[t, j]) ** 2)) == pytest.approx(dist[t], rel=4 * EPS)


def safety_filter_pair():
    """The barrier filter on random swarms (crowded, some drones limited, the keep-out
    stretched): the commands the compiled filter keeps or changes are the reference's to
    the least-distance solver's accuracy (both solve the same strictly convex problem
    exactly: NNLS to ``1e-9`` relative; the hypothesis space is ``tests/test_safety.py``'s);
    the conditioning of the law's internal model is the reference's bit for bit (the same
    cofactors in the same order)."""
    from formflight.kernels.safety_condition import condition_range
    from formflight.safety import KEPT, BarrierFilter, BarrierParams, SafetyFilter
    from formflight.safety.barrier import CHANGED
    from formflight.safety.conditioning import condition_model, input_columns

    for seed, n, u_max, norm in ((1, 40, 4.0, True), (2, 25, None, False), (3, 60, 6.0, False)):
        rng = np.random.default_rng(seed)
        p, v, u = (
            rng.uniform(0, 4, (n, 3)),
            rng.normal(size=(n, 3)) * 2,
            rng.normal(size=(n, 3)) * 5,
        )
        E = -np.eye(3) * rng.uniform(0.5, 2, (n, 1, 1))
        G = np.eye(3) * rng.uniform(0.5, 2, (n, 1, 1)) + rng.normal(size=(n, 3, 3)) * 0.05
        spec = BarrierFilter(sensing_radius=1.5, vertical_stretch=1.0 + seed % 2, accel_margin=0.1)
        lim = None if u_max is None else np.full(n, u_max)
        prm = BarrierParams.resolve(spec, 0.3, E, G, lim, norm, 0.01)
        model = (E, G, rng.normal(size=(n, 3)) * 0.3)
        ref = SafetyFilter(prm, compiled=False).apply(p, v, u, model)
        comp = SafetyFilter(prm, compiled=True).apply(p, v, u, model)
        same = ref.status == comp.status  # (a status may flip on a rule met within rounding)
        unique = same & np.isin(ref.status, (KEPT, CHANGED))  # (the rest: a bisection's end)
        assert same.mean() >= 0.9 and (ref.status[unique] == CHANGED).any()
        scale = 1.0 + np.abs(u).max() + np.abs(ref.u).max()
        assert np.abs(ref.u[unique] - comp.u[unique]).max() <= 1e-7 * scale
        phi = 1 + seed
        z = rng.normal(size=(n, 3, phi + 1))
        K = rng.normal(size=(n, 3, 6 + 3 * (phi + 1)))
        K[:, :, input_columns(K.shape[-1], phi)] += 5.0 * np.eye(3)
        which = ref.status != KEPT
        want, got = z.copy(), z.copy()
        condition_model(want, K, ref.u - u, which, u)
        condition_range(got, K, ref.u - u, which, u, 0, n)
        assert np.array_equal(want, got)


#: reference / compiled mirror: the check (docs/theory.md lists the same pairs)
PAIRS: dict[str, Callable[[], None]] = {
    "companion / _companion_at": companion_pair,
    "observer_care / _observer_system": observer_care_pair,
    "axis_system + augmented_system / _axis_system + _augmented_system": controller_systems_pair,
    "internal_model_matrix / _companion_at": internal_model_pair,
    "zoh / _zoh_into": zoh_pair,
    "controller_model / drone_model": drone_model_pair,
    "controller_tick + control / drone_tick": drone_tick_pair,
    "Graph.innovation / _innovations": innovations_pair,
    "lyapunov_operator / _lyapunov_inverse": lyapunov_pair,
    "solve_care_scipy / care_chord": care_chord_pair,
    "observer_riccati + controller_riccati / drone_gains": gains_pair,
    "drone_rates + plant_rates / swarm_rhs": swarm_rhs_pair,
    "SampledSwarm reference tick / swarm_refresh + swarm_drones": sampled_swarm_pair,
    "SampledSwarm reference tick / compiled tick, in a show": sampled_show_pair,
    "closed_loop_rhs reference / swarm_rhs, in a show": continuous_show_pair,
    "Actuation.saturate / _saturate": saturate_pair,
    "closest_pairs / closest_pairs_grid": separation_pair,
    "filter_commands + condition_model / filter_range + condition_range": safety_filter_pair,
    "RotorPyFleet(integrator='RK4') / fleet_advance": quadrotor_step_pair,
    "numpy RandomState (legacy) / kernels.mt19937": legacy_stream_pair,
}


@pytest.mark.parametrize("check", PAIRS.values(), ids=PAIRS.keys())
def test_compiled_mirror_equals_reference(check: Callable[[], None]) -> None:
    check()
