"""Per-drone agents: in lockstep they are the sampled-data engine; inboxes hold and flag."""

from dataclasses import replace

import numpy as np
import pytest

from formflight.engines.sampled import SampledSwarm
from formflight.runtime import Incarnation, Timing, run_lockstep
from formflight.runtime.agent import DroneAgent, Inbox, InboxView, LeaderAgent, SwarmPlant
from formflight.runtime.messages import Codec, Gate, drone_message
from formflight.scenario.model import paper_scenario

TOL = 1e-9


def engine_run(sc, n_ticks):
    eng = SampledSwarm(sc)
    out = {"p": [eng.state.p.copy()], "v": [eng.state.v.copy()], "alpha": [], "phat": [], "u": []}
    for _ in range(n_ticks):
        out["alpha"].append(eng.state.alpha.copy())
        out["phat"].append(eng.state.zeta[:, 0, :].copy())
        out["u"].append(eng.step())
        out["p"].append(eng.state.p.copy())
        out["v"].append(eng.state.v.copy())
    out["alpha"].append(eng.state.alpha.copy())
    out["phat"].append(eng.state.zeta[:, 0, :].copy())
    return {k: np.array(v) for k, v in out.items()}, eng


@pytest.mark.parametrize("gain_tolerance", [0.0, 1e-6])
def test_lockstep_agents_match_the_engine(gain_tolerance):
    """Five drone nodes, the leader and the plant, ticked in order over the in-process bus
    with real encoded, signed messages: the engine's trajectory to 1e-9 (2 s at 100 Hz)."""
    sc = paper_scenario(1).with_settings(
        mode="sampled", rate_hz=100.0, duration=2.0, gain_tolerance=gain_tolerance
    )
    n_ticks = 200
    res = run_lockstep(sc, n_ticks)
    ref, eng = engine_run(sc, n_ticks)
    np.testing.assert_allclose(res.p, ref["p"], rtol=0, atol=TOL)
    np.testing.assert_allclose(res.x[..., 3:], ref["v"], rtol=0, atol=TOL)
    np.testing.assert_allclose(res.u[:-1], ref["u"], rtol=0, atol=TOL)
    np.testing.assert_allclose(res.alpha, ref["alpha"], rtol=0, atol=TOL)
    np.testing.assert_allclose(res.phat, ref["phat"], rtol=0, atol=TOL)
    eng.step()  # the drones also ran tick n_ticks (the plant did not integrate past it)
    for i, node in res.drones.items():
        np.testing.assert_allclose(node.agent.zeta, eng.state.zeta[i - 1], rtol=0, atol=TOL)
        np.testing.assert_allclose(node.agent.z, eng.state.z[i - 1], rtol=0, atol=TOL)
    assert sum(n.agent.refreshes for n in res.drones.values()) == eng.refreshes
    assert np.abs(res.p[-1] - res.p[0]).max() > 1.0  # the swarm really moved


def test_agent_api_without_transport():
    """``DroneAgent.step(t, dt, own_state, inbox)`` driven by hand: the engine again."""
    sc = paper_scenario(2).with_settings(
        mode="sampled", rate_hz=50.0, duration=1.0, sample_interval=0.02
    )
    dt = 1 / 50
    agents = [DroneAgent(sc, i) for i in range(1, 6)]
    leader, plant = LeaderAgent(sc), SwarmPlant(sc, dt)
    eng = SampledSwarm(sc)
    last: dict[int, object] = {}
    for k in range(50):
        lm = leader.message(k, dt)
        U, sent = np.zeros((5, 3)), {}
        for ag in agents:
            nb = tuple(last.get(j) for j in ag.neighbours)
            view = InboxView(k, nb, (False,) * len(nb), lm if ag.hears_leader else None)
            i = ag.index - 1
            U[i], sent[ag.index] = ag.step(k * dt, dt, (plant.p[i], plant.v[i]), view)
            assert sent[ag.index].seq == k + 1  # the message is for t_{k+1}
        last = sent
        plant.step(U)
        np.testing.assert_allclose(U, eng.step(), rtol=0, atol=TOL)
    np.testing.assert_allclose(plant.p, eng.state.p, rtol=0, atol=TOL)


def test_agent_never_sees_the_true_plant():
    """Only nominal parameters reach a drone's controller: the true E, Gamma do not matter."""
    sc = paper_scenario(1).with_settings(mode="sampled")
    other = replace(sc, plant=sc.plant.scaled(0.0))  # no uncertainty at all
    a, b = DroneAgent(sc, 3), DroneAgent(other, 3)
    view = InboxView(0, (None, None), (False, False))
    for k in range(3):
        ua, ma = a.step(k * 0.01, 0.01, (np.ones(3), np.zeros(3)), view)
        ub, mb = b.step(k * 0.01, 0.01, (np.ones(3), np.zeros(3)), view)
        np.testing.assert_array_equal(ua, ub)
        np.testing.assert_array_equal(ma.values, mb.values)
    assert a.neighbours == (1, 2) and not a.hears_leader


def test_silent_neighbour_is_held_and_flagged_stale():
    sc = paper_scenario(1).with_settings(mode="sampled")
    codec = Codec(b"k" * 32, 7, 5, 4)
    agent = DroneAgent(sc, 3, stale_after=5)
    inbox = Inbox(Gate(codec, agent.sources()))
    for s in range(1, 4):
        for j in (1, 2):
            inbox.deliver("k", codec.encode(drone_message(j, s, np.full(4, s), np.full(3, j))))
    # neighbour 2 goes silent after seq 3; neighbour 1 keeps talking
    for s in range(4, 12):
        inbox.deliver("k", codec.encode(drone_message(1, s, np.full(4, s), np.ones(3))))
    view = agent.read(inbox, 8)
    assert view.used == (8, 3) and view.stale == (False, False)  # 8 - 3 = 5: not yet
    view = agent.read(inbox, 9)
    assert view.used == (9, 3) and view.stale == (False, True)
    m2 = view.neighbours[1]
    assert m2 is not None
    np.testing.assert_array_equal(m2.alpha, np.full(4, 3.0))  # held at its last value
    # a message for a later tick is not used before its time
    assert agent.read(inbox, 5).used == (5, 3)
    # never heard at all: own value (zero innovation), stale once the timeout has passed
    fresh = Inbox(Gate(codec, agent.sources()))
    assert agent.read(fresh, 5).used == (-1, -1)
    assert agent.read(fresh, 5).stale == (False, False)
    assert agent.read(fresh, 6).stale == (True, True)
    assert agent.read(fresh, 12, floor=10).stale == (False, False)


def test_replay_with_recorded_timing_is_exact():
    """A run whose nodes used late inputs, and whose drone 2 was down for a while and came
    back with a fresh controller: replaying it from its records is deterministic, and it
    differs from the on-time run exactly where the records say it should."""
    sc = paper_scenario(3).with_settings(
        mode="sampled", rate_hz=50.0, duration=1.0, sample_interval=0.02
    )
    n_ticks = 50
    ideal = run_lockstep(sc, n_ticks)
    rng = np.random.default_rng(5)
    down = (20, 30)  # drone 2 runs no tick in [20, 30)
    drones = {}
    for i, node in ideal.drones.items():
        recs = node.ticks.array().copy()
        late = rng.random(recs["nb_seq"].shape) < 0.3  # 30 % of the inputs one tick old
        recs["nb_seq"] = np.where(late, recs["nb_seq"] - 1, recs["nb_seq"])
        recs["state_seq"] -= (rng.random(recs.size) < 0.1) & (recs["tick"] > 0)
        for col, j in enumerate(node.agent.neighbours):
            if j == 2:  # the last message from drone 2 before it went down is seq 20
                seq = recs["nb_seq"][:, col]
                recs["nb_seq"][:, col] = np.where(recs["tick"] > down[0], np.minimum(seq, 20), seq)
        if i == 5:  # drone 5 lost the CPU and skipped ticks 10..12
            recs = recs[(recs["tick"] < 10) | (recs["tick"] > 12)]
        if i == 2:
            t = recs["tick"]
            drones[i] = [
                Incarnation(0, recs[t < down[0]]),
                Incarnation(down[1], recs[t >= down[1]]),
            ]
        else:
            drones[i] = [Incarnation(0, recs)]
    applied = np.tile(np.arange(n_ticks + 1)[:, None], (1, 5))
    applied[down[0] : down[1], 1] = down[0] - 1  # the plant holds drone 2's last control
    applied[10:13, 4] = 9
    timing = Timing(drones, applied)
    a = run_lockstep(sc, n_ticks, timing=timing)
    b = run_lockstep(sc, n_ticks, timing=timing)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.alpha, b.alpha)
    assert np.abs(a.p - ideal.p).max() > 1e-6
    assert np.isnan(a.alpha[25, 1]).all() and np.isfinite(a.alpha[35, 1]).all()
    np.testing.assert_array_equal(a.alpha[down[1], 1], 0.0)  # the restarted controller
    assert a.drones[2].agent.refreshes < ideal.drones[2].agent.refreshes
    np.testing.assert_array_equal(a.drones[5].ticks.array()["elapsed"][9:12], [1, 4, 1])
    assert np.isnan(a.alpha[10:13, 4]).all()


def test_skipped_tick_integrates_over_the_elapsed_time():
    """With its inputs held, one tick of 3 dt (after two skipped ticks) is three ticks of dt:
    the controller state is advanced exactly over the elapsed interval."""
    sc = paper_scenario(1).with_settings(mode="sampled", gain_tolerance=10.0)  # no refresh
    dt = 0.01
    nb = (
        drone_message(1, 0, np.array([0.1, 0.2, 0.0, 0.0]), np.array([1.0, 2.0, 3.0])),
        drone_message(2, 0, np.array([0.0, 0.1, 0.0, 0.0]), np.array([-1.0, 0.5, 2.0])),
    )
    state = (np.array([0.5, -1.0, 9.0]), np.array([0.1, 0.0, 0.0]))
    a, b = DroneAgent(sc, 3), DroneAgent(sc, 3)
    for k in range(3):
        a.step(k * dt, dt, state, InboxView(k, nb, (False, False)))
    _, msg = b.step(0.0, 3 * dt, state, InboxView(0, nb, (False, False)))
    np.testing.assert_allclose(b.alpha, a.alpha, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(b.zeta, a.zeta, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(b.z, a.z, rtol=1e-12, atol=1e-13)
    assert msg.seq == 1  # the next message is numbered by the tick, whatever the interval
    assert b.refreshes == 0 and b.model is not None


def test_first_tick_after_prepare_compiles_nothing():
    """A drone process must not spend its first controller period loading or compiling a
    kernel: after ``prepare`` a tick on read-only inputs (what a transport delivers) uses
    the kernels already loaded (a 35 ms first tick once made every drone skip two ticks)."""
    from formflight.kernels import drone_model, drone_tick, gains_batch

    sc = paper_scenario(1).with_settings(mode="sampled")
    dt = 1 / sc.simulation.rate_hz
    agent = DroneAgent(sc, 3)
    agent.prepare(dt)
    before = [len(k.signatures) for k in (drone_tick, drone_model, gains_batch)]
    lead = LeaderAgent(sc).message(0, dt)
    p, v = np.array([0.0, 1.0, 2.0]), np.zeros(3)
    for x in (p, v):
        x.setflags(write=False)
    view = InboxView(0, (None, None), (False, False), lead if agent.hears_leader else None)
    agent.step(0.0, dt, (p, v), view)
    agent.step(dt, 2 * dt, (p, v), view)  # a skipped tick re-discretises the model
    assert [len(k.signatures) for k in (drone_tick, drone_model, gains_batch)] == before
