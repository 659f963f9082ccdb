"""A swarm across machines: which nodes this launcher runs, and the router endpoints.

Every node (leader, plant, drone ``i``) runs on exactly one launcher. A launcher is told
its share with ``--nodes leader,plant,1-10`` (numbers and ranges of drones, ``leader``,
``plant``), with ``--host NAME`` (an entry of the scenario's ``[[swarm.hosts]]``), or by
its host name matching such an entry. The launcher that runs the plant is the *recorder*:
it coordinates the start and writes the result files (:mod:`~formflight.runtime.rendezvous`).
Everything here is checked before any process starts.
"""

from __future__ import annotations

import hashlib
import re
import socket
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ScenarioError, quoted
from ..scenario.model import Scenario
from ..scenario.spec import SwarmKey
from ..version import __version__
from .spec import node_name

#: ``tcp/HOST:PORT`` (HOST a name, an IPv4 address or ``[IPv6]``).
ENDPOINT = re.compile(
    r"tcp/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9.-]{0,251}[A-Za-z0-9])?)"
    r":(?P<port>[0-9]{1,5})"
)


def parse_endpoint(text: str, where: str) -> str:
    """A Zenoh endpoint ``tcp/HOST:PORT`` (``where`` names its source in errors)."""
    t = text.strip()
    m = ENDPOINT.fullmatch(t)
    if m is None:
        raise ScenarioError(
            where,
            f"{quoted(text)}: write a router endpoint as tcp/HOST:PORT, e.g. tcp/10.0.0.1:7447",
        )
    if not 1 <= int(m.group("port")) <= 65535:
        raise ScenarioError(where, f"{quoted(text)}: the port must be 1..65535")
    return t


@dataclass(frozen=True)
class NodeSet:
    """Some nodes of a swarm: the leader, the plant, drones (1-based)."""

    leader: bool = False
    plant: bool = False
    drones: frozenset[int] = field(default_factory=frozenset)

    @classmethod
    def everything(cls, n: int) -> NodeSet:
        return cls(True, True, frozenset(range(1, n + 1)))

    def names(self) -> list[str]:
        """Node names (:func:`~formflight.runtime.spec.node_name`), leader and plant first."""
        out = [r for r, on in (("leader", self.leader), ("plant", self.plant)) if on]
        return out + [node_name("drone", i) for i in sorted(self.drones)]

    def __or__(self, other: NodeSet) -> NodeSet:
        return NodeSet(
            self.leader or other.leader, self.plant or other.plant, self.drones | other.drones
        )

    def __and__(self, other: NodeSet) -> NodeSet:
        return NodeSet(
            self.leader and other.leader, self.plant and other.plant, self.drones & other.drones
        )

    def __bool__(self) -> bool:
        return self.leader or self.plant or bool(self.drones)

    def __str__(self) -> str:
        """The ``--nodes`` spelling: ``leader,plant,1-3,7``."""
        parts = [r for r, on in (("leader", self.leader), ("plant", self.plant)) if on]
        ds = sorted(self.drones)
        i = 0
        while i < len(ds):
            j = i
            while j + 1 < len(ds) and ds[j + 1] == ds[j] + 1:
                j += 1
            parts.append(str(ds[i]) if i == j else f"{ds[i]}-{ds[j]}")
            i = j + 1
        return ",".join(parts) or "nothing"


def parse_nodes(text: str, n: int, where: str) -> NodeSet:
    """``leader,plant,1-10,12``: the nodes one launcher runs, in a swarm of ``n`` drones."""
    leader = plant = False
    drones: set[int] = set()
    tokens = [t.strip() for t in str(text).split(",")]
    if not any(tokens):
        raise ScenarioError(where, "empty: list drones (1-10,12), leader and/or plant")
    for tok in tokens:
        low = tok.lower()
        m = re.fullmatch(r"(\d{1,6})(?:\s*-\s*(\d{1,6}))?", tok)
        if low in ("leader", "plant"):
            if leader if low == "leader" else plant:
                raise ScenarioError(where, f"{low} is listed twice")
            leader, plant = leader or low == "leader", plant or low == "plant"
            continue
        if m is None:
            raise ScenarioError(
                where,
                f"{quoted(tok)}: write drone numbers and ranges, leader and plant, "
                "separated by commas (e.g. leader,plant,1-10)",
            )
        a, b = int(m.group(1)), int(m.group(2) or m.group(1))
        if a > b:
            raise ScenarioError(where, f"{tok}: a range goes from low to high (write {b}-{a})")
        if a < 1 or b > n:
            raise ScenarioError(where, f"{tok}: drones are numbered 1..{n} in this scenario")
        twice = drones & set(range(a, b + 1))
        if twice:
            raise ScenarioError(where, f"drone {min(twice)} is listed twice")
        drones.update(range(a, b + 1))
    return NodeSet(leader, plant, frozenset(drones))


@dataclass(frozen=True)
class HostPlan:
    """Where this launcher stands in a swarm across machines."""

    routers: tuple[str, ...]
    local: NodeSet  # the nodes this launcher runs
    host: str  # a name for this launcher in messages (its hosts entry or host name)
    plan: str  # digest of what every launcher must fly alike (scenario, settings, version)

    @property
    def recorder(self) -> bool:
        """Whether this launcher runs the plant: it starts the flight and writes the results."""
        return self.local.plant


def check_partition(hosts: Sequence[tuple[str, str]], n: int) -> dict[str, NodeSet]:
    """The ``[[swarm.hosts]]`` entries as node sets: unique names, each node exactly once."""
    out: dict[str, NodeSet] = {}
    seen = NodeSet()
    for k, (name, nodes) in enumerate(hosts):
        where = f"swarm.hosts[{k}]"
        if name in out:
            raise ScenarioError(f"{where}.name", f"{quoted(name)} is the name of two hosts")
        ns = parse_nodes(nodes, n, f"{where}.nodes")
        both = ns & seen
        if both:
            other = next(h for h, s in out.items() if s & both)
            raise ScenarioError(
                f"{where}.nodes",
                f"{', '.join(both.names())} also on host {quoted(other)}: each node runs on "
                "exactly one host",
            )
        out[name] = ns
        seen = seen | ns
    missing = [x for x in NodeSet.everything(n).names() if x not in seen.names()]
    if missing:
        raise ScenarioError(
            "swarm.hosts", f"no host runs {', '.join(missing)}: give every node to one host"
        )
    return out


def plan_hosts(
    sc: Scenario,
    table: SwarmKey,
    source: str,
    routers: Sequence[str],
    nodes: str | None,
    host: str | None,
    killed: Sequence[int] = (),
    settings: Sequence[float] = (),
) -> HostPlan | None:
    """This launcher's share of the swarm (``None``: the whole swarm on this machine).

    ``routers``, ``nodes``, ``host``: ``--router``, ``--nodes``, ``--host`` (``()``/``None``
    when not given); ``table``: the scenario file's ``[swarm]`` table; ``source``: the
    scenario file's bytes digest or the preset's name; ``settings``: the other options all
    launchers must share (``--stale-after``, ``--zero-after``); ``killed``: the drones of ``--kill``
    (they must run here).
    """
    n = sc.n_drones
    if routers:
        eps = tuple(parse_endpoint(r, "--router") for r in routers)
    else:
        eps = tuple(parse_endpoint(r, f"swarm.routers[{k}]") for k, r in enumerate(table.routers))
    if not eps:
        for name, given in (("--nodes", nodes), ("--host", host)):
            if given is not None:
                raise ScenarioError(
                    name,
                    "runs part of a swarm across machines: give --router tcp/HOST:PORT "
                    "(or [swarm] routers in the scenario file)",
                )
        return None
    entries = check_partition(table.hosts, n) if table.hosts else {}
    if nodes is not None:
        local, name = parse_nodes(nodes, n, "--nodes"), host or socket.gethostname()
    elif host is not None:
        if host not in entries:
            known = ", ".join(entries) or "none: the scenario file has no [[swarm.hosts]]"
            raise ScenarioError("--host", f"{quoted(host)} is not in [[swarm.hosts]] ({known})")
        local, name = entries[host], host
    else:
        me = socket.gethostname()
        match = [h for h in entries if h in (me, me.split(".")[0])]
        if not match:
            known = f" ([[swarm.hosts]]: {', '.join(entries)})" if entries else ""
            raise ScenarioError(
                "--nodes",
                f"say which nodes this launcher runs: --nodes leader,plant,1-3 or "
                f"--host NAME{known}; this machine's name {quoted(me)} is not a host of the file",
            )
        local, name = entries[match[0]], match[0]
    if not local:
        raise ScenarioError("--nodes", "this launcher would run no node")
    for i in killed:
        if i not in local.drones:
            raise ScenarioError(
                "--kill", f"drone {i} runs on another launcher (this one runs {local})"
            )
    return HostPlan(eps, local, name, plan_digest(sc, source, settings))


def scenario_source(file: str, path: Path | None) -> str:
    """What names the scenario alike on every host: the file's SHA-256, or the preset."""
    if path is None:
        return file.strip()
    return hashlib.sha256(path.read_bytes()).hexdigest()


def plan_digest(sc: Scenario, source: str, settings: Sequence[float] = ()) -> str:
    """A digest of what every launcher of one swarm must agree on: the formflight version,
    the scenario, its rate and duration, ``settings``."""
    s = sc.simulation
    extra = ",".join(repr(float(x)) for x in settings)
    text = f"{__version__}|{source}|{sc.n_drones}|{s.rate_hz!r}|{s.duration!r}|{extra}"
    return hashlib.sha256(text.encode()).hexdigest()[:32]
