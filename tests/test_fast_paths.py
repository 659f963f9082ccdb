"""Fast paths against the plain reference path, on random valid inputs."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formflight.core.zoh import expm_batched, zoh
from formflight.engines import simulate
from formflight.gains import GainSolver
from tests.random_scenarios import random_scenario


@given(
    seed=st.integers(0, 2**31),
    n=st.integers(1, 6),
    phi=st.integers(1, 6),
    isotropic=st.booleans(),
)
def test_gain_solver_fast_equals_reference(seed, n, phi, isotropic):
    rng = np.random.default_rng(seed)
    e = -rng.uniform(0.2, 4.0, n)
    g = rng.uniform(0.3, 3.0, n) * rng.choice([-1.0, 1.0], n)
    E = e[:, None, None] * np.eye(3)
    G = g[:, None, None] * np.eye(3)
    if not isotropic:
        E = E + 0.3 * rng.normal(size=(n, 3, 3))
        G = G + 0.2 * rng.normal(size=(n, 3, 3))
    kappa = rng.uniform(0.5, 5.0, n)
    fast = GainSolver(E, G, kappa, "fast")
    ref = GainSolver(E, G, kappa, "reference")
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


@pytest.mark.parametrize("seed", [1, 3, 4])
def test_fast_simulation_equals_reference_on_random_scenarios(seed):
    """Random graphs, leaders and uncertainties; both paths, tight tolerances."""
    sc = random_scenario(seed, n=3, duration=0.3, rtol=1e-10, atol=1e-12)
    fast = simulate(sc)
    ref = simulate(sc.with_settings(riccati="reference"))
    assert np.abs(fast["p"].values - ref["p"].values).max() < 1e-7
    assert np.abs(fast["alpha"].values - ref["alpha"].values).max() < 1e-9


@given(seed=st.integers(0, 2**31), n=st.integers(1, 12), scale=st.floats(0.0, 60.0))
def test_expm_batched_matches_scipy(seed, n, scale):
    import scipy.linalg

    M = np.random.default_rng(seed).normal(size=(3, n, n)) * scale / max(n, 1)
    ref = np.stack([scipy.linalg.expm(m) for m in M])
    err = np.abs(expm_batched(M) - ref).max(axis=(1, 2)) / np.maximum(
        np.abs(ref).max(axis=(1, 2)), 1
    )
    assert err.max() < 1e-11


def test_zoh_is_exact_for_constant_input():
    import scipy.integrate

    rng = np.random.default_rng(0)
    A, B, u = rng.normal(size=(4, 4)), rng.normal(size=(4, 2)), rng.normal(size=2)
    x0 = rng.normal(size=4)
    Phi, Gam = zoh(A, B, 0.3)
    sol = scipy.integrate.solve_ivp(
        lambda t, x: A @ x + B @ u, (0, 0.3), x0, rtol=1e-12, atol=1e-14
    )
    np.testing.assert_allclose(Phi @ x0 + Gam @ u, sol.y[:, -1], rtol=1e-9, atol=1e-11)
