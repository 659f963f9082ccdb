"""Riccati solvers: residuals, definiteness, stabilisation, and fast == reference."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formflight.core.care import (
    care_residual,
    check_solution,
    lyapunov_kron,
    newton_care,
    solve_care_hamiltonian,
    solve_care_scipy,
)
from formflight.core.controller import (
    augmented_system,
    controller_riccati,
    feedback_gain,
    structured_gain,
)
from formflight.core.observer import observer_riccati
from formflight.errors import RiccatiError

alphas = st.lists(st.floats(-3.0, 3.0), min_size=1, max_size=6).map(np.array)


def _random_system(seed: int, n: int, m: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    return A, B, np.eye(n), np.eye(m)


@given(seed=st.integers(0, 2**31), n=st.integers(1, 8), m=st.integers(1, 3))
def test_hamiltonian_matches_scipy(seed, n, m):
    A, B, Q, R = _random_system(seed, n, m)
    X_ref = solve_care_scipy(A, B, Q, R)
    X = solve_care_hamiltonian(A, B, Q, R)
    assert care_residual(A, B, Q, R, X) < 1e-10
    np.testing.assert_allclose(X, X_ref, rtol=1e-7, atol=1e-9 * np.abs(X_ref).max())
    assert np.linalg.eigvalsh(X).min() > 0  # positive definite (Q > 0)
    closed = A - B @ np.linalg.solve(R, B.T) @ X
    assert np.linalg.eigvals(closed).real.max() < 0  # stabilising


def test_batched_solvers_agree_on_stacks():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 2, 5, 5))
    B = rng.normal(size=(4, 2, 5, 2))
    Q, R = np.eye(5), np.eye(2)
    np.testing.assert_allclose(
        solve_care_hamiltonian(A, B, Q, R), solve_care_scipy(A, B, Q, R), rtol=1e-7, atol=1e-9
    )


def test_newton_converges_from_nearby_guess():
    A, B, Q, R = _random_system(11, 6, 2)
    X = solve_care_scipy(A, B, Q, R)
    guess = X + 1e-3 * np.eye(6)
    X1 = newton_care(A, B, Q, R, guess, iterations=1)
    X3 = newton_care(A, B, Q, R, guess, iterations=3)
    assert np.abs(X1 - X).max() < np.abs(guess - X).max() ** 1.5  # quadratic convergence
    assert care_residual(A, B, Q, R, X3) < 1e-13


def test_lyapunov_kron():
    rng = np.random.default_rng(0)
    Ac = rng.normal(size=(3, 5, 5)) - 4 * np.eye(5)
    C = rng.normal(size=(3, 5, 5))
    C = C + np.swapaxes(C, -1, -2)
    X = lyapunov_kron(Ac, C)
    res = np.swapaxes(Ac, -1, -2) @ X + X @ Ac + C
    assert np.abs(res).max() < 1e-11


def test_check_solution_rejects_wrong_answer():
    A, B, Q, R = _random_system(5, 4, 1)
    X = np.stack([solve_care_scipy(A, B, Q, R), np.eye(4)])
    with pytest.raises(RiccatiError) as info:
        check_solution(np.stack([A, A]), np.stack([B, B]), Q, R, X, "test")
    assert info.value.index == (1,)


@given(alpha=alphas)
def test_observer_riccati(alpha):
    """Sigma S^T + S Sigma - Sigma W^T W Sigma + I = 0 and Sigma > 0, both paths."""
    phi = alpha.size
    ref = observer_riccati(alpha, solve_care_scipy)
    fast = observer_riccati(alpha, solve_care_hamiltonian)
    from formflight.core.leader import companion

    S = companion(alpha)
    W = np.eye(1, phi)
    res = ref @ S.T + S @ ref - ref @ W.T @ W @ ref + np.eye(phi)
    assert np.abs(res).max() < 1e-8 * max(1.0, np.abs(ref).max()) ** 2
    assert np.linalg.eigvalsh(ref).min() > 0
    np.testing.assert_allclose(fast, ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())


@given(
    alpha=alphas,
    e=st.floats(-5.0, 2.0),
    gamma=st.floats(0.2, 5.0) | st.floats(-5.0, -0.2),
    kappa=st.floats(0.5, 10.0),
)
def test_structured_gain_equals_full(alpha, e, gamma, kappa):
    """The 3 x (2+m) split is exact when E^o = e I3, Gamma^o = gamma I3."""
    E, G = e * np.eye(3), gamma * np.eye(3)
    Lam, Bbar = controller_riccati(alpha, E, G, solve_care_scipy)
    K_full = feedback_gain(Lam, Bbar, kappa)
    K_fast = structured_gain(alpha, np.float64(e), np.float64(gamma), kappa)
    np.testing.assert_allclose(K_fast, K_full, rtol=1e-7, atol=1e-8 * np.abs(K_full).max())


@given(alpha=alphas, kappa=st.floats(0.5, 20.0), seed=st.integers(0, 2**31))
def test_nominal_closed_loop_hurwitz_for_kappa_at_least_half(alpha, kappa, seed):
    """Abar + Bbar K is Hurwitz for every kappa >= 1/2 (paper Section 4.3)."""
    rng = np.random.default_rng(seed)
    E = rng.normal(size=(3, 3))
    G = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    Lam, Bbar = controller_riccati(alpha, E, G, solve_care_hamiltonian)
    Abar, _ = augmented_system(alpha, E, G)
    K = feedback_gain(Lam, Bbar, kappa)
    assert np.linalg.eigvals(Abar + Bbar @ K).real.max() < 0
