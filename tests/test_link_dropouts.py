"""A dropout of one link (``[[network.dropouts]]`` with ``to``): that link silent over the
interval while the sender's other links work, in the engine (both backends as a pair), in
the state messages, in the file and its errors, in ``check`` and in sweeps."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.engines import simulate
from formflight.engines.continuous import gain_solver
from formflight.engines.sampled import SampledSwarm
from formflight.errors import ScenarioError
from formflight.network import Delay, Dropout, Loss, NetworkModel, Switching, switch_tick
from formflight.scenario.build import loads_scenario, parse_document
from formflight.scenario.model import paper_scenario
from formflight.scenario.read import parse_text
from tests.random_scenarios import random_scenario

VARS = ("p", "v", "e", "u", "p_hat", "alpha")
LINK_VARS = ("link_sent", "link_delivered", "link_lost", "link_late", "link_age_max")


def _paper(duration: float, **net) -> object:
    sc = paper_scenario(1).with_settings(duration=duration, mode="sampled", rate_hz=100.0)
    return replace(sc, network=NetworkModel(**net))


def _links(ds) -> dict[tuple[int, int], dict[str, float]]:
    keys = zip(ds.link_from.values.tolist(), ds.link_to.values.tolist())
    return {k: {v: ds[v].values[e] for v in LINK_VARS} for e, k in enumerate(keys)}


def test_a_dropped_link_is_silent_and_the_senders_other_links_work():
    """Paper, 3 s at 100 Hz, link 1 -> 3 silent over [1, 2) s: 100 of its 300 messages are
    not sent (not lost: a scenario's dropout, as a node's), its data ages to 1 s; 1 -> 2
    carries all 300 and drone 1 still broadcasts 100 times a second."""
    ds = simulate(_paper(3.0, dropouts=(Dropout(1, 1.0, 2.0, to=3),)))
    links = _links(ds)
    assert links[(1, 3)]["link_sent"] == 200 and links[(1, 2)]["link_sent"] == 300
    assert links[(1, 3)]["link_age_max"] == pytest.approx(1.0)
    assert links[(1, 2)]["link_age_max"] == 0.0
    assert ds.link_lost.values.sum() == 0 and ds.attrs["network_lost"] == 0
    assert ds.messages_per_s.values[0] == pytest.approx(100.0)
    plain = simulate(_paper(3.0))
    assert not np.array_equal(ds.p_hat.values[:, 2], plain.p_hat.values[:, 2])  # drone 3
    np.testing.assert_array_equal(ds.p_hat.values[:, :2], plain.p_hat.values[:, :2])


@pytest.mark.parametrize("node, to", [(3, 5), (0, 1)])
def test_a_dropout_of_a_senders_only_link_is_the_node_dropout(node, to):
    """Drone 3 sends only to 5 and the leader only to 1 in the paper's graph: silencing
    that one link is silencing the node, bit for bit (lossy, jittered links; no trigger),
    except that the drone still broadcasts (``messages_per_s``)."""
    net = dict(seed=4, loss=Loss(good=0.2), delay=Delay(0.01, 0.04, "uniform"))
    a = simulate(_paper(2.0, dropouts=(Dropout(node, 0.5, 1.25),), **net))
    b = simulate(_paper(2.0, dropouts=(Dropout(node, 0.5, 1.25, to=to),), **net))
    for v in (*VARS, *LINK_VARS):
        np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)
    if node:
        assert a.messages_per_s.values[node - 1] == pytest.approx(125 / 2.0)
        assert b.messages_per_s.values[node - 1] == pytest.approx(200 / 2.0)


def test_relabelling_the_drones_moves_a_dropped_link_with_them():
    sc = _paper(1.5, seed=3, loss=Loss(good=0.2), dropouts=(Dropout(2, 0.3, 0.9, to=4),))
    perm = np.array([3, 0, 4, 2, 1])
    a, b = simulate(sc), simulate(sc.relabelled(perm))
    for v in VARS:
        np.testing.assert_array_equal(a[v].values[:, perm], b[v].values, err_msg=v)
    ids = np.concatenate([[0], perm + 1])  # position k of b is drone ids[k] of a
    relabelled = {(int(ids[j]), int(ids[i])): r for (j, i), r in _links(b).items()}
    assert relabelled == _links(a) and _links(a)[(2, 4)]["link_sent"] == 90


CHAIN = ((0, 1, 1.0), (1, 2, 1.0), (2, 3, 1.0), (3, 4, 1.0), (4, 5, 1.0))


@settings(max_examples=5, deadline=None)
@given(
    seed=st.integers(0, 40),
    cuts=st.lists(
        st.tuples(st.integers(0, 99), st.floats(0.0, 0.8), st.floats(0.05, 0.5)),
        min_size=1,
        max_size=4,
    ),
    hold=st.sampled_from(["hold", "extrapolate"]),
)
def test_compiled_and_reference_agree_and_a_cut_link_carries_nothing(seed, cuts, hold):
    """The pair on random valid inputs: a random graph switching with a chain (random
    dwell), bursty loss, jitter, a lower send rate, a node dropout, and up to four dropouts
    of random links of either graph. Both backends tick for tick alike; at every tick a
    cut link carries nothing (from the first tick at or after its start to the first at
    or after its end) and the others carry what they would."""
    sc = random_scenario(seed, n=5, duration=1.0, mode="sampled", rate_hz=40.0)
    edges = tuple((j, i, w) for j, i, w in sc.graph.edges)
    union = sorted({(j, i) for j, i, _ in edges + CHAIN})
    picked = [(union[e % len(union)], t, w) for e, t, w in cuts]
    drops = tuple(Dropout(j, t, t + w, to=i) for (j, i), t, w in picked)
    net = NetworkModel(
        seed=seed,
        loss=Loss(0.1, 0.7, 3.0, 5.0),
        delay=Delay(0.01, 0.06, "exponential", max=0.1),
        rate_hz=20.0,
        hold=hold,
        dropouts=(Dropout(2, 0.4, 0.6), *drops),
        switching=Switching("random", (edges, CHAIN), dwell=0.3, seed=seed),
    )
    sc = replace(sc, network=net)
    fast, ref = SampledSwarm(sc), SampledSwarm(sc, gain_solver(sc, "reference"))
    nl = fast.network
    link = {(int(j), int(i)): e for e, (j, i) in enumerate(zip(nl.link_from, nl.link_to))}
    carried = 0
    for _ in range(40):
        k, before = fast.tick, nl.sent.copy()
        np.testing.assert_allclose(fast.step(), ref.step(), rtol=1e-6, atol=1e-8)
        now = nl.sent - before
        on = [d for d in drops if switch_tick(d.start, 40.0) <= k < switch_tick(d.end, 40.0)]
        silent = [link[(d.node, d.to)] for d in on]
        assert (now[silent] == 0).all()
        carried += int(np.delete(now, silent).sum())
        np.testing.assert_array_equal(nl.sent, ref.network.sent)
    assert carried > 0
    for name in ("p", "v", "alpha", "zeta", "z"):
        a, b = getattr(fast.state, name), getattr(ref.state, name)
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9, err_msg=name)
    np.testing.assert_array_equal(nl.held_stamp, ref.network.held_stamp)


# -- files, errors, check, sweeps ---------------------------------------------------------
def _text(extra: str) -> str:
    src = open("examples/paper.toml").read()
    return src.replace('riccati = "fast"', 'riccati = "fast"\nmode = "sampled"') + "\n" + extra


def _drop(node: int, to: int) -> str:
    return f"[[network.dropouts]]\nnode = {node}\nto = {to}\nstart = 1\nend = 2\n"


SWITCH = (
    "[network.switching]\nkind = 'schedule'\ngraphs = [[[0, 1], [1, 2], [2, 4]]]\ntimes = [5]\n"
)


@pytest.mark.parametrize(
    "extra, words",
    [
        (_drop(2, 9), "must be a drone 1..5, got 9"),
        (_drop(2, 0), ">= 1"),
        (_drop(2, 2), "is the sender itself (node = 2)"),
        (_drop(1, 4), "1 -> 4 is not a link of the graph (drone 1 sends to drone(s) 2, 3)"),
        (_drop(5, 1), "drone 5 sends to no drone): leave out 'to'"),
        (_drop(0, 2), "drone 2 does not hear the leader in the graph (the broadcast reaches"),
        (_drop(4, 5) + SWITCH, "not a link of the graph or any network.switching graph"),
    ],
)
def test_a_link_that_cannot_be_silenced_is_a_field_error(extra, words):
    with pytest.raises(ScenarioError) as exc:
        loads_scenario(_text(extra))
    assert exc.value.field == "network.dropouts[0].to"
    assert words in exc.value.message


def test_a_link_of_a_switching_graph_may_be_silenced_and_is_stored():
    sc = loads_scenario(_text(_drop(1, 2) + _drop(2, 4) + SWITCH))
    assert sc.network.dropouts[1] == Dropout(2, 1.0, 2.0, to=4)
    assert NetworkModel.from_dict(sc.network.to_dict()) == sc.network
    with pytest.raises(ScenarioError, match="1 -> 4 is not a link") as exc:  # the Python API
        replace(sc, network=replace(sc.network, dropouts=(Dropout(1, 0.0, 1.0, to=4),)))
    assert exc.value.field == "network.dropouts[0].to"


def test_node_dropouts_are_stored_as_before():
    assert Dropout(3, 1.0, 2.0).to_dict() == {"node": 3, "start": 1.0, "end": 2.0}
    assert NetworkModel.from_dict(NetworkModel(dropouts=(Dropout(3, 1.0, 2.0),)).to_dict()) == (
        NetworkModel(dropouts=(Dropout(3, 1.0, 2.0),))
    )


def test_check_counts_the_dropped_links():
    from formflight.scenario.checks import check

    spec = parse_document(
        parse_text(_text(_drop(1, 2) + _drop(3, 5).replace("to = 5\n", "")), "toml")
    )
    rep = check(spec, margins=False)
    (cond,) = [c for c in rep.conditions if c.name == "network"]
    assert "2 dropout(s) (1 of one link)" in cond.detail


def test_a_sweep_varies_the_silenced_link():
    from formflight.campaign.vary import parse_vary, with_values

    doc = parse_text(_text(_drop(1, 2)), "toml")
    vary = parse_vary("network.dropouts[0].to=2,3,4")
    got = []
    for k in range(3):
        try:
            got.append(parse_document(with_values(doc, [vary], (k,))).network.dropouts[0].to)
        except ScenarioError as exc:
            got.append(exc.field)
    assert got == [2, 3, "network.dropouts[0].to"]
