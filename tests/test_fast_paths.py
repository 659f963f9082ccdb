"""Fast paths against the plain reference path end to end, and the batched exponential.

The compiled mirrors one by one are compared in test_pairs.py."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formflight.core.zoh import expm_batched, zoh
from formflight.engines import simulate
from tests.random_scenarios import random_scenario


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
