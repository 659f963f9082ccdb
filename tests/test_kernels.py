"""The compiled path's own behaviour: chord iterations, caches and memo, failures reported.

The mirrored reference/compiled pairs are compared in test_pairs.py."""

import os
import sys

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formflight.core.care import (
    care_residual,
    solve_care_scipy,
)
from formflight.engines.continuous import closed_loop_rhs, gain_solver, initial_state, layout
from formflight.errors import RiccatiError, SimulationError
from formflight.gains import ChordCare, solver_for
from formflight.kernels import CareCache, Chord, care_chord_batch, packing
from tests.random_scenarios import random_scenario, random_stabilisable


def test_chord_kernel_rejects_a_non_stabilising_solution():
    """Started next to the anti-stabilising solution, the iteration converges there: that
    must be reported as a failure, not returned."""
    rng = np.random.default_rng(4)
    A, B, Q, R = random_stabilisable(rng, 1, 3, 1)
    G = B @ np.linalg.solve(R, np.swapaxes(B, -1, -2))
    # -X_stab of the mirrored equation (A -> -A) is the anti-stabilising solution here
    X_anti = -solve_care_scipy(-A, B, Q, R)
    pack = packing(3)
    ns = pack.iu.size
    cache = CareCache(np.ascontiguousarray(X_anti), np.zeros((1, ns, ns)), np.ones(1, bool), pack)
    A, Q = np.ascontiguousarray(A), np.ascontiguousarray(Q)
    status, _ = care_chord_batch(A, G, Q, cache, np.arange(1), Chord(1e-13, 30, 1e-3))
    assert care_residual(A, B, Q, R, X_anti)[0] < 1e-12  # it is a solution
    assert status[0] == 1


def test_chord_care_repeated_rows_warm_start_in_order():
    """A row seen several times in one call (a time series of one system) is solved in order."""
    rng = np.random.default_rng(5)
    A, B, Q, R = random_stabilisable(rng, 1, 5, 2)
    steps = A + 1e-3 * np.arange(6)[:, None, None] * rng.normal(size=(5, 5))
    B6, Q6, R6 = (np.repeat(x, 6, axis=0) for x in (B, Q, R))
    out = ChordCare("test")(steps, B6, Q6, R6, index=np.zeros(6, dtype=int), size=1)
    np.testing.assert_allclose(out, solve_care_scipy(steps, B6, Q6, R6), rtol=1e-9, atol=1e-10)


def test_chord_care_recovers_from_a_far_jump():
    """After a jump the kept operator is useless: the call must restart, not return junk."""
    rng = np.random.default_rng(2)
    A, B, Q, R = random_stabilisable(rng, 4, 6, 1)
    care = ChordCare("test")
    care(A, B, Q, R)
    A2 = A + 3.0 * rng.normal(size=A.shape)
    out = care(A2, B, Q, R)
    assert care_residual(A2, B, Q, R, out).max() < 1e-12
    assert np.linalg.eigvals(A2 - B @ np.swapaxes(B, -1, -2) / R[0, 0, 0] @ out).real.max() < 0


def test_equal_systems_start_from_one_solve_that_is_each_ones_own() -> None:
    """A restart solves equal systems once: the solution of each system alone; a system
    without a stabilising solution among them is still refused."""
    rng = np.random.default_rng(3)
    A, B, Q, R = random_stabilisable(rng, 3, 5, 2)
    rows = np.array([2, 0, 2, 1, 0, 2])  # six systems, three distinct
    care = ChordCare("test")
    care.ensure(6, 5)
    care.restart(A[rows], B[rows], Q[rows], R[rows], np.arange(6))
    for k, r in enumerate(rows):
        alone = ChordCare("alone")
        alone.ensure(1, 5)
        alone.restart(A[r : r + 1], B[r : r + 1], Q[r : r + 1], R[r : r + 1], np.arange(1))
        # the same solve; a batched and a single eigensolver call may round apart on
        # some BLAS builds, so not bit for bit: to the conditioning of these systems
        np.testing.assert_allclose(care.X[k], alone.X[0], rtol=1e-11, atol=1e-12)
    bad = A[rows].copy()
    bad[3] = np.eye(5)  # unstable and B of that row cannot reach it all: no stabilising X
    Bz = B[rows].copy()
    Bz[3] = 0.0
    with pytest.raises(RiccatiError) as err:
        care.restart(bad, Bz, Q[rows], R[rows], np.arange(10, 16))
    assert err.value.index[0] in range(10, 16)


@given(seed=st.integers(0, 2**31), n=st.integers(1, 5), phi=st.integers(1, 5))
def test_gain_memo_is_exact(seed, n, phi):
    """An alpha seen before gives the very gains it gave then; a new alpha is solved anew."""
    rng = np.random.default_rng(seed)
    E = -rng.uniform(0.5, 3.0, n)[:, None, None] * np.eye(3)
    G = rng.uniform(0.5, 2.0, n)[:, None, None] * np.eye(3)
    kappa = rng.uniform(0.5, 2.0, n)
    fast = solver_for(E, G, kappa, "fast")
    a1 = rng.uniform(-0.5, 0.5, (n, phi))
    a2 = a1 + 1e-5 * rng.normal(size=a1.shape)
    L1, K1 = fast(a1)
    L1b, K1b = fast(a1)
    assert np.array_equal(L1, L1b) and np.array_equal(K1, K1b)  # memo hit: bit for bit
    L2, K2 = fast(a2)
    L2_ref, K2_ref = solver_for(E, G, kappa, "reference")(a2)
    np.testing.assert_allclose(K2, K2_ref, rtol=1e-7, atol=1e-9 * np.abs(K2_ref).max())
    np.testing.assert_allclose(L2, L2_ref, rtol=1e-7, atol=1e-9 * np.abs(L2_ref).max())
    if not np.array_equal(a1, a2):
        assert not np.array_equal(K1, K2)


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


def test_stream_in_small_blocks_equals_in_memory(tmp_path):
    import xarray as xr

    from formflight.engines.sampled import simulate_sampled
    from formflight.results.dataset import VARIABLES, NetCDFStream

    sc = random_scenario(4, n=3, duration=0.5, mode="sampled", rate_hz=40.0)
    mem = simulate_sampled(sc)
    t = sc.simulation.times
    stream = NetCDFStream(tmp_path / "b.nc", sc, t, block_bytes=1)  # one sample per block
    for k in range(t.size):
        stream.write(k, {name: mem[name].values[k] for name in VARIABLES})
    path = stream.close({})
    with xr.open_dataset(path, engine="h5netcdf") as ds:  # separation computed by the stream
        for name in mem.data_vars:
            np.testing.assert_array_equal(ds[name].values, mem[name].values)


@pytest.mark.skipif(not hasattr(os, "posix_fadvise"), reason="no posix_fadvise here")
@pytest.mark.parametrize("large", [True, False])
def test_a_large_stream_drops_its_written_blocks_from_the_page_cache(tmp_path, monkeypatch, large):
    """A block of a stream reserving UNCACHED_FROM or more is dropped once written (small
    streams stay cached), and the results are the same either way."""
    from formflight.engines.sampled import simulate_sampled
    from formflight.results import hdf5_io

    advice: list[int] = []
    real = os.posix_fadvise

    def spy(fd: int, offset: int, length: int, what: int) -> None:
        advice.append(what)
        real(fd, offset, length, what)

    monkeypatch.setattr(hdf5_io, "UNCACHED_FROM", 0 if large else 2**62)
    monkeypatch.setattr(os, "posix_fadvise", spy)
    sc = random_scenario(5, n=3, duration=0.5, mode="sampled", rate_hz=40.0)
    mem = simulate_sampled(sc)
    ds = simulate_sampled(sc, stream_to=tmp_path / "s.nc")
    try:
        for name in mem.data_vars:
            np.testing.assert_array_equal(ds[name].values, mem[name].values)
    finally:
        ds.close()
    assert set(advice) == ({os.POSIX_FADV_DONTNEED} if large else set())
    assert len(advice) == (1 if large else 0)  # the run is one block


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread niceness: Linux")
def test_the_stream_writer_thread_runs_below_the_simulation():
    """Niced, the writer does not take a core from a compute thread mid-tick."""
    import os
    import threading

    from formflight.results.hdf5_io import WRITER_NICE, writer

    def niceness() -> int:
        return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    here = niceness()
    assert writer().submit(niceness).result() == min(19, here + WRITER_NICE)
    assert niceness() == here  # the calling thread keeps its own


def test_semidefinite_test_rejects_indefinite_matrices_with_zero_pivots():
    from formflight.kernels.care import _positive_semidefinite

    def psd(X: np.ndarray) -> bool:
        return _positive_semidefinite(X, np.empty_like(X))

    assert not psd(np.array([[0.0, 1.0], [1.0, 0.0]]))
    assert not psd(np.array([[-1e-13, 1.0], [1.0, 5.0]]))
    assert not psd(np.diag([1.0, -1e-3]))
    assert psd(np.array([[1.0, 1.0], [1.0, 1.0]]))  # singular, >= 0
    assert psd(np.array([[2.0, 0.5], [0.5, 1.0]]))
    assert psd(np.zeros((3, 3)))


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
    fast = solver_for(-2.0 * np.eye(3)[None], np.eye(3)[None], np.ones(1), "fast")
    for step in (0.0, 3.5e-9):
        a = alpha + step
        fast(a)
        A, B, Q, R = observer_care(a)
        X, X_ref = fast._observer.X[:1], solve_care_scipy(A, B, Q, R)
        # A relative Riccati residual is a backward error: rounding alone bounds it by a few
        # n eps whatever cond(X) (1e15 here), and which of two solutions at that level is
        # smaller depends on the machine's rounding. A spoiled polish step is far above it.
        at_rounding = 10 * A.shape[-1] * np.finfo(float).eps
        res, res_ref = care_residual(A, B, Q, R, X)[0], care_residual(A, B, Q, R, X_ref)[0]
        assert res <= max(res_ref, at_rounding)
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


def _memo(at: list[float], prev: list[float], prev2: list[float]):
    """A one-drone GainMemo holding only the alpha history (the rest is not read)."""
    from formflight.kernels import GainMemo

    rows = [np.array([x], dtype=float) for x in (at, prev, prev2)]
    z2, z3 = np.zeros((1, 3)), np.zeros((1, 1, 1))
    return GainMemo(rows[0], z2, z3, rows[1], z3, z3, rows[2], z3, z3)


def test_path_weights_project_on_the_last_step():
    """The predicted warm start's step along alpha's path: the new move projected on the
    last one, within [0, 2]; linear without the formation before, none without a history."""
    from formflight.kernels.drone import _path_weights

    nan = [np.nan] * 3
    memo = _memo([1.0, 0.0, 1.0], [0.0, 0.0, 1.0], nan)
    assert _path_weights(np.array([1.5, 0.0, 1.0]), memo, 0) == (1.5, -0.5, 0.0)
    assert _path_weights(np.array([1.5, 3.0, 1.0]), memo, 0) == (1.5, -0.5, 0.0)  # sideways
    assert _path_weights(np.array([0.5, 0.0, 1.0]), memo, 0) == (1.0, 0.0, 0.0)  # backwards
    assert _path_weights(np.array([9.0, 0.0, 1.0]), memo, 0) == (3.0, -2.0, 0.0)  # at most 2x
    assert _path_weights(np.array([1.5, 0.0, 1.0]), _memo([1.0] * 3, nan, nan), 0) == (1, 0, 0)
    no_step = _memo([1.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 0.0, 1.0])
    assert _path_weights(np.array([1.5, 0.0, 1.0]), no_step, 0) == (1.0, 0.0, 0.0)
    # the move before the last one 6x longer (beyond SPACING): linear
    far = _memo([1.0, 0.0, 1.0], [0.0, 0.0, 1.0], [-6.0, 0.0, 1.0])
    assert _path_weights(np.array([1.5, 0.0, 1.0]), far, 0) == (1.5, -0.5, 0.0)


@given(
    st.floats(0.21, 4.9),  # h2 / h1 (within SPACING)
    st.floats(0.01, 2.0),  # s
    st.floats(1e-6, 1.0),  # h1
    st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),  # a quadratic's coefficients
)
def test_path_weights_are_exact_on_quadratics_along_a_line(ratio, s, h1, coef):
    """Three formations on a line, ``h1`` and ``h2`` apart: the weights extrapolate any
    quadratic in the distance along the path exactly (to the rounding of weights up to
    about 20 in size), and sum to one."""
    from formflight.kernels.drone import _path_weights

    h2 = ratio * h1
    d = np.array([0.6, -0.8, 0.0])  # unit direction
    base = np.array([0.3, 0.1, -0.2])
    at, prev, prev2 = base, base - h1 * d, base - (h1 + h2) * d
    w = _path_weights(base + s * h1 * d, _memo(list(at), list(prev), list(prev2)), 0)
    assert w[2] != 0.0
    assert sum(w) == pytest.approx(1.0, abs=1e-12)

    def f(t: float) -> float:
        return coef[0] + coef[1] * t + coef[2] * t * t

    t = np.array([0.0, -h1, -h1 - h2])  # the three formations' distances
    # the rounding of the weighted sum (sum |w| < 70) and of the distances (from alpha's
    # differences, about 1e-16 each) times the slope
    tol = 1e-12 * (1.0 + sum(abs(c) for c in coef))
    assert float(np.dot(w, [f(x) for x in t])) == pytest.approx(f(s * h1), abs=tol)
