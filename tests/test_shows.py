"""Shows (issue 27): the slot schedule's maths, the plan, the file keys, and what a
moving formation costs the law with and without its feedforward."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks._shows import ENTRIES, planned, reassigned, small_show, small_show_text
from formflight.engines import simulate
from formflight.errors import ScenarioError
from formflight.scenario.build import load_scenario, parse_document
from formflight.scenario.model import Scenario
from formflight.scenario.read import parse_text
from formflight.shows.schedule import PEAK_ACCEL, PEAK_SPEED, SlotSchedule, quintic, schedule_error

EPS = np.finfo(float).eps


def test_quintic_is_c2_with_its_peaks() -> None:
    h, h1, h2 = quintic(np.array([0.0, 1.0]))
    np.testing.assert_array_equal(h, [0.0, 1.0])
    np.testing.assert_array_equal(h1, [0.0, 0.0])
    np.testing.assert_array_equal(h2, [0.0, 0.0])
    s = np.linspace(0.0, 1.0, 200_001)
    h, h1, h2 = quintic(s)
    assert np.abs(h1).max() == pytest.approx(PEAK_SPEED, rel=1e-12)  # at s = 1/2, sampled
    assert np.abs(h2).max() == pytest.approx(PEAK_ACCEL, rel=1e-9)
    # h' and h'' are h's derivatives (central differences, O(ds^2))
    ds = s[1] - s[0]
    np.testing.assert_allclose(np.gradient(h, ds)[1:-1], h1[1:-1], atol=1e-8)
    np.testing.assert_allclose(np.gradient(h1, ds)[1:-1], h2[1:-1], atol=1e-7)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 20))
def test_schedule_is_continuous_and_consistent(seed: int, n: int) -> None:
    """p_f, p_f' and p_f'' of every drone: continuous at every entry's start and end (C2),
    derivatives those of p_f, peaks as :meth:`SlotSchedule.peaks` states."""
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 4))
    T = rng.uniform(0.5, 3.0, size=k)
    gaps = rng.uniform(0.0, 2.0, size=k)
    times = gaps[0] + np.concatenate([[0.0], np.cumsum(T[:-1] + gaps[1:])])
    assert schedule_error(times, T) is None
    sch = SlotSchedule(times, T, rng.normal(scale=5.0, size=(k + 1, n, 3)))
    for j in range(k):
        for edge in (times[j], times[j] + T[j]):
            a, b = sch.at(edge - 1e-9), sch.at(edge + 1e-9)
            for x, y, scale in zip(a, b, (1e-7, 1e-5, 1e-3)):
                np.testing.assert_allclose(x, y, atol=scale * 100)
        t = np.linspace(times[j], times[j] + T[j], 1001)
        pf, v, acc = (np.stack(q) for q in zip(*(sch.at(float(x)) for x in t)))
        dt = t[1] - t[0]
        # a central difference is off by at most max |p_f'''| dt^2 / 6 (the quintic's
        # third derivative is at most 60 on [0, 1]: 60 D / T^3), plus rounding
        d = float(np.linalg.norm(sch.slots[j + 1] - sch.slots[j], axis=-1).max())
        tol = 1.01 * 10.0 * d * dt**2 / T[j] ** 3 + 1e-12 * (1.0 + d) / dt
        np.testing.assert_allclose(np.gradient(pf, dt, axis=0)[1:-1], v[1:-1], atol=tol)
        speed, accel = sch.peaks()
        assert np.linalg.norm(v, axis=-1).max() <= speed[j] * (1 + 1e-12)
        assert np.linalg.norm(v, axis=-1).max() >= speed[j] * (1 - 1e-6)
        assert np.linalg.norm(acc, axis=-1).max() <= accel[j] * (1 + 1e-12)
    np.testing.assert_array_equal(sch.at(float(times[-1] + T[-1] + 1))[0], sch.slots[-1])
    np.testing.assert_array_equal(sch.at(0.0)[0], sch.slots[0])


def test_schedule_timing_errors() -> None:
    ok = np.array([1.0, 5.0]), np.array([2.0, 2.0])
    assert schedule_error(*ok) is None
    assert schedule_error(np.array([1.0, 2.0]), np.array([2.0, 1.0]))[:2] == (1, "t")
    assert schedule_error(np.array([3.0, 2.0]), np.array([0.5, 1.0]))[:2] == (1, "t")
    assert schedule_error(np.array([1.0]), np.array([0.0]))[:2] == (0, "transition")
    assert schedule_error(np.array([10.0]), np.array([1.0]), duration=5.0)[:2] == (0, "t")
    assert small_show(ENTRIES.replace("t = 8.0", "t = 80.0")).show is not None  # cut short: flies


def test_file_keys_make_the_plan_and_it_round_trips() -> None:
    sc = small_show()
    plan = sc.show
    assert plan is not None and plan.n_entries == 2
    np.testing.assert_array_equal(plan.times, [3.0, 8.0])
    # the inline offsets turned by 90 degrees about z, then moved by the centre
    np.testing.assert_allclose(
        plan.shapes[2], [[0, 0, 1], [0, 3, 1], [0, 6, 1], [0, 9, 1]], atol=1e-12
    )
    back = Scenario.from_dict(sc.to_dict())
    assert back.show is not None
    np.testing.assert_array_equal(back.show.slots, plan.slots)
    np.testing.assert_array_equal(back.formation, sc.formation)
    perm = np.array([2, 0, 3, 1])
    moved = sc.relabelled(perm)
    assert moved.show is not None
    np.testing.assert_array_equal(moved.show.slots, plan.slots[:, perm])


@pytest.mark.parametrize(
    ("entries", "field", "words"),
    [
        (ENTRIES.replace("t = 8.0", "t = 6.0"), "formation.schedule[1].t", "runs to 7 s"),
        (ENTRIES.replace("t = 8.0", "t = 2.0"), "formation.schedule[1].t", "not after"),
        (ENTRIES.replace("[9, 0, 0]]", "]"), "formation.schedule[1].offsets", "has 3 entries"),
        (ENTRIES.replace('shape = "ring"', 'shape = "ring"\nfile = "x.csv"'),
         "formation.schedule[0]", "both 'shape' and 'file'"),
        (ENTRIES.replace("rotation = 90", "columns = 2"), "formation.schedule[1].columns",
         "named 'shape' only"),
        (ENTRIES.replace("transition = 3.0", "transition = 0.0"),
         "formation.schedule[1].transition", "must be > 0"),
    ],
)  # fmt: skip
def test_bad_schedules_name_the_field(entries: str, field: str, words: str) -> None:
    with pytest.raises(ScenarioError) as err:
        small_show(entries)
    assert err.value.field == field
    assert words in err.value.message


def test_points_files(tmp_path: Path) -> None:
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    (tmp_path / "p.csv").write_text("x,y,z\n" + "\n".join(",".join(map(str, p)) for p in pts))
    np.save(tmp_path / "p.npy", pts[:, :2])
    for name in ("p.csv", "p.npy"):
        entries = (
            f'[[formation.schedule]]\nt = 1.0\ntransition = 2.0\nfile = "{name}"\nscale = 2.0\n'
        )
        path = tmp_path / f"show-{name}.toml"
        path.write_text(small_show_text(entries))
        sc = load_scenario(path)
        assert sc.show is not None
        np.testing.assert_array_equal(sc.show.shapes[1], 2 * pts)
    (tmp_path / "q.csv").write_text("1,2,3\n4,5,6\n")
    entries = '[[formation.schedule]]\nt = 1.0\ntransition = 2.0\nfile = "q.csv"\n'
    (tmp_path / "bad.toml").write_text(small_show_text(entries))
    with pytest.raises(ScenarioError, match="has 2 points; needs one per drone"):
        load_scenario(tmp_path / "bad.toml")


def test_no_schedule_no_plan() -> None:
    sc = small_show(entries="")
    assert sc.show is None
    assert "show" not in sc.to_dict()


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_the_feedforward_makes_a_transition_free_under_the_nominal_model(mode: str) -> None:
    """With the nominal model true, ``x - (p_f - p_f(0), p_f')`` flies the constant
    formation's closed loop exactly (docs/theory.md): the tracking error of the show is
    that of the same flight without the schedule, to the integrator's tolerance
    (continuous) or to the O(dt^2) of a feedforward held over a period (sampled); without
    the feedforward a transition costs metres."""
    sc = small_show().with_settings(mode=mode, rtol=1e-9, atol=1e-11)
    assert sc.show is not None
    const = simulate(replace(sc, show=None))
    cost = {}
    for ff in ("slot", "none"):
        ds = simulate(replace(sc, show=replace(sc.show, feedforward=ff)))
        cost[ff] = float(np.abs(ds.e.values - const.e.values).max())
        assert "p_f" in ds and "slot" in ds
    # sampled: the nominal-model term held over a period from its middle, O(dt^2)
    bound = 1e-5 if mode == "continuous" else 2e-3
    assert cost["slot"] < bound
    assert cost["none"] > 0.5


def test_the_continuous_engine_saturates_the_command_with_its_feedforward() -> None:
    """With ``u_max`` the continuous engine saturates the law's command plus the
    feedforward, as the sampled engine's plant does: the sampled flight (zero-order hold)
    converges to the continuous one at first order in the period (4 x fewer metres at a
    4 x shorter period). Saturating the law alone and adding the feedforward after would
    fly another loop (measured: 48 m apart at every rate)."""
    sc = small_show()
    limited = replace(sc, actuation=replace(sc.actuation, u_max=np.full(4, 4.0)))
    c = simulate(limited.with_settings(mode="continuous", duration=8.0, rtol=1e-7, atol=1e-9))
    assert c.saturated.values.mean() > 0.3  # the limit is met, in the transition too
    gap = []
    for rate in (250.0, 1000.0):
        ds = simulate(limited.with_settings(mode="sampled", duration=8.0, rate_hz=rate))
        gap.append(float(np.abs(ds.p.values - c.p.values).max()))
    assert gap[1] < 0.1 and gap[1] < gap[0] / 3, gap


EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "show.toml"


def test_check_reports_each_shape_and_refuses_close_slots() -> None:
    from formflight.scenario.checks import check
    from formflight.scenario.show_checks import SHOW_ACCEL, SHOW_END, SHOW_ENTRIES, SHOW_SLOTS

    text = small_show_text() + ('[safety]\nradius = 0.5\nfilter = "barrier"\n')
    text = text.replace("v_init = [0.0, 0.0, 0.0]\n", "v_init = [0.0, 0.0, 0.0]\nu_max = 1.0\n")

    lines = {c.name: c for c in check(parse_document(parse_text(text, "toml"))).conditions}
    assert lines[SHOW_SLOTS].ok and lines[SHOW_SLOTS].grade == "standing"
    rows = lines[SHOW_ENTRIES].detail.split("\n")  # one per entry, each with its figures
    assert [r.split(":")[0] for r in rows] == ["formation.schedule[0]", "formation.schedule[1]"]
    slots = small_show().show.slots  # type: ignore[union-attr]
    peak = PEAK_ACCEL * np.linalg.norm(slots[1] - slots[0], axis=-1).max() / 4.0**2
    assert f"{peak:.3g} m/s^2 ({peak:.0%} of the limit), CAPT met, moves " in rows[0]
    # ring of 4 m over 4 s: 5.77 x 4.2 m / 16 s^2 = 1.5 m/s^2 for a drone, beyond u_max = 1
    assert lines[SHOW_ACCEL].ok is False and lines[SHOW_ACCEL].drones
    close = text.replace("radius = 4.0", "radius = 0.6")
    lines = {c.name: c for c in check(parse_document(parse_text(close, "toml"))).conditions}
    assert lines[SHOW_SLOTS].ok is False
    assert "formation.schedule[0]" in lines[SHOW_SLOTS].detail
    late = text.replace("t = 8.0", "t = 80.0")
    lines = {c.name: c for c in check(parse_document(parse_text(late, "toml"))).conditions}
    assert lines[SHOW_END].ok is False and "formation.schedule[1]" in lines[SHOW_END].detail
    # a Crazyflie's command limit (5.52 m/s^2 in every direction) instead of u_max: the
    # ring in 2 s asks 5.77 x 4.2 m / 4 s^2 = 6.1 m/s^2 of a slot
    quad = text.replace("u_max = 1.0\n", "").replace("transition = 4.0", "transition = 2.0")
    quad = quad.replace("dE = 0.0\ndGamma = 0.0\n", "")
    quad += '[plant]\nmodel = "rotorpy"\nvehicle = "crazyflie"\ncommand_limit = "vehicle"\n'
    lines = {c.name: c for c in check(parse_document(parse_text(quad, "toml"))).conditions}
    assert lines[SHOW_ACCEL].ok is False and "command limit" in lines[SHOW_ACCEL].detail


def test_the_example_show_checks_and_flies_apart() -> None:
    """examples/show.toml: every check holds, and the flight keeps the radius at every
    sample with the optimal assignment, on shorter paths than the index order's plan."""
    from formflight.scenario.build import load_spec
    from formflight.scenario.checks import check
    from formflight.scenario.read import read_document
    from formflight.scenario.show_checks import SHOW_CAPT

    spec = load_spec(EXAMPLE)
    report = check(spec)
    assert all(c.ok is not False for c in report.conditions), [
        c.name for c in report.conditions if c.ok is False
    ]
    capt = {c.name: c for c in report.conditions}[SHOW_CAPT]
    assert capt.ok, capt.detail
    doc = read_document(EXAMPLE)
    doc["formation"]["assign"] = "index"  # the same shapes in the given order: crossings
    crossed = {c.name: c for c in check(parse_document(doc, str(EXAMPLE))).conditions}
    assert crossed[SHOW_CAPT].ok is False and crossed[SHOW_CAPT].drones
    sc = spec.scenario()
    assert sc.show is not None and sc.show.assign == "optimal" and sc.show.n_entries >= 3
    ds = simulate(sc)
    assert float(ds.min_separation.min()) >= sc.safety.radius
    assert planned(sc) < planned(reassigned(sc, "index"))


def test_each_drone_process_flies_its_own_schedule_as_the_engine() -> None:
    """The swarm runtime's agents, in lockstep, each with only its own slot schedule
    (runtime.agent.DroneAgent.slots, N = 1): the sampled engine's trajectory in a show."""
    from formflight.engines.sampled import SampledSwarm
    from formflight.runtime import run_lockstep
    from formflight.scenario.model import paper_scenario
    from tests.random_scenarios import with_random_show

    sc = paper_scenario(1).with_settings(mode="sampled", rate_hz=100.0, duration=1.5)
    sc = with_random_show(sc, 3)
    res = run_lockstep(sc, 120)
    node = next(iter(res.drones.values()))
    assert node.agent.slots is not None and node.agent.slots.schedule.slots.shape[1] == 1
    eng = SampledSwarm(sc)
    p = [eng.state.p.copy()]
    for _ in range(120):
        eng.step()
        p.append(eng.state.p.copy())
    np.testing.assert_allclose(res.p, np.array(p), rtol=0, atol=1e-9)


def test_the_report_draws_the_shapes() -> None:
    from formflight.results.report_page import report_html
    from formflight.results.show_figure import shapes_figure

    sc = small_show().with_settings(duration=4.0)
    ds = simulate(sc)
    fig = shapes_figure(ds)
    assert fig is not None and len(fig.data) == 3  # the start and two entries
    np.testing.assert_allclose(
        np.asarray(fig.data[2].x, dtype=float), sc.show.slots[2, :, 0], atol=1e-5
    )
    assert "<h2>Shapes</h2>" in report_html(ds)
    assert shapes_figure(simulate(replace(sc, show=None))) is None


def test_a_campaign_ships_the_points_files(tmp_path: Path) -> None:
    """A sweep's client reads a show's points files once and ships them (their hashes in
    the point's): a worker builds the scenario from the bundle, not the disk."""
    from formflight.scenario.files import bundled, hashes, read_bundle, references
    from formflight.scenario.read import read_document

    pts = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0], [2, 2, 0]])
    (tmp_path / "p.csv").write_text("\n".join(",".join(map(str, p)) for p in pts))
    entries = '[[formation.schedule]]\nt = 1.0\ntransition = 2.0\nfile = "p.csv"\n'
    path = tmp_path / "show.toml"
    path.write_text(small_show_text(entries))
    doc = read_document(path)
    assert references(doc) == [("formation.schedule[0].file", "p.csv")]
    bundle = read_bundle(doc, str(path))
    assert list(hashes(bundle)) == ["p.csv"]
    (tmp_path / "p.csv").unlink()
    with bundled(bundle):
        sc = parse_document(doc, str(path)).scenario()
    assert sc.show is not None
    np.testing.assert_array_equal(sc.show.shapes[1], pts)


def test_run_replays_a_show_from_its_result_file(tmp_path: Path) -> None:
    """``formflight run RESULT.nc`` of a show flies the plan the file stores (the same
    assignment, not made again): the same positions and offsets, bit for bit."""
    import subprocess
    import sys

    import xarray as xr

    path = tmp_path / "show.toml"
    path.write_text(small_show_text(assign="optimal"))

    def ff(*args: str) -> None:
        cmd = [sys.executable, "-m", "formflight", "run", *args, "--no-progress"]
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, (out.returncode, out.stderr)

    ff(str(path), "--out", str(tmp_path / "a"))
    ff(str(tmp_path / "a" / "show.nc"), "--out", str(tmp_path / "b"))
    with (
        xr.open_dataset(tmp_path / "a" / "show.nc") as a,
        xr.open_dataset(tmp_path / "b" / "show.nc") as b,
    ):
        assert "p_f" in a and "slot" in a
        np.testing.assert_array_equal(a.p.values, b.p.values)
        np.testing.assert_array_equal(a.p_f.values, b.p_f.values)
        np.testing.assert_array_equal(a.slot.values, b.slot.values)
