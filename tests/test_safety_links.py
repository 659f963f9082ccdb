"""The safety filter against neighbours whose states arrive over lossy, late links: how far
a stale neighbour can have got (against an exact simulation of any acceleration within the
bound), the compiled mirror against the reference, and flights with loss and delay."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.engines import simulate
from formflight.errors import ScenarioError
from formflight.network import Delay, Dropout, Loss, NetworkModel
from formflight.safety import BarrierFilter, BarrierParams, SafetyFilter
from formflight.safety import barrier as B
from formflight.safety.stale import stale_reach
from formflight.scenario.model import Actuation, Safety, paper_scenario


def _params(n: int, accel: float, braking: float, dt: float = 0.01) -> BarrierParams:
    E = np.zeros((n, 3, 3))
    G = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    spec = BarrierFilter(sensing_radius=3.0, braking=braking, neighbour_accel=accel)
    return BarrierParams.resolve(spec, 0.3, E, G, np.full(n, 4.0), True, dt)


Segment = tuple[np.ndarray, np.ndarray]


def _segment_excess(new: Segment, old: Segment) -> float:
    """The largest distance of a point of segment ``new`` from segment ``old`` (both
    ``(start, end)``; sampled finely, and exact at the ends)."""
    lam = np.linspace(0.0, 1.0, 201)[:, None]
    pts = new[0] + lam * (new[1] - new[0])
    d = old[1] - old[0]
    dd = float(d @ d)
    t = np.clip(((pts - old[0]) @ d) / dd, 0.0, 1.0) if dd > 0 else np.zeros(len(pts))
    return float(np.linalg.norm(pts - (old[0] + t[:, None] * d), axis=1).max())


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 12), st.floats(0.5, 20.0), st.floats(0.5, 10.0))
def test_a_stale_neighbour_stays_within_its_reach(seed, age, accel, braking):
    """A drone received ``age`` ticks ago flies on under random accelerations within the
    bound (a double integrator, exact): at every tick up to the next one its stopping
    segment lies within ``stale_reach`` of the received one."""
    rng = np.random.default_rng(seed)
    prm = _params(1, accel, braking)
    dt = prm.tick
    p = rng.normal(size=3)
    v = rng.normal(size=3) * rng.uniform(0, 6)
    old = (p.copy(), B.stops(p, v, prm))
    reach = float(stale_reach(np.array([age]), v[None], prm)[0])
    for _ in range(age + 1):
        a = rng.normal(size=3)
        a *= accel * rng.uniform(0.0, 1.0) ** 0.2 / np.linalg.norm(a)
        p = p + v * dt + 0.5 * a * dt * dt
        v = v + a * dt
        assert _segment_excess((p, B.stops(p, v, prm)), old) <= reach * (1 + 1e-12)


def _swarm(seed: int, n: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    p = rng.uniform(0, 4, size=(n, 3))
    v = rng.normal(size=(n, 3))
    u = rng.normal(size=(n, 3)) * 4
    return p, v, u


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 40), st.floats(0.0, 0.3))
def test_the_compiled_filter_with_received_states_is_the_reference(seed, n, missing):
    """Random swarms whose neighbours' states are received stale (random errors, ages, a
    share never received): the compiled filter's commands and statuses are the
    reference's (kept and changed ones to the solver's accuracy)."""
    rng = np.random.default_rng(seed)
    p, v, u = _swarm(seed, n)
    prm = _params(n, 8.0, 2.0)
    model = (prm.E_nom, prm.G_nom, np.zeros((n, 3)))
    comp = SafetyFilter(prm, compiled=True)
    _, nbr = comp.candidates(p)
    qp = p[nbr] + rng.normal(size=(nbr.size, 3)) * 0.05
    qv = v[nbr] + rng.normal(size=(nbr.size, 3)) * 0.1
    qp[rng.uniform(size=nbr.size) < missing] = np.nan
    rho = stale_reach(rng.integers(0, 6, size=nbr.size), qv, prm)
    got = comp.apply(p, v, u, model, received=(qp, qv, rho))
    want = SafetyFilter(prm, compiled=False).apply(p, v, u, model, received=(qp, qv, rho))
    same = got.status == want.status
    assert same.mean() >= 0.9
    exact = same & ((want.status == B.KEPT) | (want.status == B.CHANGED))
    scale = 1.0 + np.abs(u).max() + np.abs(want.u).max()
    assert np.abs(got.u[exact] - want.u[exact]).max(initial=0) <= 1e-7 * scale
    fell = same & (want.status == B.FALLBACK)  # both brake
    assert np.abs(got.u[fell] - want.u[fell]).max(initial=0) <= 1e-9 * scale
    assert np.isfinite(got.u).all()


def _box(n: int, duration: float) -> tuple:
    """``n`` paper drones limited to 4 m/s^2 starting at random in a box of mean spacing
    1 m (none closer than 0.6 m), into a 2 m grid; the filter senses 2 m."""
    from scipy.spatial import cKDTree

    from formflight.core.graph import Graph
    from formflight.scenario.generators import knn, leader_edges

    base = paper_scenario(1)
    rng = np.random.default_rng(3)
    p0 = rng.uniform(0, n ** (1 / 3), size=(n, 3))
    while (close := cKDTree(p0).query_pairs(0.6, output_type="ndarray")).size:
        redo = np.unique(close[:, 1])
        p0[redo] = rng.uniform(0, n ** (1 / 3), size=(redo.size, 3))
    cols = int(np.ceil(np.sqrt(n)))
    k = np.arange(n)
    slots = np.stack([2.0 * (k % cols), -2.0 * (k // cols), np.zeros(n)], axis=1)
    drones = list(range(1, n + 1))
    graph = Graph.from_edges(n, knn(drones, slots, 3) + leader_edges(drones[:5]))
    plant = base.plant.__class__(
        *(np.broadcast_to(getattr(base.plant, f)[0], (n, 3, 3)).copy()
          for f in ("E_nom", "Gamma_nom", "dE", "dGamma"))
    )  # fmt: skip
    gains = base.gains.of(n, 1.0, 4.0, 1.0)
    sc = replace(base, graph=graph, formation=slots, plant=plant, p_init=p0,
                 v_init=np.zeros((n, 3)), gains=gains, name="box")  # fmt: skip
    sc = sc.with_settings(mode="sampled", duration=duration, sample_interval=0.05)
    return replace(sc, actuation=Actuation(np.full(n, 4.0), "norm", "conditional"))


def test_a_crowd_over_lossy_late_links_keeps_the_radius():
    """40 drones from a crowd, their states lost one time in five and 50 ms late: without
    the filter they collide; with it every sample keeps the 0.3 m radius, the states'
    loss and age are recorded, and the drones that could not be sure of a neighbour
    braked (infeasible ticks, counted)."""
    sc = _box(40, 3.0)
    net = NetworkModel(seed=4, loss=Loss(good=0.2), delay=Delay(base=0.05))
    off = simulate(replace(sc, network=net))
    safe = Safety(0.3, BarrierFilter(sensing_radius=2.0, max_speed="auto", neighbours="links"))
    on = simulate(replace(sc, network=net, safety=safe))
    assert float(off.min_separation.min()) < 0.3
    assert float(on.min_separation.min()) >= 0.3
    assert on.attrs["filter_state_lost"] == pytest.approx(0.2, abs=0.03)
    assert 0.05 <= on.attrs["filter_state_age_max_s"] <= 1.0
    assert np.isfinite(on.p.values).all()


def test_links_without_loss_or_delay_give_the_states_as_they_are():
    """A [network] table with perfect links: every received state is this tick's (the
    filter sees what direct sensing sees, against a one-tick reach)."""
    from formflight.engines.sensing import StateLinks

    sc = _box(30, 1.0)
    sc = replace(sc, network=NetworkModel(seed=1))
    sc = replace(sc, safety=Safety(0.3, BarrierFilter(neighbours="links")))
    from formflight.engines.safety import barrier_params

    prm = barrier_params(sc)
    links = StateLinks(sc, prm)
    filt = SafetyFilter(prm)
    rng = np.random.default_rng(0)
    p, v = sc.p_init.copy(), rng.normal(size=(30, 3))
    for k in range(5):
        start, nbr = filt.candidates(p)
        qp, qv, rho = links.update(k, p, v, start, nbr)
        assert np.array_equal(qp, p[nbr]) and np.array_equal(qv, v[nbr])
        assert np.allclose(rho, stale_reach(np.zeros(nbr.size), v[nbr], prm))
        p = p + v * 0.01


def test_a_dropped_link_silences_its_state_messages_too():
    """A dropout of the graph link ``j -> i`` over its first 3 ticks: ``i`` holds no state
    of ``j`` until tick 3 (perfect links otherwise: every other state is this tick's)."""
    from formflight.engines.safety import barrier_params
    from formflight.engines.sensing import StateLinks

    base = replace(_box(30, 1.0), network=NetworkModel(seed=1))
    sc = replace(base, safety=Safety(0.3, BarrierFilter(neighbours="links")))
    filt = SafetyFilter(barrier_params(sc))
    p, v = sc.p_init.copy(), np.zeros((30, 3))
    start, nbr = filt.candidates(p)
    recv = np.repeat(np.arange(30), np.diff(start))
    edges = {(j, i) for j, i, _ in sc.graph.edges}
    c = next(c for c in range(nbr.size) if (nbr[c] + 1, recv[c] + 1) in edges)
    end = 3 / sc.simulation.rate_hz
    cut = Dropout(int(nbr[c]) + 1, 0.0, end, to=int(recv[c]) + 1)
    sc = replace(sc, network=NetworkModel(seed=1, dropouts=(cut,)))
    links = StateLinks(sc, barrier_params(sc))
    others = np.arange(nbr.size) != c
    for k in range(5):
        qp = links.update(k, p, v, start, nbr)[0]
        assert np.array_equal(qp[others], p[nbr[others]])
        assert np.isnan(qp[c]).all() if k < 3 else np.array_equal(qp[c], p[nbr[c]])
    assert links.lost == 3  # counted as the state messages of a silent drone are


def test_links_need_a_network_and_an_acceleration_bound():
    """``neighbours = "links"`` without a [network] table, or without ``u_max`` and
    ``neighbour_accel``, is refused naming the key; the default ("sensed") needs neither."""
    sc = paper_scenario(1).with_settings(mode="sampled", duration=1.0)
    net = NetworkModel(seed=1, loss=Loss(good=0.1))
    links = BarrierFilter(neighbours="links")
    with pytest.raises(ScenarioError, match=r"safety\.neighbours.*\[network\]"):
        replace(sc, safety=Safety(2.2, links))
    with pytest.raises(ScenarioError, match=r"safety\.neighbour_accel"):
        replace(sc, network=net, safety=Safety(2.2, links))
    with pytest.raises(ScenarioError, match=r"safety\.neighbours"):
        BarrierFilter(neighbours="radio")
    bound = BarrierFilter(neighbours="links", neighbour_accel=50.0)
    ok = replace(sc, network=net, safety=Safety(2.2, bound))
    assert ok.safety.filter is not None and ok.safety.filter.neighbour_accel == 50.0
    assert replace(sc, network=net, safety=Safety(2.2, BarrierFilter())).safety.filter


def test_over_links_every_command_is_kept_within_what_the_others_assume():
    """Without an actuator limit the drones' commands are held to ``neighbour_accel``
    through their nominal input gain (the bound the others' reach assumes); with a limit
    the default bound (twice ``|Gamma_nom| u_max``) leaves it as it is."""
    from formflight.engines.safety import linked_limit

    n = 3
    E = np.zeros((n, 3, 3))
    G = np.broadcast_to(2.0 * np.eye(3), (n, 3, 3)).copy()
    free = BarrierParams.resolve(BarrierFilter(neighbour_accel=12.0), 0.3, E, G, None, True, 0.01)
    capped = linked_limit(free)
    assert np.allclose(capped.u_max, 6.0) and capped.norm_limit
    limited = BarrierParams.resolve(BarrierFilter(), 0.3, E, G, np.full(n, 4.0), True, 0.01)
    assert limited.neighbour_accel == pytest.approx(16.0)
    assert np.array_equal(linked_limit(limited).u_max, limited.u_max)
    prm = linked_limit(free)
    filt = SafetyFilter(prm)
    p = np.array([[0.0, 0, 0], [10.0, 0, 0], [20.0, 0, 0]])
    v = np.zeros((n, 3))
    u = np.array([[50.0, 0, 0], [1.0, 0, 0], [0, 0, 0]])
    _, nbr = filt.candidates(p)
    out = filt.apply(
        p, v, u, (E, G, np.zeros((n, 3))), received=(p[nbr], v[nbr], np.zeros(nbr.size))
    )
    assert np.allclose(out.u[0], [6.0, 0, 0]) and np.array_equal(out.u[1:], u[1:])
