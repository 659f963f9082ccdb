"""The delay margin of the observer's consensus loop (``scenario.delay_margin``), held to
closed forms, to the maths' properties and to direct simulation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formflight.engines import simulate
from formflight.scenario import load_spec
from formflight.scenario.checks import DELAY_MARGIN, check
from formflight.scenario.delay_margin import (
    delay_margin,
    observer_loop,
    tick_crossing,
    tick_margin,
    tick_radius,
    tick_stable,
)


@pytest.mark.parametrize(("a0", "a1"), [(-1.0, -2.0), (0.0, -1.0), (-0.5, -3.0), (0.3, -1.0)])
def test_scalar_closed_form(a0: float, a1: float) -> None:
    """x' = a0 x + a1 x(t - tau): tau* = arccos(-a0 / a1) / sqrt(a1^2 - a0^2)."""
    want = math.acos(-a0 / a1) / math.sqrt(a1 * a1 - a0 * a0)
    assert delay_margin(np.array([[a0]]), np.array([[a1]])) == pytest.approx(want, rel=1e-9)


def test_delay_independent_and_unstable() -> None:
    assert delay_margin(np.array([[-2.0]]), np.array([[1.0]])) == math.inf  # |a1| < -a0
    assert delay_margin(np.array([[1.0]]), np.array([[-0.5]])) == 0.0  # unstable at tau = 0


def test_time_scaling() -> None:
    """Scaling both matrices by c divides the margin by c."""
    A0 = np.array([[-1.0, 0.5], [0.0, -0.8]])
    A1 = np.array([[0.0, -1.5], [-1.2, 0.3]])
    base = delay_margin(A0, A1)
    assert math.isfinite(base)
    assert delay_margin(3.0 * A0, 3.0 * A1) == pytest.approx(base / 3.0, rel=1e-6)


def _simulate_dde(A0: np.ndarray, A1: np.ndarray, tau: float, T: float, h: float) -> float:
    """How x' = A0 x + A1 x(t - tau), x = 1 on [-tau, 0], grows: the largest |x| over the
    last quarter of [0, T] over that of the quarter before (Heun's method, tau a whole
    number of steps)."""
    d = round(tau / h)
    n = round(T / h)
    x = np.ones((n + d + 1, A0.shape[0]))
    for k in range(d, n + d):
        f0 = A0 @ x[k] + A1 @ x[k - d]
        pred = x[k] + h * f0
        f1 = A0 @ pred + A1 @ x[k + 1 - d]
        x[k + 1] = x[k] + 0.5 * h * (f0 + f1)
    q = n // 4
    return float(np.abs(x[-q:]).max() / np.abs(x[-2 * q : -q]).max())


def _weak_ring(mu: float = 1.0) -> np.ndarray:
    """A 3-drone directed ring heard by drone 1 with a weak leader weight: finite margin."""
    A = np.zeros((4, 4))
    A[1, 0], A[2, 1], A[3, 2], A[1, 3] = 0.05, 1.0, 1.0, 1.0
    return A


def test_direct_simulation_brackets_the_margin() -> None:
    loop = observer_loop(np.array([0.0, 1.0]), _weak_ring(), 1.0)  # harmonic leader
    A0, A1 = loop.continuous()
    tau = delay_margin(A0, A1)
    assert 1.0 < tau < 2.0
    h = tau / 200
    below = _simulate_dde(A0, A1, 0.8 * tau, 400.0, h)
    above = _simulate_dde(A0, A1, 1.25 * tau, 400.0, h)
    assert below < 0.9 and above > 1.1


def test_acyclic_graph_is_delay_independent() -> None:
    """On an acyclic graph A1 is nilpotent: every delay is stable (the paper's graph)."""
    spec = load_spec("examples/paper.toml")
    loop = observer_loop(spec.leader().alpha0, spec.graph, spec.mu_zeta)
    assert loop.acyclic
    assert delay_margin(*loop.continuous()) == math.inf
    assert tick_margin(loop, 0.01, "hold", 500).first is None


def test_tick_margin_agrees_with_the_augmented_matrix_and_the_continuous_one() -> None:
    loop = observer_loop(np.array([0.0, 1.0]), _weak_ring(), 1.0)
    tau = delay_margin(*loop.continuous())
    for rate in (50.0, 100.0):
        F0, F1 = loop.ticks(1.0 / rate, 1, "hold")
        Dc = tick_crossing(F0, F1)
        D = math.ceil(Dc)
        assert tick_radius(*loop.ticks(1.0 / rate, D - 1, "hold"), D - 1) < 1.0
        assert tick_radius(*loop.ticks(1.0 / rate, D, "hold"), D) > 1.0
        # the tick system lags the continuous one by about half a period (the hold)
        assert abs(Dc / rate - tau) < 1.0 / rate


def test_extrapolate_margin_is_the_first_unstable_delay() -> None:
    """Full scan: every delay below the margin stable, the margin itself not."""
    spec = load_spec("examples/hard-digraph.toml")
    loop = observer_loop(spec.leader().alpha0, spec.graph, spec.mu_zeta)
    tm = tick_margin(loop, 0.01, "extrapolate", 30)
    assert tm.first is not None
    assert all(tick_stable(loop, 0.01, D, "extrapolate")[0] for D in range(tm.first))
    assert not tick_stable(loop, 0.01, tm.first, "extrapolate")[0]


def _with_network(path: str, table: str, tmp_path) -> str:  # type: ignore[no-untyped-def]
    text = open(path).read().replace("rate_hz = 100.0\n", 'rate_hz = 100.0\nmode = "sampled"\n')
    out = tmp_path / "net.toml"
    out.write_text(text + "\n[network]\n" + table)
    return str(out)


def test_check_reports_the_margin(tmp_path) -> None:  # type: ignore[no-untyped-def]
    ok = _with_network(
        "examples/hard-digraph.toml", 'delay = 0.05\nhold = "extrapolate"\n', tmp_path
    )
    line = next(c for c in check(load_spec(ok)).conditions if c.name == DELAY_MARGIN)
    assert line.ok is True and line.grade == "sufficient"
    bad = _with_network(
        "examples/hard-digraph.toml", 'delay = 0.2\nhold = "extrapolate"\n', tmp_path
    )
    report = check(load_spec(bad))
    line = next(c for c in report.conditions if c.name == DELAY_MARGIN)
    assert line.ok is False and "margin 10 ticks" in line.detail
    assert report.status == 1
    lossy = check(load_spec("examples/lossy-paper.toml"))
    line = next(c for c in lossy.conditions if c.name == DELAY_MARGIN)
    assert line.ok is True and "every delay" in line.detail


def test_check_suggests_extrapolate_only_where_it_is_stable(tmp_path) -> None:  # type: ignore[no-untyped-def]
    def detail(table: str) -> str:
        spec = load_spec(_with_network("examples/hard-digraph.toml", table, tmp_path))
        return next(c for c in check(spec).conditions if c.name == DELAY_MARGIN).detail

    assert "'extrapolate' is stable" in detail('delay = 0.05\nhold = "hold"\n')  # 5 < 10 ticks
    assert "'extrapolate'" not in detail('delay = 0.2\nhold = "hold"\n')  # beyond its margin
    paper = check(load_spec("examples/lossy-paper.toml"))
    assert (
        "'extrapolate' is stable"
        in next(c for c in paper.conditions if c.name == DELAY_MARGIN).detail
    )


def _paper_lossy(delay: float, hold: str, duration: float | None = None) -> str:
    text = open("examples/lossy-paper.toml").read().split("\n[network]\n")[0]
    if duration is not None:
        text = text.replace("duration = 100.0", f"duration = {duration}")
    return text + f'\n[network]\ndelay = {delay}\nhold = "{hold}"\n'


def test_extrapolate_is_advised_only_where_its_transient_is_no_worse_than_holds() -> None:
    """Near its margin (99 ticks on the paper at 100 Hz) extrapolation stays stable but is
    so badly damped that its linearised response to a unit estimate error peaks at 1e5 and
    more: check no longer advises it there (it did, and the flight went 1e5 m off), and
    says why; at small delays the advice stands. The engine agrees with the peaks."""
    from formflight.scenario.build import loads_scenario, parse_document
    from formflight.scenario.delay_margin import transient_peak
    from formflight.scenario.network_checks import PEAK_RATIO
    from formflight.scenario.read import parse_text

    def detail(delay: float) -> str:
        spec = parse_document(parse_text(_paper_lossy(delay, "hold"), "toml"))
        return next(c for c in check(spec).conditions if c.name == DELAY_MARGIN).detail

    assert "'extrapolate' is stable for these delays too" in detail(0.05)
    near = detail(0.97)
    assert "'extrapolate' would be stable too but badly damped" in near, near
    assert "keep 'hold'" in near
    sc = loads_scenario(_paper_lossy(0.97, "hold"))
    loop = observer_loop(sc.leader.alpha0, sc.graph, sc.gains.mu_zeta)
    peaks = [transient_peak(loop, 0.01, D, "extrapolate") for D in (5, 50, 90, 97)]
    held = [transient_peak(loop, 0.01, D, "hold") for D in (5, 50, 90, 97)]
    assert all(p is not None for p in peaks + held)
    assert peaks == sorted(peaks) and peaks[-1] > 1e4 * held[-1]  # type: ignore[operator]
    assert peaks[0] <= PEAK_RATIO * held[0]  # type: ignore[operator]
    # the nonlinear engine: 15 s at 0.97 s of delay
    errs = {}
    for hold in ("hold", "extrapolate"):
        ds = simulate(loads_scenario(_paper_lossy(0.97, hold, duration=15.0)))
        errs[hold] = float(np.nanmax(np.linalg.norm(ds["e"].values, axis=-1)))
    assert errs["extrapolate"] > 100 * errs["hold"], errs
