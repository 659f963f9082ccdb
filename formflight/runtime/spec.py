"""What the launcher and its node processes agree on: the run spec, node names, the links.

The launcher writes the :class:`RunSpec` (JSON) and the scenario (pickle) into the run's
private folder and passes the spec's path on each child's command line; the swarm key
travels in the environment variable :data:`KEY_ENV`, never on a command line or on disk.
"""

from __future__ import annotations

import dataclasses
import json
import pickle
from dataclasses import dataclass
from pathlib import Path

from ..scenario.model import Scenario

#: Environment variable that carries the swarm key (hex) to the child processes.
KEY_ENV = "FORMFLIGHT_SWARM_KEY"
#: Environment variable with the wall clock (``repr`` of ``time.time()``) at a child's spawn.
SPAWNED_ENV = "FORMFLIGHT_SPAWNED"


@dataclass
class RunSpec:
    """Everything a child process needs, except the key (that comes by environment)."""

    session: int
    swarm: str
    n_ticks: int
    rate_hz: float
    ports: dict[str, int]  # "leader", "plant", "drone-<i>"
    run_dir: str
    scenario_file: str
    stale_after: int  # ticks
    hold: int  # ticks
    launcher_pid: int
    key_env: str = KEY_ENV

    @property
    def dt(self) -> float:
        """The controller period (s)."""
        return 1.0 / self.rate_hz

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(dataclasses.asdict(self), indent=1))

    @classmethod
    def load(cls, path: Path) -> RunSpec:
        return cls(**json.loads(Path(path).read_text()))

    def scenario(self) -> Scenario:
        """The scenario the launcher saved with :func:`save_scenario`."""
        with open(self.scenario_file, "rb") as fh:
            sc = pickle.load(fh)
        assert isinstance(sc, Scenario)
        return sc


def save_scenario(path: Path, scenario: Scenario) -> None:
    """Write ``scenario`` where :meth:`RunSpec.scenario` reads it."""
    with open(path, "wb") as fh:
        pickle.dump(scenario, fh)


def node_name(role: str, index: int | None = None) -> str:
    """``leader``, ``plant`` or ``drone-<index>``: the name of a node's port, logs and rows."""
    return f"drone-{index}" if role == "drone" else role


def node_names(n: int) -> list[str]:
    """Every node of a swarm of ``n`` drones: the leader, the plant, the drones."""
    return ["leader", "plant", *[node_name("drone", i) for i in range(1, n + 1)]]


def connections(scenario: Scenario, role: str, index: int | None) -> tuple[list[str], list[str]]:
    """``(connect_to, accepted_from)``: node names this node dials, and those that dial it.

    A drone dials the nodes it hears (in-neighbours, the leader if it hears it) and the
    plant; the leader and the plant only listen.
    """
    g = scenario.graph
    drones = range(1, scenario.n_drones + 1)
    if role == "leader":
        return [], [node_name("drone", i) for i in drones if g.adjacency[i, 0] > 0]
    if role == "plant":
        return [], [node_name("drone", i) for i in drones]
    assert index is not None
    dial = [node_name("drone", j) for j in g.in_neighbours(index)]
    if g.adjacency[index, 0] > 0:
        dial.append("leader")
    dial.append("plant")
    heard_by = [node_name("drone", i) for i in drones if g.adjacency[i, index] > 0]
    return dial, heard_by
