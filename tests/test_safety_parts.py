"""The safety filter's parts that keep state between ticks: each drone's fitted model
(compiled against the numpy reference) and the compiled filter's neighbour candidates
(kept between ticks: the same commands as a search of the grid every tick); and the
deadlock a filtered run's summary flags."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.kernels.safety_estimate import condition3
from formflight.results.metrics import convergence_warning, held_apart
from formflight.safety import BarrierFilter, BarrierParams, SafetyFilter
from formflight.safety.estimate import ModelEstimate

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _models(seed: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nominal ``E, G`` and true ``E, G`` (N, 3, 3) of ``n`` random drones."""
    rng = np.random.default_rng(seed)
    E_nom = -np.eye(3) * rng.uniform(0.5, 2, size=(n, 1, 1))
    G_nom = np.eye(3) * rng.uniform(0.5, 2, size=(n, 1, 1)) + rng.normal(size=(n, 3, 3)) * 0.1
    E = E_nom + rng.normal(size=(n, 3, 3)) * 0.3
    G = G_nom @ (np.eye(3) + rng.normal(size=(n, 3, 3)) * 0.3)
    return E_nom, G_nom, E, G


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 40), st.integers(1, 60))
def test_the_compiled_model_estimate_is_the_reference(seed, n, ticks):
    """The same measurements (a random linear plant driven by random commands) into both
    estimates: the fitted parameters, their covariances, the largest miss and the models
    agree to rounding amplified by the filter's conditioning (the covariance shrinks as
    ``NOISE / |phi|^2``: relative 1e-6 of each quantity's scale)."""
    rng = np.random.default_rng(seed)
    E_nom, G_nom, E, G = _models(seed, n)
    dt = 0.01
    ref = ModelEstimate(E_nom, G_nom, dt)
    comp = ModelEstimate(E_nom, G_nom, dt, compiled=True)
    v = rng.normal(size=(n, 3))
    for _ in range(ticks):
        u = rng.normal(size=(n, 3)) * 3
        a = np.einsum("nij,nj->ni", E, v) + np.einsum("nij,nj->ni", G, u) + 0.2
        v_now = v + a * dt
        ref.update(v_now, v, u)
        comp.update(v_now, v, u)
        v = v_now
    for got, want in zip((comp.theta, comp.P), (ref.theta, ref.P), strict=True):
        assert np.abs(got - want).max() <= 1e-6 * (1.0 + np.abs(want).max())
    assert abs(comp.largest_miss - ref.largest_miss) <= 1e-9 * (1.0 + ref.largest_miss)
    for got, want in zip(comp.model(), ref.model(), strict=True):
        assert np.abs(got - want).max() <= 1e-6 * (1.0 + np.abs(want).max())


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0, 8))
def test_the_closed_form_condition_number_is_numpy_s(seed, log_cond):
    """3 x 3 matrices of condition 1 .. 1e8 (random singular vectors, the middle singular
    value anywhere between): the cofactor form agrees with numpy's ``cond(G, "fro")`` to
    rounding times the condition number squared (the determinant's, relative; 1e-8 at the
    estimate's threshold 1e3)."""
    rng = np.random.default_rng(seed)
    q1, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q2, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    s = np.array([1.0, 10 ** (log_cond * rng.uniform()), 10**log_cond])
    G = q1 @ np.diag(s * rng.uniform(0.1, 10)) @ q2
    want = np.linalg.cond(G, "fro")
    assert abs(condition3(G) - want) <= (1e-13 + 1e-14 * want * want) * want
    assert condition3(np.zeros((3, 3))) == np.inf
    assert condition3(np.diag([1.0, 1.0, 0.0])) == np.inf
    assert abs(condition3(2.0 * np.eye(3)) - 3.0) <= 1e-15


def test_candidates_kept_between_ticks_give_the_commands_of_a_fresh_search():
    """A crowd of 300 drones moving for 60 ticks (some fast, so the candidates are made
    again several times): a filter that keeps its candidates gives, every tick, exactly the
    commands and statuses of a filter that searches the grid anew (the same sensed drones
    in the same order)."""
    rng = np.random.default_rng(7)
    n, dt = 300, 0.01
    p = rng.uniform(0, 7, size=(n, 3))
    v = rng.normal(size=(n, 3)) * 2.0
    v[:10] *= 2.5  # these force new candidates every few ticks
    E = np.broadcast_to(-np.eye(3), (n, 3, 3)).copy()
    G = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    spec = BarrierFilter(sensing_radius=1.5, braking=4.0)
    prm = BarrierParams.resolve(spec, 0.2, E, G, np.full(n, 8.0), True, dt)
    kept = SafetyFilter(prm)
    model = (E, G, np.zeros((n, 3)))
    for _ in range(60):
        u = rng.normal(size=(n, 3)) * 4
        got = kept.apply(p, v, u, model)
        want = SafetyFilter(prm).apply(p, v, u, model)
        assert np.array_equal(got.u, want.u)
        assert np.array_equal(got.status, want.status)
        p = p + v * dt
    assert 3 <= kept.rebuilds < 60


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 80), st.booleans())
def test_only_the_models_the_filter_reads_are_formed(seed, n, barrier):
    """The drones whose model the compiled filter reads are exactly those with another
    within the sensing radius (every one with a speed barrier), and forming only theirs
    changes no command: the filter's answers with that model are those with every
    drone's (the others keep the law's command before their model is looked at)."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(0, 2 * n ** (1 / 3), size=(n, 3))
    v, u = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 4
    E = np.broadcast_to(-np.eye(3), (n, 3, 3)).copy()
    G = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    spec = BarrierFilter(sensing_radius=1.0, max_speed=3.0 if barrier else None)
    prm = BarrierParams.resolve(spec, 0.2, E, G, np.full(n, 8.0), True, 0.01)
    filt = SafetyFilter(prm)
    need = filt.needs(p, False)
    gap = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.diag(np.full(n, np.inf))
    assert np.array_equal(need, np.ones(n, bool) if barrier else (gap <= 1.0).any(axis=1))
    est = ModelEstimate(E, G, 0.01, compiled=True)
    est.update(v + 0.01 * rng.normal(size=(n, 3)), v, u)  # a fitted model, not the nominal
    every = [x.copy() for x in est.model()]
    est._model[0][:] = np.nan  # what a drone's model holds before it is formed
    lazy = filt.apply(p, v, u, est.model(need))
    full = SafetyFilter(prm).apply(p, v, u, tuple(every))
    assert np.array_equal(lazy.u, full.u) and np.array_equal(lazy.status, full.status)


def _filtered(e_norms: np.ndarray, active: np.ndarray) -> xr.Dataset:
    """A filtered run's dataset: drone ``i``'s ``|e_i|`` (time, drone) along x and the
    share of ticks its filter acted (time, drone)."""
    e = np.zeros((*e_norms.shape, 3))
    e[..., 0] = e_norms
    drones = np.arange(1, e_norms.shape[1] + 1)
    return xr.Dataset(
        {"e": (("time", "drone", "axis"), e), "filter_active": (("time", "drone"), active)},
        coords={"drone": drones},
        attrs={"scenario_name": "s"},
    )


def test_a_deadlock_is_flagged_with_the_drones_named():
    """Drones 2 and 4 stay 1.5 and 0.8 m short of their slots while the filter acts on
    every tick, and drone 6 swings 0.5 to 3.5 m about its slot (at the filter's bounds,
    measured on examples/multitone-star-chain.toml; it ends nearer than it began the
    window, its RMS does not shrink): flagged as held, named with their errors; drone 1
    converges under the filter, drone 3 is stuck with the filter idle (a lag, not the
    filter's doing) and drone 5 is still closing in: none of them is."""
    t = np.linspace(0, 10, 101)[:, None]
    swing = 2.0 + 1.5 * np.cos(3 * np.pi * (t - 8.1) / 1.9)
    e = np.hstack([2 * np.exp(-t), 1.5 + 0 * t, 1.0 + 0 * t, 0.8 + 0.01 * np.sin(t),
                   3 * np.exp(-0.2 * t), swing])  # fmt: skip
    assert e[-20, 5] > 3.0 > 1.0 > e[-1, 5]  # (the last fifth's ends: 8.1 and 10 s)
    active = np.ones_like(e)
    active[:, 2] = 0.0
    ds = _filtered(e, active)
    assert list(held_apart(ds)) == [1, 3, 5]
    warning = convergence_warning(ds)
    assert warning is not None and "deadlock" in warning
    assert "drones 2, 4, 6 (|e| 1.5, 0.79, 0.5 m at the end)" in warning
    assert held_apart(ds.drop_vars("filter_active")).size == 0  # unfiltered: never
    calm = _filtered(e, 0.2 * active)  # the filter acted on a fifth of the ticks only
    assert convergence_warning(calm) is None


def _filtered_paper(tmp_path: Path, safety: str) -> Path:
    """The paper's scenario file, sampled, with the ``[safety]`` table ``safety``."""
    text = (EXAMPLES / "paper.toml").read_text()
    text = text.replace("[simulation]", '[simulation]\nmode = "sampled"', 1)
    path = tmp_path / "filtered.toml"
    path.write_text(text + "\n[safety]\n" + safety)
    return path


def test_check_reports_the_filter_s_slots_sensing_and_speed(tmp_path):
    """``formflight check`` on filtered scenarios: slots closer than twice the radius are
    refused (the paper's closest slots are 7.07 m apart), a sensing radius the braking
    distance exceeds warns, and so does a ``max_speed`` below the leader's top speed
    (1.04 m/s), and so does a speed barrier above ``"auto"`` (a pair may then meet faster
    than braking stops it; without one a line says so); a filter that fits passes."""
    from click.testing import CliRunner

    from formflight.cli import main

    def report(safety: str) -> str:
        res = CliRunner().invoke(main, ["check", str(_filtered_paper(tmp_path, safety))])
        return res.output

    fine = report('radius = 2.2\nfilter = "barrier"\nsensing_radius = 8.0\nbraking = 10.0\n')
    assert "safety filter" in fine and "cannot keep up" not in fine
    assert "move the slots apart" not in fine and "raise safety.sensing_radius" not in fine
    assert "the leader slower than max_speed" not in fine  # no speed barrier: no line
    assert 'not covered by the filter\'s guarantee (max_speed = "auto" covers it)' in fine
    slots = report('radius = 4.0\nfilter = "barrier"\nsensing_radius = 30.0\n')
    assert "move the slots apart" in slots
    sensing = report('radius = 2.2\nfilter = "barrier"\nsensing_radius = 2.5\nbraking = 0.1\n')
    assert "raise safety.sensing_radius or safety.braking" in sensing
    slow = report('radius = 2.2\nfilter = "barrier"\nsensing_radius = 8.0\nmax_speed = 0.5\n')
    assert "the leader's top speed 1.04 m/s against max_speed 0.5 m/s" in slow
    assert "cannot keep up" in slow
    fast = report('radius = 2.2\nfilter = "barrier"\nsensing_radius = 8.0\nmax_speed = 3.0\n')
    assert "m/s left to close the formation errors" in fast
    auto = report('radius = 2.2\nfilter = "barrier"\nsensing_radius = 8.0\nmax_speed = "auto"\n')
    assert "[ok  ] the drones' speeds bounded by a speed barrier" in auto
    assert "[ok  ] the drones' speeds bounded by a speed barrier" in fast  # "auto": 3.4 m/s
    over = report('radius = 2.2\nfilter = "barrier"\nsensing_radius = 8.0\nmax_speed = 5.0\n')
    assert "[FAIL] the drones' speeds bounded by a speed barrier" in over


def test_infeasible_ticks_are_recorded_per_sample():
    """The paper's drones with the default braking (2 m/s^2) meet faster than it can stop
    them: the infeasible ticks, counted per sample and drone, add up to the run's count
    and each drone's, and fall in the samples where the filter acted."""
    from dataclasses import replace

    from formflight.engines import simulate
    from formflight.safety import BarrierFilter
    from formflight.scenario.model import Safety, paper_scenario

    sc = paper_scenario(1).with_settings(mode="sampled", duration=3.0)
    run = simulate(replace(sc, safety=Safety(2.2, BarrierFilter(sensing_radius=8.0))))
    per_sample = run["filter_infeasible"].values
    assert run["filter_infeasible"].dims == ("time", "drone")
    assert per_sample.sum() == run.attrs["filter_infeasible_ticks"] >= 1
    assert (per_sample.sum(axis=0) == run["filter_fallbacks"].values).all()
    assert (run["filter_active"].values[per_sample > 0] > 0).all()


def test_a_drift_larger_than_the_formation_is_flagged():
    """An error growing from 24.6 m to 214 m (less than tenfold) in a formation 20 m
    across is flagged as not converged; the same growth within a formation larger than
    it, a drift that has stopped growing, and a run without the formation's slots (the
    rule's other cases, ``test_the_convergence_rule``) are not."""
    t = np.linspace(0, 40, 401)
    drift = 24.6 + (214 - 24.6) * (t / 40) ** 2

    def run(norms: np.ndarray, across: float) -> xr.Dataset:
        e = np.zeros((norms.size, 1, 3))
        e[:, 0, 0] = norms
        slots = np.array([[0.0, 0, 0], [across, 0, 0]])
        return xr.Dataset(
            {"e": (("time", "drone", "axis"), e[:, [0, 0]]),
             "formation_offset": (("drone", "axis"), slots)},
            attrs={"scenario_name": "s"},
        )  # fmt: skip

    warning = convergence_warning(run(drift, 20.0))
    assert warning is not None and "more than the formation is across (20 m)" in warning
    assert convergence_warning(run(drift, 400.0)) is None
    levelled = np.minimum(drift, 100.0)  # grew, then held: a lag, not a drift
    assert convergence_warning(run(levelled, 20.0)) is None


def test_the_animation_marks_where_the_filter_acted():
    """A filtered run's animation: each frame knows which drones' commands the filter
    changed (the sample period holding it), their markers are ringed in the filter's
    colour, the clock says how many, and the error panel shades the periods."""
    from dataclasses import replace

    from formflight.engines import simulate
    from formflight.results.animate import FILTER_COLOR, Animation, Frames
    from formflight.safety import BarrierFilter
    from formflight.scenario.model import Safety, paper_scenario

    sc = paper_scenario(1).with_settings(mode="sampled", duration=3.0)
    ds = simulate(replace(sc, safety=Safety(2.2, BarrierFilter(sensing_radius=8.0))))
    frames = Frames.from_dataset(ds, fps=10, speed=1.0)
    assert frames.filtered is not None and frames.filtered.shape == frames.err.shape
    k = int(np.flatnonzero(frames.filtered.any(axis=1))[0])
    anim = Animation(ds, frames)
    anim.draw(k)
    i = int(np.flatnonzero(frames.filtered[k])[0])
    assert anim.markers[i].get_markeredgecolor() == FILTER_COLOR
    assert f"filter acting on {int(frames.filtered[k].sum())}" in anim.clock.get_text()
    assert len(anim.ex.patches) >= 1  # the shaded periods
    plain = Frames.from_dataset(simulate(sc), fps=10, speed=1.0)
    assert plain.filtered is None


def test_the_report_has_a_safety_filter_section():
    """A filtered run's HTML report: a summary row with what the filter did and a section
    of where it acted; an unfiltered run's has neither."""
    from dataclasses import replace

    from formflight.engines import simulate
    from formflight.results.report_page import report_html
    from formflight.safety import BarrierFilter
    from formflight.scenario.model import Safety, paper_scenario

    sc = paper_scenario(1).with_settings(mode="sampled", duration=2.0)
    ds = simulate(replace(sc, safety=Safety(2.2, BarrierFilter(sensing_radius=8.0))))
    page = report_html(ds)
    assert "<h2>Safety filter</h2>" in page
    assert f"changed a command during {ds.attrs['filter_active_s']:.3g} s" in page
    assert "Safety filter" not in report_html(simulate(sc))


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 30))
def test_conditional_integration_holds_only_what_winds_the_command_out(seed, n):
    """``held_integration``: a clipped drone holds; a filtered one holds exactly where the
    period's integration (``du``) moves the law's command farther from the applied one
    (to first order in ``du``: ``|change - s du| > |change|`` for small ``s``)."""
    from formflight.plants.limits import held_integration

    rng = np.random.default_rng(seed)
    clipped, filtered = rng.random(n) < 0.3, rng.random(n) < 0.6
    du, change = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    held = held_integration(clipped, filtered, du, change)
    assert (held[clipped]).all()
    s = 1e-6
    farther = np.linalg.norm(change - s * du, axis=1) > np.linalg.norm(change, axis=1)
    clear = np.abs(np.einsum("ni,ni->n", du, change)) > 1e-3  # not a first-order tie
    free = ~clipped & clear
    np.testing.assert_array_equal(held[free], (filtered & farther)[free])


def test_a_filtered_conditional_flight_integrates_where_it_does_not_wind_up(monkeypatch):
    """The sampled engine with ``anti_windup = "conditional"`` and the filter: on a period
    where the filter changed a drone's command (and the limit did not clip it) the
    internal model integrated exactly where its integration ``du = K_2 dz`` points toward
    the applied command (``du . (u_applied - u) >= 0``), and held elsewhere; both happen
    in the paper's jostling start."""
    from dataclasses import replace

    import formflight.engines.sampled as sampled
    from formflight.core.controller import internal_model_effect
    from formflight.scenario.model import Actuation, Safety, paper_scenario

    sc = paper_scenario(1).with_settings(mode="sampled", duration=3.0)
    act = Actuation(u_max=np.full(sc.n_drones, 30.0), kind="norm", anti_windup="conditional")
    sc = replace(sc, actuation=act, safety=Safety(1.0, BarrierFilter(sensing_radius=8.0)))
    swarm = sampled.SampledSwarm(sc)
    assert swarm.safety is not None
    seen = {"integrated": 0, "held": 0}
    record, rule = swarm.safety.apply, sampled.held_integration
    last: dict[str, np.ndarray] = {}

    def apply(p, v, u, t):  # type: ignore[no-untyped-def]
        out, filtered = record(p, v, u, t)
        last.update(u=u.copy(), applied=out.copy(), filtered=filtered.copy())
        return out, filtered

    def held(clipped, filtered, du, change):  # type: ignore[no-untyped-def]
        last.update(du=du.copy())
        return rule(clipped, filtered, du, change)

    swarm.safety.apply = apply  # type: ignore[method-assign]
    monkeypatch.setattr(sampled, "held_integration", held)
    for _ in range(300):
        z_before = swarm.state.z.copy()
        last.clear()
        swarm.step()
        free = last["filtered"] & ~swarm.clipped
        if not free.any():
            continue
        moved = (swarm.state.z != z_before).any(axis=(1, 2))
        toward = np.einsum("ni,ni->n", last["du"], last["applied"] - last["u"]) >= 0.0
        np.testing.assert_array_equal(moved[free], toward[free])
        # the rule saw the tick's own integration: the moved drones' du is K_2 dz
        du = internal_model_effect(swarm.model.K, swarm.state.z, z_before)
        np.testing.assert_allclose(du[moved], last["du"][moved], rtol=1e-12, atol=1e-12)
        seen["integrated"] += int((free & moved).sum())
        seen["held"] += int((free & ~moved).sum())
    assert seen["integrated"] > 0 and seen["held"] > 0
