"""``formflight check``'s per-drone numbers, batched through the gains layer's compiled path
(``scenario.loop_checks``), against the reference path one drone at a time: scipy's
Riccati solutions (``solver_for(..., "reference")``), one eigenvalue problem per loop, one
margin search per drone.

Tolerances, from the maths:

* gains: both solvers reach a Riccati residual at rounding, so they differ by up to
  ``cond(X) eps`` relative; the bounds of ``tests/test_pairs.py::gains_pair`` (1e-6
  relative, 1e-8 of the largest entry);
* the largest real part of an eigenvalue: by Bauer-Fike, every eigenvalue of ``M + dM``
  lies within ``cond(V) |dM|_2`` of one of ``M`` (``V`` its eigenvectors), and a backward
  stable eigenvalue solver answers for a matrix within ``n eps |M|`` of its own, so the two
  paths' numbers differ by at most ``cond(V) (|dM|_2 + 2 n eps |M|_2)``, with ``dM`` the
  loops' difference ``Bbar (K - K_ref)``, taken from the two paths' gains;
* margins: both searches bisect the same crossing to ``rtol = 1e-4``: equal within
  ``2e-4`` relative.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from unittest.mock import patch

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.core.controller import augmented_system, closed_loop_matrix
from formflight.gains import solver_for
from formflight.scenario import loop_checks, parse_document
from formflight.scenario.checks import check, robustness_margin
from formflight.scenario.loop_checks import loop_gains

EPS = np.finfo(float).eps
PAPER = tomllib.loads((Path(__file__).resolve().parents[1] / "examples/paper.toml").read_text())


def _swarm(seed: int, n: int, kinds: int, isotropic: bool) -> dict:
    """A chain of ``n`` drones drawn from ``kinds`` distinct random drones (drones alike
    share their numbers; the batched path evaluates each distinct one once)."""
    rng = np.random.default_rng(seed)
    e = -rng.uniform(0.2, 4.0, kinds)
    g = rng.uniform(0.3, 3.0, kinds) * rng.choice([-1.0, 1.0], kinds)
    E = e[:, None, None] * np.eye(3)
    G = g[:, None, None] * np.eye(3)
    if not isotropic:
        E = E + 0.3 * rng.normal(size=(kinds, 3, 3))
        G = G + 0.2 * rng.normal(size=(kinds, 3, 3))
    dE = rng.normal(size=(kinds, 3, 3)) * rng.choice([0.0, 0.3, 2.0], (kinds, 1, 1))
    dG = rng.normal(size=(kinds, 3, 3)) * rng.choice([0.0, 0.2, 1.0], (kinds, 1, 1))
    kappa = rng.uniform(0.5, 5.0, kinds)
    pick = rng.integers(0, kinds, n)
    doc = copy.deepcopy(PAPER)
    doc["graph"] = {"generator": "chain", "leader_to": [1]}
    doc["formation"] = {"shape": "line"}
    doc["drones"].update(
        count=n,
        E_nom=E[pick].tolist(),
        Gamma_nom=G[pick].tolist(),
        dE=dE[pick].tolist(),
        dGamma=dG[pick].tolist(),
        p_init={"shape": "line", "spacing": 3.0},
    )
    doc["gains"]["kappa"] = kappa[pick].tolist()
    return doc


def _eig_bound(M: np.ndarray, dM: np.ndarray) -> float:
    """Bauer-Fike: how far the largest real part of an eigenvalue of ``M`` (n, n) and of a
    loop within ``dM`` of it can be apart, both computed by a backward stable solver."""
    V = np.linalg.eig(M)[1]
    n = M.shape[0]
    return float(np.linalg.cond(V) * (np.linalg.norm(dM, 2) + 2 * n * EPS * np.linalg.norm(M, 2)))


@given(
    seed=st.integers(0, 2**31),
    n=st.integers(1, 7),
    kinds=st.integers(1, 4),
    isotropic=st.booleans(),
    threads=st.sampled_from([1, 2]),
    compiled=st.booleans(),
)
def test_batched_check_numbers_equal_the_reference_per_drone(
    seed, n, kinds, isotropic, threads, compiled
):
    """``compiled``: the batch takes the compiled path however few its drones (the check
    takes it from ``COMPILED_FROM`` distinct nominal drones)."""
    spec = parse_document(_swarm(seed, n, kinds, isotropic))
    with patch.object(loop_checks, "COMPILED_FROM", 1 if compiled else loop_checks.COMPILED_FROM):
        report = check(spec, margins=True, threads=threads)
        alpha0 = np.asarray(report.alpha0)
        E, G = np.asarray(spec.E_nom), np.asarray(spec.Gamma_nom)
        dE, dG, kappa = np.asarray(spec.dE), np.asarray(spec.dGamma), np.asarray(spec.kappa)
        K = loop_gains(alpha0, E, G, kappa, np.ones(n, dtype=bool), threads)
    for i, row in enumerate(report.drones):
        K_ref = solver_for(E[i], G[i], kappa[i], "reference")(alpha0)[1]
        np.testing.assert_allclose(K[i], K_ref, rtol=1e-6, atol=1e-8 * np.abs(K_ref).max())
        for got, plant in (
            (row.max_re_nominal, (E[i], G[i])),
            (row.max_re_true, (E[i] + dE[i], G[i] + dG[i])),
        ):
            M = closed_loop_matrix(K_ref, alpha0, *plant)
            Bbar = augmented_system(alpha0, *plant)[1]
            want = np.linalg.eigvals(M).real.max()
            assert got is not None
            assert abs(got - want) <= _eig_bound(M, Bbar @ (K[i] - K_ref))
        want_margin = robustness_margin(K_ref, alpha0, E[i], G[i], dE[i], dG[i])
        assert row.margin is not None
        if np.isinf(want_margin) or want_margin == 0.0:
            assert row.margin == want_margin
        else:
            np.testing.assert_allclose(row.margin, want_margin, rtol=2e-4)


def test_drones_alike_are_solved_once_and_share_their_numbers():
    """Ten drones of five kinds: one batch of at most five gain solves; drones alike get
    the same numbers bit for bit, whatever the thread count."""
    doc = _swarm(3, 10, 5, isotropic=False)
    spec = parse_document(doc)
    with patch.object(loop_checks, "COMPILED_FROM", 1):
        one, two = (check(spec, margins=True, threads=t) for t in (1, 2))
    assert [r.__dict__ for r in one.drones] == [r.__dict__ for r in two.drones]
    keys = [
        (np.asarray(spec.E_nom)[i].tobytes(), np.asarray(spec.dE)[i].tobytes()) for i in range(10)
    ]
    for i in range(10):
        for j in range(10):
            if keys[i] == keys[j] and spec.kappa[i] == spec.kappa[j]:
                assert one.drones[i].max_re_true == one.drones[j].max_re_true


def test_a_drone_whose_equations_fail_is_left_out_alone():
    """``GainSolver.each``: a drone with no stabilising solution (Gamma = 0: no input)
    gets NaN gains and the others theirs, equal to a batch without it."""
    alpha = np.tile([0.0, 0.09, 0.0, 0.0], (5, 1))
    E = np.stack([-2.0 * np.eye(3)] * 5)
    G = np.stack([np.eye(3) * g for g in (1.0, 2.0, 0.0, 0.5, 3.0)])
    kappa = np.ones(5)
    for riccati in ("fast", "reference"):
        L, K, solved = solver_for(E, G, kappa, riccati).each(alpha)
        assert solved.tolist() == [True, True, False, True, True]
        assert np.isnan(K[2]).all() and np.isnan(L[2]).all()
        keep = [0, 1, 3, 4]
        _, K_alone = solver_for(E[keep], G[keep], kappa[keep], riccati)(alpha[keep])
        np.testing.assert_array_equal(K[keep], K_alone)


@settings(max_examples=30, deadline=None)
@given(
    u=st.integers(1, 6),
    seed=st.integers(0, 2**16),
    shared=st.sampled_from(["none", "plant", "gain"]),
)
def test_the_closed_loop_is_abar_plus_bbar_k(u, seed, shared) -> None:  # type: ignore[no-untyped-def]
    """``closed_loop_matrix`` (``Gamma K`` added to ``Abar``'s velocity rows) is ``Abar +
    Bbar K`` to the rounding of three products summed (``3 eps sum_k |Gamma_ik| |K_kj|``),
    batched over the plants, the gains or both."""
    rng = np.random.default_rng(seed)
    alpha0 = rng.uniform(0.0, 2.0, 3)
    E = -2.0 * np.eye(3) + rng.uniform(-0.5, 0.5, (u, 3, 3))
    G = np.eye(3) + rng.uniform(-0.3, 0.6, (u, 3, 3))
    K = rng.standard_normal((u, 3, 18)) * 10.0 ** rng.integers(-2, 3, (u, 1, 1))
    if shared == "plant":
        E, G = E[0], G[0]
    elif shared == "gain":
        K = K[0]
    got = closed_loop_matrix(K, alpha0, E, G)
    Abar, Bbar = augmented_system(alpha0, E, G)
    want = Abar + Bbar @ K
    bound = 3 * np.finfo(float).eps * (np.abs(Bbar) @ np.abs(K))
    assert got.shape == want.shape and np.all(np.abs(got - want) <= bound)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from(["coupled", "per-axis", "isotropic"]),
    st.integers(1, 4),
)
def test_per_axis_loops_have_the_whole_loops_eigenvalues(seed: int, kind: str, phi: int) -> None:
    """``top_real_eig`` against one eigenvalue problem per whole loop, on loops coupled,
    split axis by axis and isotropic, mixed in one batch. The per-axis problems are the
    whole one's eigenvalues exactly (a permutation of a block-diagonal matrix); a backward
    stable solver answers each for a matrix within ``n eps |M|``, so by Bauer-Fike the two
    differ by at most ``cond(V) 2 n eps |M|_2`` (``V`` the whole loop's eigenvectors)."""
    rng = np.random.default_rng(seed)
    n = 6 + 3 * (phi + 1)
    m = n // 3
    order = loop_checks.axis_order(n)
    assert order is not None and sorted(order) == list(range(n))
    back = np.argsort(order)
    c = 6
    own = rng.normal(size=(c, 3, m, m))
    if kind == "isotropic":
        own[:, 1:] = own[:, :1]
    split = np.zeros((c, n, n))
    for a in range(3):
        split[:, a * m : (a + 1) * m, a * m : (a + 1) * m] = own[:, a]
    M = split[:, back][:, :, back]
    if kind == "coupled":
        M[::2, 0, 1] += rng.normal(size=M[::2].shape[0])  # x's position fed by y's
    got = loop_checks.top_real_eig(M)
    lam, V = np.linalg.eig(M)
    want = lam.real.max(axis=-1)
    norm = np.linalg.norm(M, 2, axis=(-2, -1))
    bound = np.linalg.cond(V) * 2 * n * EPS * norm
    assert (np.abs(got - want) <= bound + 1e-300).all(), (got - want, bound)
