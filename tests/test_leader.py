"""Minimal polynomial and leader validation."""

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given
from hypothesis import strategies as st

from formflight.core.leader import Leader, companion, minimal_polynomial, paper_leader
from formflight.errors import ScenarioError


def jordan(lam: float, k: int) -> np.ndarray:
    return lam * np.eye(k) + np.eye(k, k=1)


def rot(w: float) -> np.ndarray:
    return np.array([[0.0, w], [-w, 0.0]])


def poly_of_matrix(a: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``S^phi + a_1 S^(phi-1) + ... + a_phi I``."""
    out = np.zeros_like(S)
    for c in np.concatenate([[1.0], a]):
        out = out @ S + c * np.eye(len(S))
    return out


def test_paper_minimal_polynomial():
    lead = paper_leader(0.3)
    assert lead.phi == 4
    np.testing.assert_allclose(lead.alpha0, [0.0, 0.09, 0.0, 0.0], atol=1e-14)


@pytest.mark.parametrize(
    ("S", "expected"),
    [
        (scipy.linalg.block_diag(jordan(0, 3), jordan(0, 1)), [0, 0, 0]),  # s^3
        (scipy.linalg.block_diag(rot(2.0), rot(2.0)), [0, 4.0]),  # repeated: s^2 + 4
        (scipy.linalg.block_diag(rot(1.0), rot(3.0)), np.poly([1j, -1j, 3j, -3j]).real[1:]),
        # real Jordan block of +-0.5i of size 2: (s^2 + 0.25)^2
        (
            np.kron(np.eye(2), rot(0.5)) + np.kron(np.eye(2, k=1), np.eye(2)),
            np.poly([0.5j, 0.5j, -0.5j, -0.5j]).real[1:],
        ),
        (2.5 * np.eye(3), [-2.5]),  # s - 2.5
        (np.zeros((2, 2)), [0.0]),  # s
        (scipy.linalg.block_diag(jordan(1.0, 2), 1.0), [-2.0, 1.0]),  # (s-1)^2
    ],
)
def test_known_minimal_polynomials(S, expected):
    a = minimal_polynomial(S)
    np.testing.assert_allclose(a, expected, atol=1e-9)


@given(
    blocks=st.lists(
        st.tuples(st.sampled_from([0.0, 0.5, 1.0, -0.7]), st.integers(1, 3)),
        min_size=1,
        max_size=4,
    ),
    seed=st.integers(0, 10_000),
)
def test_minimal_polynomial_similarity_invariant(blocks, seed):
    """minpoly(T J T^-1) = prod over eigenvalues of (s - lam)^(largest block)."""
    J = scipy.linalg.block_diag(*[jordan(lam, k) for lam, k in blocks])
    rng = np.random.default_rng(seed)
    T = rng.normal(size=J.shape) + 3 * np.eye(len(J))
    S = T @ J @ np.linalg.inv(T)
    largest: dict[float, int] = {}
    for lam, k in blocks:
        largest[lam] = max(largest.get(lam, 0), k)
    roots = [lam for lam, k in largest.items() for _ in range(k)]
    expected = np.poly(roots)[1:]
    a = minimal_polynomial(S)
    assert a.shape == expected.shape
    np.testing.assert_allclose(a, expected, atol=1e-6)
    assert np.abs(poly_of_matrix(a, S)).max() < 1e-8 * max(1.0, np.abs(S).max()) ** len(a)


def test_companion_characteristic_polynomial():
    c = np.array([0.3, -1.2, 2.0])
    np.testing.assert_allclose(np.poly(companion(c)), [1.0, *c], atol=1e-12)


def test_leader_output_closed_form():
    lead = paper_leader(0.3)
    t = np.linspace(0, 100, 11)
    expected = np.stack([np.zeros_like(t), t, np.sin(0.3 * t)], axis=1)
    np.testing.assert_allclose(lead.output(t), expected, atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"S0": [[-1.0]], "W0": [[1.0], [0.0], [0.0]], "r0": [1.0]}, "leader.S0"),
        ({"S0": [[0.0, 1.0]], "W0": [[1.0], [0.0], [0.0]], "r0": [1.0]}, "leader.S0"),
        ({"S0": [[0.0]], "W0": [[1.0], [0.0]], "r0": [1.0]}, "leader.W0"),
        ({"S0": [[0.0]], "W0": [[1.0], [0.0], [0.0]], "r0": [1.0, 2.0]}, "leader.r0"),
        ({"S0": [[np.nan]], "W0": [[1.0], [0.0], [0.0]], "r0": [1.0]}, "leader.S0"),
        ({"S0": [[0.0]], "W0": [[1.0], [np.inf], [0.0]], "r0": [1.0]}, "leader.W0"),
        ({"S0": [["a"]], "W0": [[1.0], [0.0], [0.0]], "r0": [1.0]}, "leader.S0"),
    ],
)
def test_leader_validation(kwargs, field):
    with pytest.raises(ScenarioError) as info:
        Leader(**kwargs)
    assert info.value.field == field
