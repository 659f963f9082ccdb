"""The sampled engine's first gains: drones alike (the same nominal plant, ``kappa``,
degree and ``mu_zeta`` at ``alpha = 0``) solved once and the outcome copied to the others
(``engines.ticks.CompiledTicks.start``, ``gains.CompiledGains.share``) give every drone
the models, caches and flight of each drone solved on its own, bit for bit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.core.plant import Plant
from formflight.engines import ticks
from formflight.engines.sampled import SampledSwarm, simulate_sampled
from formflight.gains import CompiledGains
from formflight.scenario import loads_scenario
from formflight.scenario.model import Gains

SCENARIO = """\
name = "alike"
[simulation]
duration = 0.2
sample_interval = 0.05
mode = "sampled"
rate_hz = 100.0
[leader]
name = "paper"
[leader.polynomial]
y = [0.0, 1.0]
[[leader.sinusoids]]
axis = "z"
amplitude = 1.0
omega = 0.3
[graph]
generator = {{ kind = "knn", k = 3 }}
leader_to = [1, 2]
[formation]
shape = "grid"
spacing = 3.0
[drones]
count = {n}
E_nom = -2.0
Gamma_nom = 1.0
dE = {{ distribution = "uniform", low = -0.5, high = 0.5, seed = 7 }}
dGamma = {{ distribution = "uniform", low = -0.3, high = 0.6, seed = 11, structure = "diagonal" }}
p_init = {{ shape = "grid", spacing = 3.0, jitter = 1.0, seed = 1 }}
v_init = [0.0, 0.0, 0.0]
[gains]
mu_alpha = 1.0
mu_zeta = 50.0
kappa = 1.0
"""


def _own(self: ticks.CompiledTicks) -> tuple[np.ndarray, np.ndarray]:
    n = self.swarm.scenario.n_drones
    return np.arange(n), np.arange(n)


def _swarms(sc) -> tuple[SampledSwarm, SampledSwarm, list[int]]:  # type: ignore[no-untyped-def]
    """The swarm started with its drones alike shared, and with each on its own; how many
    drones were solved for the first (none when no drone was shared)."""
    solved: list[int] = []
    share = CompiledGains.share

    def spy(self, first, which):  # type: ignore[no-untyped-def]
        solved.append(first.size)
        share(self, first, which)

    with pytest.MonkeyPatch.context() as m:
        m.setattr(CompiledGains, "share", spy)
        shared = SampledSwarm(sc)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(ticks.CompiledTicks, "_alike", _own)
        own = SampledSwarm(sc)
    return shared, own, solved


@settings(max_examples=12, deadline=None)
@given(
    n=st.integers(4, 14),
    kinds=st.lists(st.integers(0, 3), min_size=14, max_size=14),
    isotropic=st.booleans(),
)
def test_drones_alike_start_as_each_on_its_own(n, kinds, isotropic) -> None:  # type: ignore[no-untyped-def]
    sc = loads_scenario(SCENARIO.format(n=n))
    k = np.array(kinds[:n])
    # four kinds of drone: two nominal plants (a full E_nom when not isotropic), two kappa
    e = np.where(k % 2 == 0, -2.0, -1.5)[:, None, None] * np.eye(3)
    if not isotropic:
        e = e + np.where(k == 1, 0.1, 0.0)[:, None, None] * np.ones((3, 3))
    plant = Plant(e, np.broadcast_to(np.eye(3), (n, 3, 3)), sc.plant.dE, sc.plant.dGamma)
    gains = Gains.of(n, 1.0, np.where(k == 3, 20.0, 50.0), np.where(k >= 2, 2.0, 1.0))
    sc = replace(sc, plant=plant, gains=gains)
    shared, own, solved = _swarms(sc)
    # the kinds of drone and the two degrees (drones 1 and 2 hear the leader)
    alike = len({(kind, i < 2) for i, kind in enumerate(kinds[:n])})
    assert solved == ([] if alike == n else [alike])
    for name in shared.model._fields:
        assert np.array_equal(getattr(shared.model, name), getattr(own.model, name), equal_nan=True)
    a, b = shared.gains, own.gains
    for care in ("_observer", "_controller"):
        for name in ("X", "Jinv", "fresh", "valid"):
            x, y = getattr(getattr(a, care), name), getattr(getattr(b, care), name)
            assert np.array_equal(x, y), (care, name)
    for x, y in zip(a._state.memo, b._state.memo):  # type: ignore[attr-defined]
        assert np.array_equal(x, y, equal_nan=True)


def test_a_shared_start_flies_as_each_drone_on_its_own(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    sc = loads_scenario(SCENARIO.format(n=12))
    flown = simulate_sampled(sc)
    monkeypatch.setattr(ticks.CompiledTicks, "_alike", _own)
    alone = simulate_sampled(sc)
    assert flown.attrs["gain_refreshes"] == alone.attrs["gain_refreshes"]
    for name in flown.data_vars:
        assert np.array_equal(flown[name].values, alone[name].values, equal_nan=True), name
