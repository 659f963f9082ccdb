"""Continuous mode for large swarms: the right-hand side and the frozen-gain Jacobian over
threads (the numbers of one thread bit for bit), the Jacobian against finite differences
of the compiled right-hand side with the gains held, its pattern fixed and O(N), and the
implicit integrators that use it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from benchmarks._swarms import random_sparse_swarm
from formflight.core.controller import control
from formflight.engines import simulate
from formflight.engines.continuous import (
    closed_loop_jacobian,
    closed_loop_rhs,
    continuous_loop,
    gain_solver,
    initial_state,
    layout,
)
from formflight.engines.threads import PARALLEL_MIN_DRONES, compute_threads, ranges
from formflight.errors import SimulationError
from formflight.kernels import jacobian_starts, swarm_jacobian
from formflight.plants.limits import Actuation
from formflight.scenario.model import Scenario
from tests.random_scenarios import random_scenario

EPS = np.finfo(float).eps


@pytest.mark.parametrize("method", ["DOP853", "BDF"])
def test_two_threads_give_the_numbers_of_one(method: str) -> None:
    sc = random_sparse_swarm(
        PARALLEL_MIN_DRONES + 88, duration=0.3, sample_interval=0.1, method=method
    )
    with compute_threads(1):
        one = simulate(sc)
    with compute_threads(2):
        two = simulate(sc)
    for name in ("p", "v", "u", "alpha", "p_hat"):
        np.testing.assert_array_equal(one[name].values, two[name].values, err_msg=name)
    for key in ("nfev", "njev", "nlu"):
        assert one.attrs[key] == two.attrs[key], key
    assert (one.attrs["njev"] > 0) == (method == "BDF")
    assert np.abs(one["p"].values[-1] - one["p"].values[0]).min() > 0  # every drone flew
    assert len(ranges(sc.n_drones, 2)) == 2  # the two-thread run was cut in two


def test_a_blow_up_names_the_first_drone_whatever_the_threads() -> None:
    """Each range checks its own drones before any gains; the error is the one thread's:
    the first blown-up drone, or the leader when no drone is."""
    n = PARALLEL_MIN_DRONES + 88
    sc = random_sparse_swarm(n, duration=1.0)
    lay = layout(sc)
    y = initial_state(sc)
    p = lay.split(y)[1]
    p[n - 10, 0] = 1e12  # in the second range
    p[n // 2 - 5, 1] = np.nan  # in the first
    leader = initial_state(sc)
    leader[0] = np.inf
    for threads in (1, 2):
        with compute_threads(threads):
            f = closed_loop_rhs(sc, gain_solver(sc, "fast"))
        with pytest.raises(SimulationError) as err:
            f(0.0, y)
        assert err.value.drone == n // 2 - 4
        with pytest.raises(SimulationError, match="leader"):
            f(0.0, leader)


def _state(sc: Scenario, rng: np.random.Generator) -> np.ndarray:
    """A random state with non-zero observer and internal-model states (the bilinear terms
    of the companion matrices are then visible)."""
    lay = layout(sc)
    y = initial_state(sc)
    _, _, _, alpha, zeta, z = lay.split(y)
    alpha[:] = sc.leader.alpha0 + rng.normal(scale=0.2, size=alpha.shape)
    zeta[:] = rng.normal(scale=2.0, size=zeta.shape)
    z[:] = rng.normal(scale=2.0, size=z.shape)
    y[: lay.q] += rng.normal(size=lay.q)
    return y


def _limited(sc: Scenario, y: np.ndarray, kind: str, rng: np.random.Generator) -> Scenario:
    """``sc`` with limits at half the drones' current command (and none on the others),
    kept away from the limit's kink by 20 % so that a finite difference stays on one side."""
    lay = layout(sc)
    _, p, v, alpha, _, z = lay.split(y)
    _, K = gain_solver(sc, "reference")(alpha)
    u = control(K, p, v, z)
    size = np.linalg.norm(u, axis=-1) if kind == "norm" else np.abs(u).max(axis=-1)
    u_max = np.where(rng.random(sc.n_drones) < 0.5, 0.5 * size, np.inf)
    if kind == "axis":  # no component near the limit
        near = np.abs(np.abs(u) / u_max[:, None] - 1.0) < 0.2
        u_max[near.any(axis=-1)] = np.inf
    return replace(sc, actuation=Actuation(u_max, kind, "conditional"))  # type: ignore[arg-type]


def _frozen_fd(sc: Scenario, y: np.ndarray, h_rel: float) -> tuple[np.ndarray, ...]:
    """The analytic Jacobian at ``y``, and central differences of the compiled right-hand
    side with every drone's gains held at their values at ``y`` (the memo is told that the
    perturbed ``alpha`` is the one they were formed at, so :func:`kernels.drone_gains`
    reuses them); also ``f(y)`` and the steps."""
    gains = gain_solver(sc, "fast")
    f = closed_loop_rhs(sc, gains)
    jac = closed_loop_jacobian(sc, gains)
    assert jac is not None
    f0 = f(0.0, y)
    J = jac(0.0, y).toarray()
    memo = gains.kernel_args().memo
    L, K = memo.L.copy(), memo.K.copy()
    lay = layout(sc)

    def held(x: np.ndarray) -> np.ndarray:
        memo.alpha_at[:] = lay.split(x)[3]
        memo.L[:], memo.K[:] = L, K
        return f(0.0, x)

    h = h_rel * np.maximum(1.0, np.abs(y))
    fd = np.empty_like(J)
    for j in range(y.size):
        step = np.zeros_like(y)
        step[j] = h[j]
        fd[:, j] = (held(y + step) - held(y - step)) / (2.0 * h[j])
    return J, fd, f0, h


@pytest.mark.parametrize("seed", range(6))
def test_jacobian_matches_finite_differences_with_gains_frozen(seed: int) -> None:
    """With the gains held the loop is linear in each coordinate (bilinear in ``alpha`` and
    ``zeta``/``z``), so a central difference is exact up to rounding, about
    ``eps (|J| |y| + |f|) / h`` per row; the saturation's curvature adds ``O(h^2)``. Dropping
    a bilinear term would miss by ``|zeta|, |z| ~ 1``."""
    rng = np.random.default_rng(seed)
    sc = random_scenario(seed, n=int(rng.integers(2, 6)))
    y = _state(sc, rng)
    if seed % 3:
        sc = _limited(sc, y, "norm" if seed % 3 == 1 else "axis", rng)
    h_rel = 1e-5
    J, fd, f0, h = _frozen_fd(sc, y, h_rel)
    rounding = 1e3 * EPS * (np.abs(J) @ np.abs(y) + np.abs(f0) + 1.0) / h.min()
    curvature = 1e-6 * np.abs(J).max()  # (h |K| / |u|)^2 relative, |u| beyond the limit
    err = np.abs(J - fd)
    assert (err <= rounding[:, None] + curvature).all(), err.max()
    # the bilinear alpha columns are there and matter
    lay = layout(sc)
    a0 = lay.q + 6 * lay.n
    assert np.abs(J[:, a0 : a0 + lay.n * lay.phi]).max() > 0.1


def test_pattern_is_fixed_and_grows_like_n() -> None:
    """The kernel writes the same (row, column) entries at any state, limits or not, and
    their number per drone does not grow with the swarm (mean in-degree ~1.5 here)."""
    per_drone = []
    for n in (64, 256, 1024):
        sc = random_sparse_swarm(n, duration=1.0)
        gains = gain_solver(sc, "fast")
        jac = closed_loop_jacobian(sc, gains)
        assert jac is not None
        J = jac(0.0, initial_state(sc))
        per_drone.append((J.nnz - sc.leader.q**2) / n)
        assert J.shape == (layout(sc).size,) * 2
    assert max(per_drone) < 1.1 * min(per_drone), per_drone
    # a drone hearing two drones and the leader (phi = q = 4): p' 3, v' 3 x (6 + 3 (phi+1)),
    # alpha' 3 phi, zeta' 3 ((phi-1) + 3 phi + 2 phi + phi q), z' 3 (3 phi + 2)
    phi = q = 4
    bound = 3 + 3 * (6 + 3 * (phi + 1)) + 3 * phi + 3 * (6 * phi - 1 + phi * q) + 3 * (3 * phi + 2)
    assert max(per_drone) <= bound

    rng = np.random.default_rng(1)
    sc = random_scenario(4, n=5)
    y1, y2 = _state(sc, rng), _state(sc, rng)
    seen = []
    for sc_k, y in ((sc, y1), (_limited(sc, y2, "norm", rng), y2)):
        gains = gain_solver(sc_k, "fast")
        closed_loop_rhs(sc_k, gains)(0.0, y)  # forms the gains
        sw = continuous_loop(sc_k)
        start = jacobian_starts(sw)
        rows, cols = np.full(start[-1], -1), np.full(start[-1], -1)
        status = np.zeros(sc.n_drones, dtype=np.int64)
        args = (y, sw, gains.kernel_args(), status, start, rows, cols, np.zeros(start[-1]))
        assert swarm_jacobian(*args, 0, sc.n_drones) == 0
        assert rows.min() >= 0 and cols.min() >= 0  # every entry written
        seen.append((rows, cols))
    np.testing.assert_array_equal(seen[0][0], seen[1][0])
    np.testing.assert_array_equal(seen[0][1], seen[1][1])


def test_implicit_runs_agree_with_dop853_and_count_their_work() -> None:
    sc = random_scenario(7, n=5, duration=3.0)
    ref = simulate(sc)
    assert ref.attrs["njev"] == 0 and ref.attrs["nlu"] == 0
    for method in ("Radau", "BDF"):
        run = simulate(sc.with_settings(method=method))
        assert run.attrs["njev"] >= 1 and run.attrs["nlu"] >= 1
        # both at rtol 1e-8 against the metres-sized positions
        assert np.abs(run["p"].values - ref["p"].values).max() < 1e-4


def test_an_implicit_run_is_prepared_with_its_jacobian() -> None:
    from formflight.engines import compile as kernels_compile

    sc = random_scenario(2, n=3, method="BDF")
    said: list[str] = []
    kernels_compile.prepare([sc], notice=said.append)
    assert kernels_compile._in_memory("implicit") and kernels_compile._in_memory("continuous")


def test_the_reference_path_keeps_scipy_finite_differences() -> None:
    sc = random_scenario(2, n=3)
    assert closed_loop_jacobian(sc, gain_solver(sc, "reference")) is None
