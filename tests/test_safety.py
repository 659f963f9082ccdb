"""The barrier safety filter: its least-distance solver against maintained QP solvers, the
compiled mirror against the numpy reference, and what the filter guarantees in flight."""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.engines import simulate
from formflight.errors import ScenarioError
from formflight.kernels import safety as K
from formflight.safety import BarrierFilter, BarrierParams, SafetyFilter
from formflight.safety import barrier as B
from formflight.scenario.model import Safety, paper_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

qpsolvers = pytest.importorskip("qpsolvers")


def _instance(seed: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Half-spaces ``a u <= r`` (unit rows) around a strictly feasible point within 5 of
    the origin, and a target ``u0``; the scale of the answer, for tolerances."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(m, 3))
    a /= np.linalg.norm(a, axis=1)[:, None]
    inside = rng.uniform(-5, 5, size=3)
    r = a @ inside + rng.uniform(0.01, 2.0, size=m)
    u0 = rng.normal(size=3) * 6
    return a, r, u0, 1.0 + float(np.linalg.norm(u0 - inside))


def _compiled(u0: np.ndarray, a: np.ndarray, r: np.ndarray) -> np.ndarray | None:
    m = a.shape[0]
    rows = m + 6 + K.NORM_CUTS + 1
    A, R = np.zeros((rows, 3)), np.zeros(rows)
    A[:m], R[:m] = a, r
    u = np.empty(3)
    ok = K.least_distance(
        u0, A, R, m, u, np.empty(6 * rows + 32), np.empty(4, np.int64), np.empty(rows, bool)
    )
    return u if ok else None


def test_constants_of_the_mirror_are_the_reference_s():
    names = ("NORM_CUTS", "LIMIT_RTOL", "FEASIBLE_TOL", "INFEASIBLE_TOL", "RELAX_STEPS",
             "SEGMENT_EPS", "PULL_STEPS")  # fmt: skip
    assert all(getattr(K, n) == getattr(B, n) for n in names)
    assert (K.KEPT, K.CHANGED, K.FALLBACK, K.PULLED) == (B.KEPT, B.CHANGED, B.FALLBACK, B.PULLED)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 14))
def test_least_distance_is_the_qp_solvers_answer(seed, m):
    """The projection of u0 on a polyhedron is unique: the reference (scipy's NNLS), the
    compiled NNLS and daqp and clarabel (through qpsolvers) find the same point, to the
    solvers' accuracy (an objective within 1e-12 of the optimum moves the point by 1e-6 of
    the scale)."""
    a, r, u0, scale = _instance(seed, m)
    ref = B.least_distance(u0, a, r)
    comp = _compiled(u0, a, r)
    assert ref is not None and comp is not None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        daqp = qpsolvers.solve_qp(np.eye(3), -u0, a, r, solver="daqp")
        clar = qpsolvers.solve_qp(np.eye(3), -u0, a, r, solver="clarabel")
    for x in (ref, comp, clar):
        assert np.abs(x - daqp).max() <= 1e-6 * scale
    assert np.abs(ref - comp).max() <= 1e-8 * scale
    for x in (ref, comp):
        assert (a @ x - r).max() <= 1e-8 * scale


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_infeasible_sets_are_found_infeasible(seed):
    """Two opposite half-spaces with a gap between them: nobody keeps both (daqp agrees)."""
    rng = np.random.default_rng(seed)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    extra = rng.normal(size=(rng.integers(0, 5), 3))
    a = np.vstack([n, -n, extra / np.linalg.norm(extra, axis=1)[:, None]])
    gap = rng.uniform(0.01, 3.0)
    r = np.concatenate([[0.0, -gap], rng.uniform(0, 5, size=extra.shape[0])])
    u0 = rng.normal(size=3)
    assert B.least_distance(u0, a, r) is None
    assert _compiled(u0, a, r) is None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert qpsolvers.solve_qp(np.eye(3), -u0, a, r, solver="daqp") is None


def _swarm(seed: int, n: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    p = rng.uniform(0, 4, size=(n, 3))
    v = rng.normal(size=(n, 3)) * 2
    u = rng.normal(size=(n, 3)) * 5
    dist = rng.normal(size=(n, 3)) * 0.3
    E = -np.eye(3) * rng.uniform(0.5, 2, size=(n, 1, 1))
    G = np.eye(3) * rng.uniform(0.5, 2, size=(n, 1, 1)) + rng.normal(size=(n, 3, 3)) * 0.05
    return p, v, u, dist, E, G


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(2, 60),
    st.sampled_from([None, 4.0]),
    st.booleans(),
    st.sampled_from([1.0, 2.0]),
)
def test_compiled_filter_equals_the_reference(seed, n, u_max, norm, stretch):
    """A random swarm (positions, velocities, commands, model errors, nominal models): the
    compiled filter's commands and statuses are the reference's, to the least-distance
    solver's accuracy; its neighbour grid finds exactly the k-d tree's pairs."""
    p, v, u, dist, E, G = _swarm(seed, n)
    spec = BarrierFilter(sensing_radius=1.5, vertical_stretch=stretch, accel_margin=0.1)
    lim = None if u_max is None else np.full(n, u_max)
    prm = BarrierParams.resolve(spec, 0.3, E, G, lim, norm, 0.01)
    start, nbr = K.sensed_neighbours(p, prm.sensing)
    pairs = B.sensed_pairs(p, prm.sensing)
    grid = {(i, int(j)) for i in range(n) for j in nbr[start[i] : start[i + 1]] if i < j}
    assert grid == {(int(i), int(j)) for i, j in pairs}
    model = (E, G, dist)
    ref = SafetyFilter(prm, compiled=False).apply(p, v, u, model)
    comp = SafetyFilter(prm, compiled=True).apply(p, v, u, model)
    same = ref.status == comp.status
    assert same.mean() >= 0.9  # (a status may flip on a constraint met within rounding)
    # kept and changed commands are unique answers; a fallback's or a pulled one's is the
    # end of a bisection whose steps may classify a point on the boundary either way:
    # finite and within the limit, checked below
    exact = same & ((ref.status == B.KEPT) | (ref.status == B.CHANGED))
    scale = 1.0 + np.abs(u).max() + np.abs(ref.u).max()
    assert np.abs(ref.u[exact] - comp.u[exact]).max(initial=0) <= 1e-7 * scale
    assert np.isfinite(comp.u).all()
    if u_max is not None:  # every changed command within the limit (kept ones: clipped
        # by the plant, as without the filter)
        size = np.linalg.norm(comp.u, axis=1) if norm else np.abs(comp.u).max(axis=1)
        assert (size[comp.status != B.KEPT] <= u_max * (1 + 1e-9)).all()


def test_the_filter_keeps_a_head_on_pair_apart():
    """Two drones flying at each other at 4 m/s with the law commanding nothing: without
    the filter they pass through each other; with it they stop beyond the radius."""
    E = np.stack([np.zeros((3, 3))] * 2)
    G = np.stack([np.eye(3)] * 2)
    prm = BarrierParams.resolve(BarrierFilter(sensing_radius=20.0, braking=3.0), 0.5, E, G,
                                None, True, 0.01)  # fmt: skip
    filt = SafetyFilter(prm)
    p = np.array([[-5.0, 0, 0], [5.0, 0, 0]])
    v = np.array([[2.0, 0, 0], [-2.0, 0, 0]])
    dt, closest = 0.01, np.inf
    for _ in range(1000):
        out = filt.apply(p, v, np.zeros((2, 3)), (E, G, np.zeros((2, 3))))
        p = p + v * dt + 0.5 * out.u * dt**2
        v = v + out.u * dt
        closest = min(closest, float(np.linalg.norm(p[0] - p[1])))
    assert 0.5 < closest < 1.0  # stopped beyond R, not far beyond it
    assert np.abs(v).max() < 0.05


def test_a_filtered_paper_flight_is_safe_and_converges():
    """The paper's five drones (the true input gain twice the nominal one, damping half):
    unfiltered they pass 2.0 m apart; with a 2.2 m radius the filter keeps every sample
    beyond it, and the formation is reached as without it (the filter is idle near the
    end: the final errors agree to the sampled law's own residual)."""
    sc = paper_scenario(1).with_settings(mode="sampled", duration=60.0)
    off = simulate(sc)
    # the law accelerates its drones at tens of m/s^2 in its first second: braking at 10
    on = simulate(replace(sc, safety=Safety(2.2, BarrierFilter(sensing_radius=8.0, braking=10.0))))
    assert float(off.min_separation.min()) < 2.2
    assert float(on.min_separation.min()) >= 2.2
    assert on.attrs["filter_infeasible_ticks"] == 0
    assert on.attrs["filter_active_s"] > 0
    assert float(on.filter_change.values[-100:].max()) == 0.0  # idle over the last 10 s
    e_off = np.linalg.norm(off.e.values[-1], axis=-1).max()
    e_on = np.linalg.norm(on.e.values[-1], axis=-1).max()
    assert abs(e_on - e_off) <= 0.02 + 0.2 * e_off


def test_a_filter_that_never_acts_leaves_the_flight_bit_for_bit():
    """The paper's drones stay 2 m apart or more; a filter of radius 0.3 m sensing 0.6 m
    never acts, so the flight is the unfiltered one bit for bit (the law's commands are
    applied as they are: every variable of the run equal), on both backends; and a
    ``[safety]`` table without ``filter`` (or ``filter = "none"``) is no filter at all."""
    sc = paper_scenario(1).with_settings(mode="sampled", duration=2.0)
    for riccati in ("fast", "reference"):
        base = sc.with_settings(riccati=riccati)
        off = simulate(base)
        idle = simulate(replace(base, safety=Safety(0.3, BarrierFilter(sensing_radius=0.6))))
        assert idle.attrs["filter_active_s"] == 0.0
        for name in off.data_vars:
            assert np.array_equal(off[name].values, idle[name].values), name
    assert Safety.from_dict({"radius": 0.3, "filter": "none"}).filter is None
    assert Safety.from_dict({"radius": 0.3}).filter is None


def test_the_reference_and_compiled_filtered_flights_agree():
    sc = paper_scenario(1).with_settings(mode="sampled", duration=8.0)
    sc = replace(sc, safety=Safety(2.2, BarrierFilter(sensing_radius=8.0)))
    fast = simulate(sc)
    ref = simulate(sc.with_settings(riccati="reference"))
    assert np.abs(fast.p.values - ref.p.values).max() < 1e-5
    assert fast.attrs["filter_active_s"] == ref.attrs["filter_active_s"]


def test_settings_are_checked():
    with pytest.raises(ScenarioError, match=r"safety\.radius"):
        Safety(0.0, BarrierFilter())
    with pytest.raises(ScenarioError, match=r"safety\.vertical_stretch"):
        BarrierFilter(vertical_stretch=0.5)
    with pytest.raises(ScenarioError, match=r"safety\.gain"):
        Safety.from_dict({"radius": 1.0, "gain": 2.0})
    with pytest.raises(ScenarioError, match="sampled"):
        replace(paper_scenario(1), safety=Safety(1.0, BarrierFilter()))
    d = Safety(1.0, BarrierFilter(gain=2.0, braking=3.0)).to_dict()
    assert Safety.from_dict(d) == Safety(1.0, BarrierFilter(gain=2.0, braking=3.0))


def test_the_measured_model_error_is_the_plant_s_also_at_the_limit():
    """The filter's model-error estimate compares the measured acceleration with the
    nominal model under the command the plant applied: the law's command clipped to
    ``u_max``. With the true plant equal to the nominal one the estimate stays at the
    zero-order hold's own O(|E| dt |a|) difference although the law asks for several times
    the limit; with the paper's plant (twice the nominal input gain) it sees the gain."""
    from formflight.scenario.model import Actuation

    sc = paper_scenario(1).with_settings(mode="sampled", duration=6.0)
    n = sc.n_drones
    act = Actuation(u_max=np.full(n, 1.0), kind="norm", anti_windup="conditional")
    p = sc.plant
    exact = replace(sc, plant=p.__class__(p.E_nom, p.Gamma_nom, 0 * p.dE, 0 * p.dGamma))
    safe = Safety(0.5, BarrierFilter(sensing_radius=2.0))
    ran = simulate(replace(exact, actuation=act, safety=safe))
    assert float(np.abs(ran.u.values).max()) > 3.0  # the law asks well beyond the limit
    dt, E = 1.0 / sc.simulation.rate_hz, float(np.abs(p.E_nom).max())
    speed = float(np.linalg.norm(ran.v.values, axis=-1).max())
    assert ran.attrs["filter_model_error"] <= E * dt * (1.0 + E * speed)  # |a| <= 1 + |E v|
    true = simulate(replace(sc, actuation=act, safety=safe))
    assert true.attrs["filter_model_error"] > 0.5  # the doubled gain on a 1 m/s^2 command


def test_the_command_line_turns_the_filter_on_with_the_sampled_mode(tmp_path):
    """``--mode sampled --safety-filter barrier`` on a continuous file: the mode is set
    before the filter is checked; the filter's flags reach the scenario the run stores."""
    import subprocess
    import sys

    import xarray as xr

    from formflight.scenario.model import Scenario

    run = subprocess.run(
        [sys.executable, "-m", "formflight", "run", str(EXAMPLES / "paper.toml"), "--mode",
         "sampled", "--safety-filter", "barrier", "--safety-radius", "2.2",
         "--sensing-radius", "8", "--accel-margin", "0.25", "--duration", "3", "--out",
         str(tmp_path), "--no-progress"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "filter s" in (tmp_path / "summary.txt").read_text()
    with xr.open_dataset(tmp_path / "paper.nc") as ds:
        spec = Scenario.from_dataset(ds).safety.filter
    assert spec is not None and (spec.sensing_radius, spec.accel_margin) == (8.0, 0.25)


def test_a_filtered_run_prepares_the_filter_s_kernels():
    """``prepare`` (what ``formflight run`` calls before the progress bar) compiles or loads
    the filter's kernels when a scenario has the filter: a fresh process has none."""
    import subprocess
    import sys

    code = (
        "from formflight.engines.compile import _kernels, prepare\n"
        "from formflight.scenario.model import paper_scenario\n"
        "sc = paper_scenario(1).with_settings(mode='sampled')\n"
        "before = any(k.overloads for k in _kernels('safety'))\n"
        "prepare([sc.with_safety(radius=1.0, filter='barrier')], notice=None)\n"
        "print(before, all(k.overloads for k in _kernels('safety')))\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["False", "True"]


def test_a_filtered_crazyflie_flight_predicts_with_the_nominal_model():
    """RotorPy Crazyflies in a gust with the filter: the command a vehicle's attitude loop
    tracks lags by a tenth of a second, so the filter predicts with the vehicle's nominal
    model (a static fit would learn a vanishing input gain and ask for hundreds of m/s^2).
    The filtered commands stay of the law's size and the radius is kept."""
    from formflight.scenario.build import load_scenario

    sc = load_scenario(EXAMPLES / "crazyflie.toml").with_settings(duration=3.0)
    off = simulate(sc)
    on = simulate(replace(sc, safety=Safety(0.1, BarrierFilter())))
    assert float(on.min_separation.min()) >= 0.1
    assert "filter_model_error" not in on.attrs  # nothing fitted
    assert on.attrs["filter_max_change"] <= 2.0 * float(np.abs(off.u.values).max())
    assert np.isfinite(on.p.values).all()


def test_crazyflies_from_a_box_in_a_gust_keep_their_radius():
    """20 RotorPy Crazyflies (the batched fleet, Dryden gust, the vehicle's command limit)
    started at random in a box of mean spacing 0.5 m into a 0.5 m grid: unfiltered some
    pass closer than the 0.1 m radius; filtered none does, and the formation ends as
    close to its slots as the unfiltered one (the filter idle long before the end: the
    same final error to the law's residual, 1e-2 m)."""
    from benchmarks.safety import crazyflies_from_a_box

    off_sc, on_sc = crazyflies_from_a_box(20, 20.0)
    off, on = simulate(off_sc), simulate(on_sc)
    radius = on_sc.safety.radius
    assert int((off.min_separation.values < radius).sum()) > 0  # the start is a real crowd
    assert int((on.min_separation.values < radius).sum()) == 0
    assert float(np.nanmin(on.min_separation.values)) >= radius
    tail = on.time.values >= 15.0
    assert float(on.filter_active.values[tail].max()) == 0.0  # idle over the last 5 s
    e_off, e_on = (float(np.linalg.norm(d.e.values[-1], axis=-1).max()) for d in (off, on))
    assert abs(e_on - e_off) < 1e-2, (e_on, e_off)
