"""Actuator limits in the continuous engine (``scenario.actuation``).

The plant's ``v'`` takes the saturated command (``"norm"``: scaled to ``u_max``, its
direction kept; ``"axis"``: each component clipped) and with ``anti_windup =
"conditional"`` a drone's ``z' = 0`` while its command is beyond its limit. Held here: the
compiled right-hand side against the numpy reference, the unlimited path unchanged bit for
bit, the limit honoured along a run, the run against the sampled engine at a high rate, and
what a tight limit does to the paper's open-loop unstable drones.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.integrate

from formflight.engines.continuous import (
    closed_loop_rhs,
    gain_solver,
    initial_state,
    layout,
    simulate_continuous,
)
from formflight.engines.sampled import simulate_sampled
from formflight.errors import SimulationError
from formflight.plants.limits import Actuation
from formflight.scenario.model import Scenario, paper_scenario
from tests.random_scenarios import random_scenario

#: the paper's scenario over a short transient; its drones meet u_max = 40 m/s^2 early on
SHORT = paper_scenario(1).with_settings(duration=5.0)
LIMIT = 40.0


def limited(sc: Scenario, u_max, kind: str = "norm", anti_windup: str = "none") -> Scenario:
    u = np.broadcast_to(np.asarray(u_max, dtype=float), (sc.n_drones,))
    return replace(sc, actuation=Actuation(u.copy(), kind, anti_windup))  # type: ignore[arg-type]


def applied(sc: Scenario, y: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """The command (..., N, 3) that reached the plant: ``Gamma^-1 (v' - E v)``."""
    lay = layout(sc)
    v, v_dot = lay.split(y)[2], lay.split(dy)[2]
    rhs = v_dot - np.einsum("nij,...nj->...ni", sc.plant.E, v)
    return np.einsum("nij,...nj->...ni", np.linalg.inv(sc.plant.Gamma), rhs)


def _magnitude(u: np.ndarray, kind: str) -> np.ndarray:
    return np.linalg.norm(u, axis=-1) if kind == "norm" else np.abs(u).max(axis=-1)


# -- the right-hand side -------------------------------------------------------------------


@pytest.mark.parametrize("anti_windup", ["none", "conditional"])
@pytest.mark.parametrize("kind", ["norm", "axis"])
def test_compiled_rhs_matches_reference_with_limits(kind, anti_windup):
    """At random states of random scenarios, with limits set so that about half the
    drones are beyond theirs and one drone has none: the compiled and the numpy
    right-hand sides agree (tolerances of ``tests/test_pairs.py``), the plant gets the
    saturated command, ``z'`` stops exactly for the clipped drones under conditional
    integration, and every other block is bit for bit the unlimited right-hand side (with
    the same gains: one solver, whose memo returns them at the same ``alpha``)."""
    clipped_seen = 0
    for seed in range(5):
        rng = np.random.default_rng(200 + seed)
        sc = random_scenario(seed, n=int(rng.integers(2, 7)))
        lay = layout(sc)
        fast = gain_solver(sc, "fast")  # one solver: the same gains at the same alpha
        free_fast = closed_loop_rhs(sc, fast)
        free_ref = closed_loop_rhs(sc, gain_solver(sc, "reference"))
        y = initial_state(sc)
        for _ in range(3):
            yk = y + 0.3 * rng.normal(size=y.shape)
            lay.split(yk)[3][:] = sc.leader.alpha0 + 0.1 * rng.normal(size=(sc.n_drones, sc.phi))
            d_free = free_fast(0.0, yk)
            np.testing.assert_allclose(d_free, free_ref(0.0, yk), rtol=1e-8, atol=1e-10)
            u_cmd = applied(sc, yk, d_free)
            # half the drones at 0.5x their command (clipped), the rest 2x; drone 1 unlimited
            factor = np.where(np.arange(sc.n_drones) % 2 == 1, 0.5, 2.0)
            u_max = factor * _magnitude(u_cmd, kind)
            u_max[0] = np.inf
            lim = limited(sc, u_max, kind, anti_windup)
            d_fast = closed_loop_rhs(lim, fast)(0.0, yk)
            d_ref = closed_loop_rhs(lim, gain_solver(lim, "reference"))(0.0, yk)
            scale = np.abs(d_ref).max()
            np.testing.assert_allclose(d_fast, d_ref, rtol=1e-8, atol=1e-10 * scale)

            u_sat, clipped = lim.actuation.saturate(u_cmd)
            assert not clipped[0] and clipped[1::2].all() and not clipped[2::2].any()
            clipped_seen += int(clipped.sum())
            u_big = max(np.abs(u_cmd).max(), 1.0)
            np.testing.assert_allclose(applied(sc, yk, d_fast), u_sat, atol=1e-9 * u_big)
            assert (
                _magnitude(applied(sc, yk, d_fast)[clipped], kind) <= u_max[clipped] * (1 + 1e-9)
            ).all()

            free_parts, parts = lay.split(d_free), lay.split(d_fast)
            for name, j in (("r0", 0), ("p", 1), ("alpha", 3), ("zeta", 4)):
                assert np.array_equal(free_parts[j], parts[j]), name
            assert np.array_equal(free_parts[2][~clipped], parts[2][~clipped])  # v'
            z_free, z_lim = free_parts[5], parts[5]
            if anti_windup == "conditional":
                assert not z_lim[clipped].any()
                assert np.array_equal(z_free[~clipped], z_lim[~clipped])
            else:
                assert np.array_equal(z_free, z_lim)
    assert clipped_seen > 10


def test_internal_model_ablation_with_limits():
    """``internal_model=False`` keeps ``z' = 0`` for every drone with limits too."""
    sc = limited(random_scenario(3, n=3), 0.5, "norm", "conditional")
    y = initial_state(sc) + 0.1
    f_fast = closed_loop_rhs(sc, gain_solver(sc, "fast"), internal_model=False)
    f_ref = closed_loop_rhs(sc, gain_solver(sc, "reference"), internal_model=False)
    d_fast = f_fast(0.0, y)
    assert not layout(sc).split(d_fast)[5].any()
    np.testing.assert_allclose(d_fast, f_ref(0.0, y), rtol=1e-8, atol=1e-10)


def test_no_limit_is_bit_identical():
    """``u_max`` None or all ``inf``: the plain path, the same numbers bit for bit, and no
    saturation variables (``Actuation.limited`` is false)."""
    sc = SHORT.with_settings(duration=2.0)
    plain = simulate_continuous(sc)
    inf = simulate_continuous(limited(sc, np.inf, "axis", "conditional"))
    assert "saturated" not in plain and "saturation" not in plain
    assert "saturated" not in inf and "saturation_max" not in inf.attrs
    for name in ("p", "v", "u", "alpha", "p_hat"):
        assert np.array_equal(plain[name].values, inf[name].values), name
    assert plain.attrs["nfev"] == inf.attrs["nfev"]


# -- a limited run -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def free_run():
    return simulate_continuous(SHORT)


@pytest.fixture(scope="module")
def limited_run():
    return simulate_continuous(limited(SHORT, LIMIT))


def test_limited_run_honours_the_limit(limited_run, free_run):
    """At every right-hand-side evaluation of the run (its ODE integrated here as
    ``simulate_continuous`` does) the command that reaches the plant is within the limit;
    ``saturated`` marks the saved samples whose recorded command is beyond it and
    ``saturation`` is its fraction over them. The non-smooth right-hand side costs DOP853
    more evaluations (measured: 590 without the limit, 1748 with it, on these 5 s)."""
    sc = limited(SHORT, LIMIT)
    f = closed_loop_rhs(sc, gain_solver(sc))
    worst = [0.0, 0]

    def checked(t: float, y: np.ndarray) -> np.ndarray:
        dy = f(t, y)
        worst[0] = max(worst[0], float(np.linalg.norm(applied(sc, y, dy), axis=-1).max()))
        worst[1] += 1
        return dy

    s = sc.simulation
    sol = scipy.integrate.solve_ivp(
        checked, (0.0, s.duration), initial_state(sc), method=s.method,
        t_eval=s.times, rtol=s.rtol, atol=s.atol,
    )  # fmt: skip
    assert sol.status == 0 and worst[1] > 0
    assert worst[0] <= LIMIT * (1 + 1e-9)
    assert worst[0] > LIMIT * (1 - 1e-9)  # and it was met
    ds = limited_run
    p = layout(sc).split(sol.y.T)[1]
    np.testing.assert_allclose(p, ds.p.values, atol=1e-6)  # the engine's run

    over = np.linalg.norm(ds.u.values, axis=-1) > LIMIT
    assert over.any() and np.array_equal(ds.saturated.values, over.astype(float))
    frac = ds.saturation.values
    assert ((0 <= frac) & (frac <= 1)).all() and frac.max() > 0
    np.testing.assert_array_equal(frac, over.mean(axis=0))
    assert ds.attrs["saturation_max"] == frac.max()
    assert "saved samples" in ds.saturation.attrs["comment"]
    assert ds.attrs["nfev"] > free_run.attrs["nfev"]


# -- against the sampled engine ------------------------------------------------------------


def _sampled(sc: Scenario, rate_hz: float):
    return simulate_sampled(sc.with_settings(mode="sampled", rate_hz=rate_hz, gain_tolerance=0.0))


@pytest.mark.parametrize("anti_windup", ["none", "conditional"])
def test_agrees_with_sampled_engine_at_a_high_rate(anti_windup, limited_run):
    """The sampled engine converges to the continuous one at first order in its period
    ``dt`` (zero-order hold, held neighbour data, a clip held over a period): its error
    ``~ C dt``, so the continuous run's distance from the 1000 Hz run is about that run's
    distance from the 500 Hz run (Richardson); measured ratios 0.97 (none) and 0.84
    (conditional), 0.14 m and 0.015 m over 5 s with 25 m initial errors. The saturated
    fractions agree to within the resolution of the saved samples."""
    sc = limited(SHORT, LIMIT, anti_windup=anti_windup)
    cont = limited_run if anti_windup == "none" else simulate_continuous(sc)
    fine, coarse = _sampled(sc, 1000.0), _sampled(sc, 500.0)
    err = np.abs(cont.p.values - fine.p.values).max()
    zoh = np.abs(fine.p.values - coarse.p.values).max()
    assert 0 < err <= 1.5 * zoh
    assert zoh < 0.5  # m: the hold itself is small at 1000 Hz
    n_samples = cont.time.size
    np.testing.assert_allclose(cont.saturation, fine.saturation, atol=2.0 / n_samples)
    assert cont.saturation.values.max() > 0 and fine.saturation.values.max() > 0


# -- a limit too tight for the paper's unstable drones -------------------------------------


@pytest.mark.parametrize("anti_windup", ["none", "conditional"])
def test_tight_limit_loses_the_unstable_drones_in_both_engines(anti_windup):
    """The paper's true damping is ``E_i = -2 + i`` (drones 3..5 open-loop unstable; drone
    5's ``v' = 3 v + 6 u``). With ``|u| <= 20`` m/s^2 the transient drives drone 5 past the
    speed its limited thrust can still hold (``|v| < 6 * 20 / 3 = 40`` m/s) and it is lost.
    Documented fact, found here: this is not an artefact of the zero-order hold. The
    continuous engine loses drone 5 too, at nearly the same time (measured: 6.61 s sampled,
    6.62 s continuous without anti-windup; 7.06 s and 7.09 s with conditional integration,
    which delays but does not prevent it)."""
    sc = limited(paper_scenario(1).with_settings(duration=10.0), 20.0, anti_windup=anti_windup)
    with pytest.raises(SimulationError) as sampled:
        simulate_sampled(sc.with_settings(mode="sampled"))
    with pytest.raises(SimulationError) as continuous:
        simulate_continuous(sc)
    assert sampled.value.drone == continuous.value.drone == 5
    assert sampled.value.time is not None and continuous.value.time is not None
    assert 5.0 < continuous.value.time < 9.0
    assert abs(sampled.value.time - continuous.value.time) < 0.2
