"""The law's internal model conditioned while the safety filter changes its command
(``[safety] conditioning = "back_calculation"``, :mod:`formflight.safety.conditioning`):
the compiled mirror against the numpy reference, what conditioning does to the law's
command, and what it does in flight (a drone alone at the speed barrier)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.core.controller import internal_model_effect
from formflight.engines import simulate
from formflight.errors import ScenarioError
from formflight.kernels import safety_condition as KC
from formflight.safety import BarrierFilter
from formflight.safety import conditioning as C
from formflight.scenario.model import Safety


def _instance(seed: int, n: int, phi: int) -> tuple[np.ndarray, ...]:
    """Internal models, gains whose ``M`` is well conditioned (a diagonal of the law's
    sign and size plus a coupling of up to a third of it), gaps (mostly holding the law's
    command back, some not), the drones to condition and the law's commands."""
    rng = np.random.default_rng(seed)
    z = rng.normal(size=(n, 3, phi + 1)) * 10.0
    K = rng.normal(size=(n, 3, 6 + 3 * (phi + 1)))
    cols = C.input_columns(K.shape[-1], phi)
    M = np.eye(3) * rng.uniform(0.5, 20.0, size=(n, 1, 1)) * rng.choice([-1.0, 1.0], (n, 1, 1))
    M = M + rng.uniform(-1, 1, size=(n, 3, 3)) * np.abs(M).max(axis=(1, 2))[:, None, None] / 9
    K[:, :, cols] = M
    law = rng.normal(size=(n, 3)) * 3.0
    gap = -law * rng.uniform(0.0, 1.0, size=(n, 1)) + rng.normal(size=(n, 3)) * 0.3
    which = rng.random(n) < 0.7
    return z, K, gap, which, law


def test_the_mirror_s_constants_are_the_reference_s():
    assert KC.SINGULAR == C.SINGULAR


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 40), st.integers(1, 6))
def test_the_compiled_conditioning_is_the_reference(seed, n, phi):
    """The same cofactors in the same order: bit for bit, and in any cut into ranges (the
    engine's threads) as in one."""
    z, K, gap, which, law = _instance(seed, n, phi)
    ref, one, cut = z.copy(), z.copy(), z.copy()
    C.condition_model(ref, K, gap, which, law)
    KC.condition_range(one, K, gap, which, law, 0, n)
    k = n // 3
    for lo, hi in ((k, n), (0, k)):  # (ranges in any order)
        KC.condition_range(cut, K, gap, which, law, lo, hi)
    assert np.array_equal(ref, one)
    assert np.array_equal(one, cut)
    assert np.array_equal(ref[~which], z[~which])  # the others untouched


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 20), st.integers(1, 6))
def test_conditioning_moves_the_law_s_command_by_the_gap(seed, n, phi):
    """``K_2 (z' - z) = u_f - u`` where the filter held the command back (``|u_f| <= |u|``),
    nothing where it pushed harder: the law's next command is its own moved by what the
    filter took off this one, and only the input entries (the last of each axis) move.
    Tolerance: the solve's relative rounding, ``cond(M)`` (below 10 here) times a few eps,
    of ``|M| |delta|``."""
    z, K, gap, which, law = _instance(seed, n, phi)
    after = z.copy()
    C.condition_model(after, K, gap, which, law)
    du = internal_model_effect(K, after, z)
    M = K[:, :, C.input_columns(K.shape[-1], phi)]
    scale = np.abs(M).max(axis=(1, 2)) * np.abs(after - z).max(axis=(1, 2))
    held = np.linalg.norm(law + gap, axis=1) <= np.linalg.norm(law, axis=1)
    done = which & held
    assert (np.abs(du - gap)[done] <= 1e-13 * (1.0 + scale[done, None])).all()
    assert (du[~done] == 0.0).all()  # not chosen, or pushed harder than the law asked
    assert np.array_equal(after[:, :, :phi], z[:, :, :phi])


def test_a_singular_input_gain_leaves_the_drone_alone():
    z, K, _, _, law = _instance(1, 3, 4)
    gap = -0.5 * law
    K[1][:, C.input_columns(K.shape[-1], 4)] = [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0, 0, 1.0]]
    for f in (C.condition_model, lambda *a: KC.condition_range(*a, 0, 3)):
        out = z.copy()
        f(out, K, gap, np.ones(3, dtype=bool), law)
        assert np.array_equal(out[1], z[1]) and not np.array_equal(out[0], z[0])


def test_the_setting_is_validated_and_kept():
    with pytest.raises(ScenarioError, match=r"safety\.conditioning"):
        BarrierFilter(conditioning="sometimes")
    spec = BarrierFilter(conditioning="back_calculation")
    d = Safety(0.3, spec).to_dict()
    assert Safety.from_dict(d) == Safety(0.3, spec)
    assert BarrierFilter().conditioning == "none"


def _alone(conditioning: str, duration: float, riccati: str = "fast"):  # type: ignore[no-untyped-def]
    """One drone of ``benchmarks/safety.py``'s box, 15 m behind its slot, the speed barrier
    at 1.8 m/s (``max_speed = "auto"``, sensing 2 m) and the leader flying at 1 m/s."""
    from benchmarks.safety import scenario

    _, on = scenario(1, duration, 0.3, 2.0, 4.0, leaders=1, model_start="slot",
                     conditioning=conditioning)  # fmt: skip
    on = replace(on, p_init=np.array([[0.0, -15.0, 0.0]]))
    return on.with_settings(riccati=riccati)


def test_a_drone_alone_at_the_speed_barrier_settles_only_when_conditioned():
    """The law's internal model (three integrators for the leader's ramp) winds up while
    the speed barrier holds the drone: with the clamping rule the drone overshoots its slot
    by metres and swings about it for good (measured: +-4 to 8 m over 120 s); conditioned,
    it arrives at the barrier's speed and settles (within 2 cm by 50 s), the filter idle."""
    held = simulate(_alone("none", 60.0))
    cond = simulate(_alone("back_calculation", 60.0))
    e_held, e_cond = (np.linalg.norm(d.e.values[:, 0], axis=-1) for d in (held, cond))
    tail = cond.time.values >= 50.0
    assert e_held[tail].max() > 1.0  # still swinging
    assert e_cond[tail].max() < 0.02, e_cond[tail].max()
    assert float(cond.filter_active.values[tail].max()) == 0.0


def test_the_conditioned_flight_of_both_backends_agrees():
    """The reference backend (numpy filter and conditioning) and the compiled one fly the
    same conditioned drone to the filter's solver accuracy: the two filters' answers differ
    by the least-distance solvers' rounding, which the closed loop carries over 20 s
    (bound: 1e-6 m, measured far below)."""
    a = simulate(_alone("back_calculation", 20.0))
    b = simulate(_alone("back_calculation", 20.0, riccati="reference"))
    assert float(np.abs(a.p.values - b.p.values).max()) < 1e-6


@pytest.mark.parametrize("drones", [{}, {"u_max": 30.0, "anti_windup": "conditional"}],
                         ids=["unlimited", "conditional"])  # fmt: skip
def test_the_swarm_s_drones_condition_as_the_engine(tmp_path, drones):
    """``formflight swarm`` in lockstep, every message on time: each drone process
    conditions its own internal model (the numpy reference on one drone) and the flight
    is the sampled engine's (the compiled kernel) bit for bit, 3 s at 100 Hz."""
    from formflight.engines.sampled import simulate_sampled
    from formflight.runtime.lockstep import run_lockstep
    from formflight.runtime.report import compare_positions, lockstep_dataset
    from tests.test_swarm_safety import assert_filter_equal, paper_doc, scenario

    doc = paper_doc(**drones)
    doc["safety"]["conditioning"] = "back_calculation"
    sc = scenario(tmp_path, doc)
    assert sc.safety.filter is not None and sc.safety.filter.conditioning == "back_calculation"
    eng = simulate_sampled(sc)
    ds = lockstep_dataset(sc, run_lockstep(sc))
    assert compare_positions(ds, eng).max() == 0.0
    assert_filter_equal(ds, eng)
    assert eng.attrs["filter_active_s"] > 0.2  # the filter really acted
    plain = simulate_sampled(replace(sc, safety=Safety(1.0, BarrierFilter())))
    assert not np.array_equal(plain.p.values, eng.p.values)  # and conditioning changed it


def test_a_crowd_from_a_box_converges_only_when_conditioned():
    """40 drones of ``benchmarks/safety.py``'s box (mean spacing 1 m, radius 0.3 m, the
    speed barrier) into the 2 m grid, 60 s: conditioned, the radius kept with no infeasible
    tick and the formation as close to its slots as unfiltered (1e-2 m, the issue's bound;
    measured 0.0168 against 0.0165, closest 0.313 m; unfiltered 0.015 m); with
    ``conditioning = "none"`` the crowd swings at the speed barrier (measured 8.3 m).
    Liveness is measured, not proven: this is the measurement."""
    from benchmarks.safety import scenario

    kw = dict(leaders=40, model_start="slot")
    off_sc, on_sc = scenario(40, 60.0, 0.3, 2.0, 4.0, conditioning="back_calculation", **kw)
    _, held_sc = scenario(40, 60.0, 0.3, 2.0, 4.0, conditioning="none", **kw)
    off, on, held = simulate(off_sc), simulate(on_sc), simulate(held_sc)
    assert float(np.nanmin(on.min_separation.values)) >= 0.3
    assert on.attrs["filter_infeasible_ticks"] == 0
    e_off, e_on, e_held = (
        float(np.linalg.norm(d.e.values[-1], axis=-1).max()) for d in (off, on, held)
    )
    assert abs(e_on - e_off) < 1e-2, (e_on, e_off)
    assert e_held > 1.0, e_held
    # the formation reached with the filter idle: the paper's convergence from there on
    assert float(on.filter_active.values[on.time.values >= 50.0].max()) == 0.0


def test_a_conditioned_crowd_is_the_same_on_any_number_of_threads():
    """The sampled engine with the filter and conditioning, one thread and three (the
    filter and conditioning cut into ranges of drones): bit for bit, 12 drones of the box
    for 5 s (the filter busy from the first tick)."""
    from benchmarks.safety import scenario
    from formflight.engines.threads import compute_threads

    _, sc = scenario(12, 5.0, 0.3, 2.0, 4.0, leaders=12, model_start="slot",
                     conditioning="back_calculation")  # fmt: skip
    runs = []
    for threads in (1, 3):
        with compute_threads(threads):
            runs.append(simulate(sc))
    a, b = runs
    assert a.attrs["filter_active_s"] > 1.0
    for name in ("p", "v", "u", "filter_change", "filter_active"):
        assert np.array_equal(a[name].values, b[name].values), name
