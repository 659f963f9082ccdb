"""The compiled kernels against the plain numpy reference, on random valid inputs."""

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
from formflight.engines.continuous import closed_loop_rhs, gain_solver, initial_state, layout
from formflight.errors import SimulationError
from formflight.gains import ChordCare, GainSolver
from formflight.kernels import care_chord_batch, packing
from tests.random_scenarios import random_scenario


def _stabilisable(rng: np.random.Generator, M: int, n: int, m: int):
    A = rng.normal(size=(M, n, n))
    B = rng.normal(size=(M, n, m))
    Q = np.eye(n) + 0.1 * np.einsum("kij,klj->kil", *(2 * [rng.normal(size=(M, n, n))]))
    R = np.eye(m) * rng.uniform(0.5, 2.0)
    return A, B, Q, np.broadcast_to(R, (M, m, m))


@given(seed=st.integers(0, 2**31), n=st.integers(1, 8), m=st.integers(1, 3))
def test_chord_kernel_reaches_the_stabilising_solution(seed, n, m):
    rng = np.random.default_rng(seed)
    A, B, Q, R = _stabilisable(rng, 3, n, m)
    ref = solve_care_scipy(A, B, Q, R)
    G = B @ np.linalg.solve(R, np.swapaxes(B, -1, -2))
    iu, ju, pos = packing(n)
    # start near the solution (as after an earlier call at nearby parameters)
    X = ref + 1e-4 * np.abs(ref).max(axis=(1, 2), keepdims=True) * rng.normal(size=ref.shape)
    X = np.ascontiguousarray(0.5 * (X + np.swapaxes(X, -1, -2)))
    Jinv = np.zeros((3, iu.size, iu.size))
    fresh = np.ones(3, dtype=bool)
    status, out = care_chord_batch(
        np.ascontiguousarray(A), G, np.ascontiguousarray(Q), X, Jinv, fresh,
        np.arange(3), pos, iu, ju, 1e-13, 30, 1e-3,
    )  # fmt: skip
    assert not fresh.any()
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


def test_chord_kernel_rejects_a_non_stabilising_solution():
    """Started next to the anti-stabilising solution, the iteration converges there: that
    must be reported as a failure, not returned."""
    rng = np.random.default_rng(4)
    A, B, Q, R = _stabilisable(rng, 1, 3, 1)
    G = B @ np.linalg.solve(R, np.swapaxes(B, -1, -2))
    # -X_stab of the mirrored equation (A -> -A) is the anti-stabilising solution here
    X_anti = -solve_care_scipy(-A, B, Q, R)
    iu, ju, pos = packing(3)
    status, _ = care_chord_batch(
        np.ascontiguousarray(A), G, np.ascontiguousarray(Q), np.ascontiguousarray(X_anti),
        np.zeros((1, iu.size, iu.size)), np.ones(1, dtype=bool), np.arange(1),
        pos, iu, ju, 1e-13, 30, 1e-3,
    )  # fmt: skip
    assert care_residual(A, B, Q, R, X_anti)[0] < 1e-12  # it is a solution
    assert status[0] == 1


def test_chord_care_repeated_rows_warm_start_in_order():
    """A row seen several times in one call (a time series of one system) is solved in order."""
    rng = np.random.default_rng(5)
    A, B, Q, R = _stabilisable(rng, 1, 5, 2)
    steps = A + 1e-3 * np.arange(6)[:, None, None] * rng.normal(size=(5, 5))
    B6, Q6, R6 = (np.repeat(x, 6, axis=0) for x in (B, Q, R))
    out = ChordCare("test")(steps, B6, Q6, R6, index=np.zeros(6, dtype=int), size=1)
    np.testing.assert_allclose(out, solve_care_scipy(steps, B6, Q6, R6), rtol=1e-9, atol=1e-10)


def test_chord_care_recovers_from_a_far_jump():
    """After a jump the kept operator is useless: the call must restart, not return junk."""
    rng = np.random.default_rng(2)
    A, B, Q, R = _stabilisable(rng, 4, 6, 1)
    care = ChordCare("test")
    care(A, B, Q, R)
    A2 = A + 3.0 * rng.normal(size=A.shape)
    out = care(A2, B, Q, R)
    assert care_residual(A2, B, Q, R, out).max() < 1e-12
    assert np.linalg.eigvals(A2 - B @ np.swapaxes(B, -1, -2) / R[0, 0, 0] @ out).real.max() < 0


@given(seed=st.integers(0, 2**31), n=st.integers(1, 5), phi=st.integers(1, 5))
def test_gain_memo_is_exact(seed, n, phi):
    """An alpha seen before gives the very gains it gave then; a new alpha is solved anew."""
    rng = np.random.default_rng(seed)
    E = -rng.uniform(0.5, 3.0, n)[:, None, None] * np.eye(3)
    G = rng.uniform(0.5, 2.0, n)[:, None, None] * np.eye(3)
    kappa = rng.uniform(0.5, 2.0, n)
    fast = GainSolver(E, G, kappa, "fast")
    a1 = rng.uniform(-0.5, 0.5, (n, phi))
    a2 = a1 + 1e-5 * rng.normal(size=a1.shape)
    L1, K1 = fast(a1)
    L1b, K1b = fast(a1)
    assert np.array_equal(L1, L1b) and np.array_equal(K1, K1b)  # memo hit: bit for bit
    L2, K2 = fast(a2)
    L2_ref, K2_ref = GainSolver(E, G, kappa, "reference")(a2)
    np.testing.assert_allclose(K2, K2_ref, rtol=1e-7, atol=1e-9 * np.abs(K2_ref).max())
    np.testing.assert_allclose(L2, L2_ref, rtol=1e-7, atol=1e-9 * np.abs(L2_ref).max())
    if not np.array_equal(a1, a2):
        assert not np.array_equal(K1, K2)


@pytest.mark.parametrize("seed", range(8))
def test_compiled_rhs_equals_reference_rhs(seed):
    """The compiled right-hand side against the numpy composition of the per-drone law,
    at random states (isotropic and general nominal plants, random graphs and leaders)."""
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


def test_compiled_rhs_without_internal_model_freezes_z():
    sc = random_scenario(3, n=3)
    lay = layout(sc)
    y = initial_state(sc) + 0.1
    f_fast = closed_loop_rhs(sc, gain_solver(sc, "fast"), internal_model=False)
    f_ref = closed_loop_rhs(sc, gain_solver(sc, "reference"), internal_model=False)
    d_fast = f_fast(0.0, y)
    assert not lay.split(d_fast)[5].any()
    np.testing.assert_allclose(d_fast, f_ref(0.0, y), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("method", ["fast", "reference"])
@pytest.mark.parametrize("where", ["p", "zeta"])
def test_rhs_reports_the_drone_that_blew_up(method, where):
    sc = random_scenario(1, n=4)
    lay = layout(sc)
    y = initial_state(sc)
    part = lay.split(y)[1 if where == "p" else 4]
    part[2] = np.nan if where == "zeta" else 1e12
    f = closed_loop_rhs(sc, gain_solver(sc, method))
    with pytest.raises(SimulationError, match="blew up") as info:
        f(1.5, y)
    assert info.value.drone == 3
    assert info.value.time == 1.5


def test_hamiltonian_restart_matches_scipy_for_the_kernel_operator():
    """The operator the kernel inverts is the numpy reference's lyapunov_operator."""
    rng = np.random.default_rng(9)
    A, B, Q, R = _stabilisable(rng, 2, 4, 1)
    X = solve_care_hamiltonian(A, B, Q, R)
    G = B @ np.swapaxes(B, -1, -2) / R[:, :1, :1]
    iu, ju, pos = packing(4)
    Jinv = np.zeros((2, iu.size, iu.size))
    care_chord_batch(
        np.ascontiguousarray(A), np.ascontiguousarray(G), np.ascontiguousarray(Q),
        np.ascontiguousarray(X), Jinv, np.ones(2, dtype=bool), np.arange(2),
        pos, iu, ju, 1e-13, 30, 1e-3,
    )  # fmt: skip
    assert np.isfinite(Jinv).all()
    np.testing.assert_allclose(
        np.linalg.inv(Jinv), lyapunov_operator(A - G @ X), rtol=1e-7, atol=1e-9
    )


@given(seed=st.integers(0, 2**31), n=st.integers(1, 10), m=st.integers(1, 3))
def test_zoh_kernel_matches_the_numpy_reference(seed, n, m):
    from formflight.core.zoh import zoh
    from formflight.kernels._all import _zoh_into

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


@pytest.mark.parametrize("seed", [0, 2, 5])
@pytest.mark.parametrize("gain_tolerance", [0.0, 1e-4])
def test_compiled_sampled_engine_equals_the_reference_engine(seed, gain_tolerance):
    """Tick for tick, the compiled engine against the numpy composition of the per-drone
    law (random graphs, leaders, uncertainties; isotropic and general nominal plants)."""
    from formflight.engines.sampled import SampledSwarm

    sc = random_scenario(seed, n=5, duration=1.0, mode="sampled", rate_hz=40.0)
    sc = sc.with_settings(gain_tolerance=gain_tolerance)
    fast = SampledSwarm(sc)
    ref = SampledSwarm(sc, gain_solver(sc, "reference"))
    assert fast.compiled and not ref.compiled
    for _ in range(50):
        u_fast, u_ref = fast.step(), ref.step()
        # random equations can be ill conditioned: the two Riccati solvers then agree to
        # ~1e-8 relative (see test_gain_solver_fast_equals_reference)
        np.testing.assert_allclose(u_fast, u_ref, rtol=1e-6, atol=1e-8)
    assert fast.refreshes == ref.refreshes
    for name in ("p", "v", "alpha", "zeta", "z", "r0"):
        a, b = getattr(fast.state, name), getattr(ref.state, name)
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9, err_msg=name)
    assert fast.state.t == pytest.approx(ref.state.t)
    out_f, out_r = fast.outputs(), ref.outputs()
    for name in out_f:
        np.testing.assert_allclose(out_f[name], out_r[name], rtol=1e-6, atol=1e-8)


def test_stream_in_small_blocks_equals_in_memory(tmp_path):
    import xarray as xr

    from formflight.engines.sampled import simulate_sampled
    from formflight.results.dataset import NetCDFStream

    sc = random_scenario(4, n=3, duration=0.5, mode="sampled", rate_hz=40.0)
    mem = simulate_sampled(sc)
    t = sc.simulation.times
    stream = NetCDFStream(tmp_path / "b.nc", sc, t, block_bytes=1)  # one sample per block
    for k in range(t.size):
        stream.write(k, {name: mem[name].values[k] for name in mem.data_vars})
    path = stream.close({})
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        for name in mem.data_vars:
            np.testing.assert_array_equal(ds[name].values, mem[name].values)


def test_semidefinite_test_rejects_indefinite_matrices_with_zero_pivots():
    from formflight.kernels._all import _positive_semidefinite

    assert not _positive_semidefinite(np.array([[0.0, 1.0], [1.0, 0.0]]))
    assert not _positive_semidefinite(np.array([[-1e-13, 1.0], [1.0, 5.0]]))
    assert not _positive_semidefinite(np.diag([1.0, -1e-3]))
    assert _positive_semidefinite(np.array([[1.0, 1.0], [1.0, 1.0]]))  # singular, >= 0
    assert _positive_semidefinite(np.array([[2.0, 0.5], [0.5, 1.0]]))
    assert _positive_semidefinite(np.zeros((3, 3)))


@pytest.mark.parametrize("method", ["Radau", "BDF"])
def test_implicit_integrators_run_on_the_fast_path(method):
    """Their finite-difference Jacobians hand the right-hand side strided columns."""
    from formflight import paper_scenario, simulate

    sc = paper_scenario(2).with_settings(duration=0.2, sample_interval=0.05, method=method)
    fast = simulate(sc)
    ref = simulate(sc.with_settings(riccati="reference"))
    assert np.abs(fast["p"].values - ref["p"].values).max() < 1e-5


def test_ill_conditioned_observer_equation_is_solved_not_rejected():
    """Here the polishing chord step, with an ill-conditioned J, once spoiled a solution
    the Hamiltonian start had already reached (review finding). cond(X) ~ 1e15: the fast
    and scipy solutions differ by ~1e-4 relative, and the fast one has the smaller residual."""
    from formflight.core.observer import observer_care

    alpha = np.array([[-115.38474853, 88.48382451, 46.87722916, 33.88239976]])
    fast = GainSolver(-2.0 * np.eye(3)[None], np.eye(3)[None], np.ones(1), "fast")
    for step in (0.0, 3.5e-9):
        a = alpha + step
        fast(a)
        A, B, Q, R = observer_care(a)
        X, X_ref = fast._observer.X[:1], solve_care_scipy(A, B, Q, R)
        assert care_residual(A, B, Q, R, X)[0] <= care_residual(A, B, Q, R, X_ref)[0]
        assert np.linalg.eigvalsh(X[0]).min() > 0
        np.testing.assert_allclose(X[0, :, 0], X_ref[0, :, 0], rtol=1e-3)


def test_absurd_alpha_is_reported_not_raised_from_numpy():
    sc = random_scenario(1, n=3)
    lay = layout(sc)
    y = initial_state(sc)
    lay.split(y)[3][0] = [1e200 * (-1) ** k for k in range(sc.phi)]
    f = closed_loop_rhs(sc, gain_solver(sc, "fast"))
    with pytest.raises(SimulationError):
        f(0.0, y)
