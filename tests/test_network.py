"""Unreliable links ([network]): the loss and delay models' statistics, determinism,
independence from the drones' order, the loss-0 identity, both backends as a pair, errors.

Statistical bounds are z = 5 standard deviations of the estimator (fixed seeds: the tests
are deterministic; a correct model fails one with probability below 1e-6)."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formflight.engines import simulate
from formflight.engines.continuous import gain_solver
from formflight.engines.sampled import SampledSwarm
from formflight.errors import ScenarioError
from formflight.network import Delay, Dropout, LinkChannel, Loss, NetworkModel, Switching, Trigger
from formflight.network.links import stream_seed
from formflight.scenario.build import load_scenario, loads_scenario
from formflight.scenario.model import paper_scenario
from tests.random_scenarios import random_scenario

Z = 5.0
VARS = ("p", "v", "e", "u", "p_hat", "alpha", "p0")


def _paper_sampled(duration: float = 3.0, **net) -> object:
    sc = paper_scenario(1).with_settings(duration=duration, mode="sampled", rate_hz=100.0)
    return replace(sc, network=None if net.get("none") else NetworkModel(**net))


# -- the models' statistics ------------------------------------------------------------------
@pytest.mark.parametrize("p", [0.05, 0.2, 0.7])
def test_bernoulli_loss_rate_within_binomial_bound(p):
    n = 40_000
    d = LinkChannel(11, 1, 2, Loss(good=p), Delay(), 0.01).decide(0, n)
    k = int(d.lost.sum())
    assert abs(k - n * p) <= Z * np.sqrt(n * p * (1 - p))
    # and independent of the previous slot: P(lost | previous lost) is p too
    prev = d.lost[:-1]
    m = int(prev.sum())
    kk = int((d.lost[1:] & prev).sum())
    assert abs(kk - m * p) <= Z * np.sqrt(m * p * (1 - p))


def test_gilbert_elliott_state_and_loss_statistics():
    n, T = 200_000, 0.01
    loss = Loss(good=0.02, bad=0.6, to_bad=1.0, to_good=4.0)
    d = LinkChannel(5, 3, 4, loss, Delay(), T).decide(0, n)
    gb, bg = loss.transition(T)
    pb = gb / (gb + bg)
    lam = 1.0 - gb - bg  # the chain's second eigenvalue: correlation of the state
    var = pb * (1 - pb) * (1 + lam) / (1 - lam) / n  # variance of the bad-slot fraction
    assert abs(d.bad.mean() - pb) <= Z * np.sqrt(var)
    for state, q in ((True, loss.bad), (False, loss.good)):  # loss given the state: binomial
        m = int((d.bad == state).sum())
        k = int(d.lost[d.bad == state].sum())
        assert abs(k - m * q) <= Z * np.sqrt(m * q * (1 - q))
    # mean burst length in slots: 1 / bg (geometric)
    starts = np.flatnonzero(np.diff(d.bad.astype(int)) == 1)
    ends = np.flatnonzero(np.diff(d.bad.astype(int)) == -1)
    lengths = ends[ends > starts[0]][: starts.size - 1] - starts[: starts.size - 1]
    sd = np.sqrt(1 - bg) / bg / np.sqrt(lengths.size)
    assert abs(lengths.mean() - 1 / bg) <= Z * sd
    assert loss.mean(T) == pytest.approx((1 - pb) * 0.02 + pb * 0.6)


def test_delay_distributions_moments():
    n = 50_000
    uni = LinkChannel(1, 0, 1, Loss(), Delay(0.02, 0.03, "uniform"), 0.01).decide(0, n).delay
    assert uni.min() >= 0.02 and uni.max() <= 0.05
    assert abs(uni.mean() - 0.035) <= Z * 0.03 / np.sqrt(12 * n)
    below = int((uni < 0.02 + 0.03 * 0.25).sum())  # a quarter of the width: binomial 1/4
    assert abs(below - n / 4) <= Z * np.sqrt(n * 0.25 * 0.75)
    ex = LinkChannel(1, 0, 2, Loss(), Delay(0.01, 0.02, "exponential"), 0.01).decide(0, n)
    x = ex.delay[~ex.lost] - 0.01
    assert x.min() >= 0 and abs(x.mean() - 0.02) <= Z * 0.02 / np.sqrt(x.size)
    med = int((x < 0.02 * np.log(2)).sum())
    assert abs(med - x.size / 2) <= Z * np.sqrt(x.size / 4)
    cut = LinkChannel(1, 0, 2, Loss(), Delay(0.0, 0.02, "exponential", max=0.02), 0.01)
    lost = cut.decide(0, n).lost  # beyond max counts as lost: P = e^-1
    assert abs(lost.sum() - n * np.exp(-1)) <= Z * np.sqrt(n * np.exp(-1) * (1 - np.exp(-1)))


@pytest.mark.parametrize("loss", [Loss(good=0.3), Loss(0.1, 0.9, 2.0, 3.0)])
def test_decisions_depend_only_on_seed_link_and_index(loss):
    delay = Delay(0.01, 0.05, "uniform")
    whole = LinkChannel(9, 2, 5, loss, delay, 0.02).decide(0, 3000)
    ch = LinkChannel(9, 2, 5, loss, delay, 0.02)
    part = ch.decide(1234, 500)  # random access (replaying a Gilbert-Elliott chain)
    np.testing.assert_array_equal(part.lost, whole.lost[1234:1734])
    np.testing.assert_array_equal(part.delay, whole.delay[1234:1734])
    nxt = ch.decide(1734, 100)  # and onwards without replay
    np.testing.assert_array_equal(nxt.lost, whole.lost[1734:1834])
    back = ch.decide(10, 5)  # and back
    np.testing.assert_array_equal(back.lost, whole.lost[10:15])
    other = LinkChannel(9, 5, 2, loss, delay, 0.02).decide(0, 3000)  # the reverse link
    assert not np.array_equal(other.lost, whole.lost)
    assert stream_seed(9, 2, 5).entropy == stream_seed(9, 2, 5).entropy


# -- the engine ------------------------------------------------------------------------------
@pytest.mark.parametrize("riccati", ["fast", "reference"])
def test_loss_zero_delay_zero_is_bit_for_bit_a_run_without_the_table(riccati):
    base = _paper_sampled(2.0, none=True).with_settings(riccati=riccati)
    ideal = replace(base, network=NetworkModel(seed=123))
    a, b = simulate(base), simulate(ideal)
    for v in VARS:
        np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)
    assert (b.link_lost.values == 0).all() and (b.link_age_max.values == 0).all()


def test_two_runs_are_identical_and_the_seed_matters():
    net = dict(seed=7, loss=Loss(good=0.2), delay=Delay(0.05))
    a, b = simulate(_paper_sampled(**net)), simulate(_paper_sampled(**net))
    for v in (*VARS, "link_lost", "link_age_mean"):
        np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)
    c = simulate(_paper_sampled(**{**net, "seed": 8}))
    assert not np.array_equal(a.p.values, c.p.values)


def test_relabelling_drones_permutes_the_results_exactly():
    sc = replace(
        _paper_sampled(),
        network=NetworkModel(
            seed=3,
            loss=Loss(good=0.2),
            delay=Delay(0.02, 0.04, "uniform"),
            links=((2, 3, Loss(good=0.5), Delay(0.1)),),
            dropouts=(Dropout(4, 1.0, 1.5),),
            hold="extrapolate",
        ),
    )
    perm = np.array([3, 0, 4, 2, 1])
    a, b = simulate(sc), simulate(sc.relabelled(perm))
    for v in ("p", "v", "e", "u", "p_hat", "alpha"):
        np.testing.assert_array_equal(a[v].values[:, perm], b[v].values, err_msg=v)
    ids = np.concatenate([[0], perm + 1])  # position k+1 of b is drone perm[k]+1 of a

    def links(ds, relabel):
        f, t = ds.link_from.values, ds.link_to.values
        if relabel:
            f, t = ids[f], ids[t]
        key = np.lexsort((f, t))
        return {v: ds[v].values[key] for v in ("link_sent", "link_lost", "link_age_mean")}

    la, lb = links(a, False), links(b, True)
    for v in la:
        np.testing.assert_array_equal(la[v], lb[v], err_msg=v)


def test_engine_loss_rate_and_age_match_the_model():
    p, d, rate = 0.2, 0.05, 100.0
    ds = simulate(_paper_sampled(10.0, seed=1, loss=Loss(good=p), delay=Delay(d)))
    sent, lost = ds.link_sent.values.sum(), ds.link_lost.values.sum()
    assert abs(lost - sent * p) <= Z * np.sqrt(sent * p * (1 - p))
    # age in ticks: the delay plus a geometric run of losses, mean p / (1 - p)
    assert ds.link_age_mean.values.mean() == pytest.approx(d + p / (1 - p) / rate, rel=0.02)
    assert (ds.link_late.values == 0).all()  # constant delay: never out of order
    assert ds.attrs["network_messages_per_s_per_drone"] == pytest.approx(rate)
    assert ds.attrs["network_bytes_per_s_per_drone"] == pytest.approx(rate * 124)  # wire size


def test_jitter_reorders_and_the_newest_wins():
    ds = simulate(_paper_sampled(3.0, seed=2, delay=Delay(0.0, 0.1, "uniform")))
    late, dl = ds.link_late.values, ds.link_delivered.values
    assert late.sum() > 0
    np.testing.assert_array_equal(
        ds.link_sent.values, dl + ds.link_lost.values + ds.link_in_flight.values
    )
    assert (ds.link_age_max.values <= 0.1 + 1e-12).all()


def test_send_rate_trigger_and_dropouts_cut_the_messages():
    ds = simulate(_paper_sampled(3.0, rate_hz=25.0))
    assert ds.attrs["network_messages_per_s_per_drone"] == pytest.approx(25.0, rel=0.02)
    assert ds.link_age_max.values.max() == pytest.approx(0.03)
    trig = simulate(_paper_sampled(3.0, trigger=Trigger(1e-2, 1e-2, 0.5)))
    assert trig.attrs["network_messages_per_s_per_drone"] < 100.0
    drop = simulate(_paper_sampled(3.0, dropouts=(Dropout(0, 1.0, 2.0),)))
    lead = drop.link_from.values == 0
    assert drop.link_sent.values[lead][0] == 200  # 3 s at 100 Hz less 1 s silent
    assert drop.link_age_max.values[lead][0] == pytest.approx(1.0)


def test_switching_changes_the_graph():
    g2 = ((0, 1, 1.0), (1, 2, 1.0), (2, 3, 1.0), (3, 4, 1.0), (4, 5, 1.0))
    sw = Switching("schedule", (g2,), times=(1.0,), order=(0,))
    ds = simulate(_paper_sampled(2.0, switching=sw))
    f, t, s = ds.link_from.values, ds.link_to.values, ds.link_sent.values
    sent = {(int(a), int(b)): int(c) for a, b, c in zip(f, t, s)}
    assert sent[(1, 3)] == 100 and sent[(4, 5)] == 100 and sent[(1, 2)] == 200


def test_compiled_and_reference_backends_agree_under_every_feature():
    """The pair on random valid inputs: random scenarios with bursts, jitter, rate, trigger,
    dropouts, switching and the extrapolating hold, tick for tick."""
    for seed in (0, 2, 5):
        sc = random_scenario(seed, n=5, duration=1.0, mode="sampled", rate_hz=40.0)
        edges = tuple((j, i, w) for j, i, w in sc.graph.edges)
        net = NetworkModel(
            seed=seed,
            loss=Loss(0.1, 0.7, 3.0, 5.0),
            delay=Delay(0.01, 0.06, "exponential", max=0.1),
            rate_hz=20.0,
            hold="extrapolate" if seed != 2 else "hold",
            dropouts=(Dropout(2, 0.2, 0.5), Dropout(0, 0.6, 0.7)),
            trigger=Trigger(1e-3, 1e-2, 0.2),
            switching=Switching("random", (edges, edges[: len(edges)]), dwell=0.3, seed=seed),
        )
        sc = replace(sc, network=net)
        fast, ref = SampledSwarm(sc), SampledSwarm(sc, gain_solver(sc, "reference"))
        for _ in range(40):
            np.testing.assert_allclose(fast.step(), ref.step(), rtol=1e-6, atol=1e-8)
        for name in ("p", "v", "alpha", "zeta", "z"):
            a, b = getattr(fast.state, name), getattr(ref.state, name)
            np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9, err_msg=name)
        np.testing.assert_array_equal(fast.network.sent, ref.network.sent)
        np.testing.assert_array_equal(fast.network.held_stamp, ref.network.held_stamp)


# -- files and errors --------------------------------------------------------------------------
def test_example_file_loads_and_continuous_mode_is_refused():
    sc = load_scenario("examples/lossy-paper.toml")
    assert sc.network.loss.good == 0.2 and sc.network.delay.base == 0.05
    with pytest.raises(ScenarioError, match=r'network: .*simulation.mode = "sampled"'):
        sc.with_settings(mode="continuous")


def _text(extra: str, mode: str = "sampled") -> str:
    src = open("examples/paper.toml").read()
    src = src.replace('riccati = "fast"', f'riccati = "fast"\nmode = "{mode}"')
    return src + "\n" + extra


@pytest.mark.parametrize(
    "extra, field",
    [
        ("[network]\nloss = 1.5\n", "network.loss"),
        ("[network]\nloss = { model = 'gilbert-elliott', to_bad = 1.0 }\n", "network.loss.to_good"),
        ("[network]\ndelay = -1\n", "network.delay"),
        ("[network]\ndelay = { base = 0.1, jitter = 0.1, max = 1 }\n", "network.delay.max"),
        ("[network]\nrate_hz = 30\n", "network.rate_hz"),
        ("[network]\nrate_hz = 200\n", "network.rate_hz"),
        ("[network]\nhold = 'guess'\n", "network.hold"),
        ("[network]\nlosses = 0.1\n", "network.losses"),
        ("[[network.dropouts]]\nnode = 9\nstart = 0\nend = 1\n", "network.dropouts[0].node"),
        ("[[network.dropouts]]\nnode = 1\nstart = 2\nend = 1\n", "network.dropouts[0].end"),
        ("[[network.links]]\nfrom = 1\nto = 1\n", "network.links[0]"),
        (
            "[network.switching]\nkind = 'schedule'\ngraphs = [[[0, 1]]]\ntimes = [0, 1]\n"
            "order = [0, 1]\n",
            "network.switching.order[1]",
        ),
        ("[network.switching]\nkind = 'random'\ngraphs = [[[0, 1]]]\n", "network.switching.dwell"),
        (  # two times on one controller tick: the first graph would never fly
            "[network.switching]\nkind = 'schedule'\ngraphs = [[[0, 1]], [[0, 2]]]\n"
            "times = [1.001, 1.004]\n",
            "network.switching.times",
        ),
        (
            "[network.switching]\nkind = 'random'\ngraphs = [[[0, 7]]]\ndwell = 1\n",
            "network.switching.graphs[0][0]",
        ),
    ],
)
def test_bad_network_tables_name_the_field(extra, field):
    with pytest.raises(ScenarioError) as exc:
        loads_scenario(_text(extra))
    assert exc.value.field == field


@given(
    rate=st.sampled_from([10.0, 20.0, 50.0, 100.0, 250.0]),
    k=st.integers(0, 10_000),
    frac=st.floats(0.0, 1.0, exclude_max=True),
)
def test_a_switch_holds_from_the_first_tick_at_or_after_its_time(rate, k, frac):
    """``from times[k] on``: a time on a tick is that tick (whatever its float rounding),
    a time between two ticks the later, never the nearest (up to half a period early)."""
    from formflight.network import switch_tick

    dt = 1.0 / rate
    t = (k + frac) * dt
    tick = switch_tick(t, rate)
    assert tick * dt >= t - 1e-9 * dt and (tick - 1) * dt < t
    assert switch_tick(k * dt, rate) == k
    assert switch_tick(k / rate, rate) == k


def test_continuous_file_with_network_is_refused():
    with pytest.raises(ScenarioError, match="sampled"):
        loads_scenario(_text("[network]\nloss = 0.1\n", mode="continuous"))


def test_check_reports_switching_windows():
    from formflight.scenario.build import parse_document
    from formflight.scenario.checks import check
    from formflight.scenario.read import parse_text

    bad = "[network.switching]\nkind = 'schedule'\ngraphs = [[[0, 1], [1, 2]]]\ntimes = [10]\n"
    spec = parse_document(parse_text(_text(bad), "toml"))
    rep = check(spec, margins=False)
    cond = next(c for c in rep.conditions if c.name.startswith("switching"))
    assert cond.ok is False and 3 in cond.drones and rep.status == 1
    ok = bad.replace("[[0, 1], [1, 2]]", "[[0, 1], [1, 2], [1, 3], [2, 4], [3, 5]]")
    rep = check(parse_document(parse_text(_text(ok), "toml")), margins=False)
    assert next(c for c in rep.conditions if c.name.startswith("switching")).ok is True


def test_message_bytes_are_the_swarms_wire_size():
    from formflight.network.links import message_bytes
    from formflight.runtime.messages import wire_size

    for phi in (1, 4, 7, 45):
        assert message_bytes(phi) == wire_size(phi + 3)
    assert message_bytes(4) == 124  # the paper's message (docs/swarm.md)
