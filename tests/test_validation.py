"""Every validation error of the scenario objects names its field."""

from dataclasses import replace

import numpy as np
import pytest

from formflight.core.plant import Plant
from formflight.errors import ScenarioError
from formflight.scenario.model import Gains, Scenario, SimulationSettings, paper_scenario


def test_paper_scenario_is_immutable():
    sc = paper_scenario(1)
    with pytest.raises(ValueError):
        sc.formation[0, 0] = 1.0
    with pytest.raises(AttributeError):
        sc.name = "x"  # type: ignore[misc]


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"formation": np.zeros((4, 3))}, "formation.offsets"),
        ({"formation": np.full((5, 3), np.nan)}, "formation.offsets"),
        ({"p_init": np.zeros((5, 2))}, "drones.p_init"),
        ({"v_init": np.full((5, 3), np.inf)}, "drones.v_init"),
    ],
)
def test_scenario_field_errors(change, field):
    with pytest.raises(ScenarioError) as info:
        replace(paper_scenario(1), **change)
    assert info.value.field == field


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"mu_alpha": 0.0, "mu_zeta": 1, "kappa": 1}, "gains.mu_alpha"),
        ({"mu_alpha": 1, "mu_zeta": -1, "kappa": 1}, "gains.mu_zeta"),
        ({"mu_alpha": 1, "mu_zeta": 1, "kappa": [1, 1]}, "gains.kappa"),
        ({"mu_alpha": 1, "mu_zeta": 1, "kappa": np.nan}, "gains.kappa"),
    ],
)
def test_gain_errors(kwargs, field):
    with pytest.raises(ScenarioError) as info:
        Gains.of(5, **kwargs)
    assert info.value.field == field


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"duration": 0.0}, "simulation.duration"),
        ({"duration": -5.0}, "simulation.duration"),
        ({"duration": np.inf}, "simulation.duration"),
        ({"sample_interval": 0.0}, "simulation.sample_interval"),
        ({"duration": 1.0, "sample_interval": 2.0}, "simulation.sample_interval"),
        ({"rtol": -1e-8}, "simulation.rtol"),
        ({"atol": 0.0}, "simulation.atol"),
        ({"method": "Euler"}, "simulation.method"),
        ({"riccati": "magic"}, "simulation.riccati"),
    ],
)
def test_settings_errors(kwargs, field):
    with pytest.raises(ScenarioError) as info:
        SimulationSettings(**kwargs)
    assert info.value.field == field


def test_rank_deficient_gamma():
    G = np.broadcast_to(np.eye(3), (5, 3, 3)).copy()
    G[2] = np.diag([1.0, 1.0, 0.0])
    with pytest.raises(ScenarioError, match="drone 3") as info:
        Plant(-2 * np.eye(3), G, 0.0, 0.0)
    assert info.value.field == "drones.Gamma_nom[2]"


def test_plant_shape_error():
    with pytest.raises(ScenarioError) as info:
        Plant(np.zeros((5, 2, 2)), np.eye(3), 0.0, 0.0)
    assert info.value.field == "drones.E_nom"


def test_plant_and_graph_disagree():
    sc = paper_scenario(1)
    with pytest.raises(ScenarioError) as info:
        Scenario(
            leader=sc.leader,
            graph=sc.graph,
            formation=sc.formation,
            plant=Plant(-2 * np.eye(3), np.eye(3), np.zeros((4, 3, 3)), 0.0),
            p_init=sc.p_init,
            v_init=sc.v_init,
            gains=sc.gains,
        )
    assert info.value.field == "drones"


def test_sample_times_cover_duration():
    t = SimulationSettings(duration=1.02, sample_interval=0.05).times
    assert t[0] == 0 and t[-1] == pytest.approx(1.02)
    t = SimulationSettings(duration=100.0, sample_interval=0.05).times
    assert t.size == 2001 and t[-1] == pytest.approx(100.0)


def test_errors_survive_pickling() -> None:
    """Errors cross process pools (benchmarks, campaigns) with their fields intact."""
    import pickle

    from formflight.errors import OutputError, RiccatiError, ScenarioError, SimulationError

    for err in (
        ScenarioError("drones.u_max", "must be > 0", "a.toml"),
        RiccatiError("no solution", (2,)),
        SimulationError("state blew up", 1.5, 3),
        OutputError("/results", "read-only file system", "needs 1 MB"),
    ):
        back = pickle.loads(pickle.dumps(err))
        assert type(back) is type(err) and str(back) == str(err)
        assert back.__dict__ == err.__dict__
