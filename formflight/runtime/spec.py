"""What the launcher and its node processes agree on: the run spec, node names, the links.

The launcher writes the :class:`RunSpec` (JSON) and the scenario (pickle) into the run's
private folder and passes the spec's path on each child's command line. The swarm key
travels through a pipe the child inherits (``--key-fd N``: the child reads it once and
closes it), never on a command line, on disk or in a child's environment (a child's
``/proc/<pid>/environ`` is its initial environment: removing a variable later does not
scrub it). Each child gets only the environment of :func:`child_env`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..blas import NUMERICS_ENV_PREFIXES
from ..scenario.model import Scenario
from .netlayer import hears_leader, in_neighbours, union_adjacency
from .transport import control_key, drone_key, leader_key, sensed_key, state_key

#: Environment variable the launcher may read the swarm key (hex) from (never a child's).
KEY_ENV = "FORMFLIGHT_SWARM_KEY"
#: Environment variable with the wall clock (``repr`` of ``time.time()``) at a child's spawn.
SPAWNED_ENV = "FORMFLIGHT_SPAWNED"
#: Set in a node process forked by the fork server: the server's pid (its parent, which
#: the node watches as it watches the launcher; :mod:`.forkserver`).
FORK_SERVER_ENV = "FORMFLIGHT_FORK_SERVER_PID"


@dataclass
class RunSpec:
    """Everything a child process needs, except the key (that comes through a pipe)."""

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
    #: router endpoints: the nodes are Zenoh clients of these (``ports`` unused); empty: peers
    routers: list[str] = field(default_factory=list)
    #: s a node waits for its links before it reports ready anyway
    link_timeout: float = 20.0
    #: the launcher's :func:`formflight.blas.numerics`: a node whose own differs refuses
    #: to fly (empty: not checked)
    numerics: list[str] = field(default_factory=list)
    #: how the nodes' messages travel: ``"zenoh"`` (peers, or clients of ``routers``) or
    #: ``"udp"`` (datagrams on loopback, one machine: :mod:`.datagram`)
    transport: str = "zenoh"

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


#: Variables of the launcher's environment a node process inherits (all others are dropped).
CHILD_ENV_NAMES = frozenset(
    {
        "PATH",
        "LD_LIBRARY_PATH",  # Pythons built against libraries outside the system paths
        "PYTHONHOME",
        "HOME",
        "LANG",
        "LANGUAGE",
        "TZ",
        "TMPDIR",
        "PYTHONHASHSEED",
        "PYTHONDONTWRITEBYTECODE",
        "PYTHONNOUSERSITE",
        "PYTHONWARNINGS",
        "PYTHONFAULTHANDLER",
        "MPLBACKEND",
        "VIRTUAL_ENV",
        "RUST_LOG",
        "ZENOH_RUNTIME",  # the Zenoh runtimes' worker threads (the launcher sets a default)
        "COVERAGE_PROCESS_START",
    }
)
#: Prefixes of inherited variables: the locale, and everything that selects numerics (the
#: BLAS and LAPACK libraries' kernels, cache sizes and threads: OpenBLAS, GotoBLAS, BLIS,
#: MKL, OpenMP; NumPy's CPU dispatch; numba's cache and code generation), so that every
#: process of a run computes the same numbers the same way (:func:`formflight.blas.numerics`
#: is checked by each node against the launcher's).
CHILD_ENV_PREFIXES = ("LC_", *NUMERICS_ENV_PREFIXES)
#: Variables the launcher sets itself in every node process.
CHILD_ENV_SET = frozenset({"PYTHONPATH", "PYTHONUNBUFFERED", SPAWNED_ENV})


def child_env(environ: Mapping[str, str], key: bytes, pythonpath: str) -> dict[str, str]:
    """The environment of a node process: the allowed variables of ``environ``, none whose
    value contains the key (whatever its name), ``PYTHONPATH`` with ``pythonpath`` first."""
    secret = key.hex()
    env = {
        k: v
        for k, v in environ.items()
        if (k in CHILD_ENV_NAMES or k.startswith(CHILD_ENV_PREFIXES)) and secret not in v.lower()
    }
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONPATH"] = os.pathsep.join([pythonpath, *filter(None, [environ.get("PYTHONPATH")])])
    return env


def save_scenario(path: Path, scenario: Scenario) -> None:
    """Write ``scenario`` where :meth:`RunSpec.scenario` reads it."""
    with open(path, "wb") as fh:
        pickle.dump(scenario, fh)


def node_name(role: str, index: int | None = None) -> str:
    """``leader``, ``plant`` or ``drone-<index>``: the name of a node's port, logs and rows."""
    return f"drone-{index}" if role == "drone" else role


def node_role(name: str) -> tuple[str, int | None]:
    """``(role, index)`` of a node's :func:`node_name` (``drone-3``: ``("drone", 3)``)."""
    role, _, idx = name.partition("-")
    return role, int(idx) if idx else None


def node_names(n: int) -> list[str]:
    """Every node of a swarm of ``n`` drones: the leader, the plant, the drones."""
    return ["leader", "plant", *[node_name("drone", i) for i in range(1, n + 1)]]


def connections(scenario: Scenario, role: str, index: int | None) -> tuple[list[str], list[str]]:
    """``(connect_to, accepted_from)``: node names this node dials, and those that dial it.

    A drone dials the nodes it hears (in-neighbours, the leader if it hears it, in any graph
    of the run) and the plant; the leader and the plant only listen.
    """
    A = union_adjacency(scenario)
    drones = range(1, scenario.n_drones + 1)
    if role == "leader":
        return [], [node_name("drone", i) for i in drones if A[i, 0]]
    if role == "plant":
        return [], [node_name("drone", i) for i in drones]
    assert index is not None
    dial = [node_name("drone", int(j)) for j in np.flatnonzero(A[index, 1:]) + 1]
    if A[index, 0]:
        dial.append("leader")
    dial.append("plant")
    heard_by = [node_name("drone", i) for i in drones if A[i, index]]
    return dial, heard_by


def node_keys(
    scenario: Scenario, swarm: str, role: str, index: int | None
) -> tuple[list[str], list[str]]:
    """``(subscribes, publishes)``: the key expressions of one node, from the graphs of the
    run (their union). A drone subscribes to its in-neighbours, the leader if it hears it
    and its state, and publishes its control and (if anyone hears it) its own key; the
    leader publishes its key; the plant subscribes to every control and publishes every
    state (with the safety filter, every drone's sensed neighbours too: a drone then
    subscribes to its own)."""
    n = scenario.n_drones
    sensed = scenario.safety.filter is not None
    if role == "leader":
        return [], [leader_key(swarm)]
    if role == "plant":
        drones = range(1, n + 1)
        pubs = [state_key(swarm, i) for i in drones]
        pubs += [sensed_key(swarm, i) for i in drones] if sensed else []
        return [control_key(swarm, i) for i in drones], pubs
    assert index is not None
    subs = [drone_key(swarm, j) for j in in_neighbours(scenario, index)]
    if hears_leader(scenario, index):
        subs.append(leader_key(swarm))
    subs.append(state_key(swarm, index))
    if sensed:
        subs.append(sensed_key(swarm, index))
    heard = bool(union_adjacency(scenario)[1:, index].any())
    return subs, [control_key(swarm, index), *([drone_key(swarm, index)] if heard else [])]


def subscribers(scenario: Scenario, swarm: str) -> dict[str, list[str]]:
    """``key -> node names`` subscribing to it, over every node of the run (:func:`node_keys`)."""
    out: dict[str, list[str]] = {}
    for name in node_names(scenario.n_drones):
        for key in node_keys(scenario, swarm, *node_role(name))[0]:
            out.setdefault(key, []).append(name)
    return out
