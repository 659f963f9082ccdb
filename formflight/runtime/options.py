"""The inputs of ``formflight swarm`` beyond the scenario file: the settings, the options,
the faults to inject, the swarm key's format."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Literal

from ..errors import ScenarioError
from ..scenario.model import Scenario

if TYPE_CHECKING:
    from .hosts import HostPlan


def parse_key(text: str, where: str) -> bytes:
    """The swarm key written in hex in ``text`` (``where`` names its source in errors)."""
    t = text.strip()
    try:
        key = bytes.fromhex(t)
    except ValueError:
        raise ScenarioError(
            where, "the swarm key must be hexadecimal (e.g. 64 hex digits)"
        ) from None
    if len(key) < 16:
        raise ScenarioError(where, f"the swarm key has {len(key)} bytes; use at least 16 (32 hex)")
    return key


def swarm_settings(
    sc: Scenario,
    duration: float | None,
    rate_hz: float | None,
    radius: float | None = None,
    safety: dict[str, Any] | None = None,
) -> Scenario:
    """The scenario in sampled-data mode at ``rate_hz``, its sample interval on the tick
    grid, with the safety radius ``radius`` (m; None: the scenario's) and the ``[safety]``
    keys ``safety`` (the filter's flags). A filter the swarm does not fly is refused here
    (:func:`~.sensing.swarm_filter_error`: ``neighbours = "links"``)."""
    s = sc.simulation
    rate = float(rate_hz if rate_hz is not None else s.rate_hz)
    dur = float(duration if duration is not None else s.duration)
    if not (math.isfinite(rate) and rate > 0):
        raise ScenarioError("--rate", f"must be a positive number of Hz, got {rate:g}")
    ticks = max(1, round(s.sample_interval * rate))
    sc = replace(
        sc,
        simulation=replace(
            s, mode="sampled", rate_hz=rate, duration=dur, sample_interval=ticks / rate
        ),
    ).with_safety(radius=radius, **(safety or {}))
    from .sensing import swarm_filter_error  # (the filter's kernels: only when it flies)

    swarm_filter_error(sc)
    return sc


@dataclass
class Kill:
    """``--kill DRONE@SECONDS``: SIGKILL drone ``drone``'s process ``at`` s into the flight."""

    drone: int
    at: float  # s of flight time


def parse_kill(text: str, n: int) -> Kill:
    """``DRONE@SECONDS`` for a swarm of ``n`` drones."""
    m = re.fullmatch(r"\s*(\d+)\s*@\s*([0-9.eE+-]+)\s*", text)
    if not m:
        raise ScenarioError("--kill", f"{text!r}: write DRONE@SECONDS, e.g. 2@1.5")
    i, t = int(m.group(1)), float(m.group(2))
    if not 1 <= i <= n:
        raise ScenarioError("--kill", f"drone {i} out of range 1..{n}")
    if not (math.isfinite(t) and t >= 0):
        raise ScenarioError("--kill", f"time {t:g} must be >= 0 s")
    return Kill(i, t)


@dataclass
class SwarmOptions:
    """The options of ``formflight swarm`` beyond the scenario (times in s)."""

    stale_after: float = 0.2  # s of silence before a neighbour is flagged stale
    hold: float = 0.2  # s the plant holds a silent drone's last control, then zero
    kills: list[Kill] = field(default_factory=list)
    restart_after: float | None = None
    progress: bool = True
    ready_timeout: float = 90.0
    keep_logs: bool = False
    hosts: HostPlan | None = None  # across machines: this launcher's share (None: all here)
    #: fork the node processes from one warm interpreter (runtime.forkserver) instead of
    #: starting each one (imports, kernels: ~1.5 s of CPU a process)
    fork_server: bool = True
    #: how the nodes' messages travel (:func:`node_transport`): ``"auto"`` (UDP on one
    #: machine, Zenoh across machines), ``"udp"`` (datagrams on loopback, :mod:`.datagram`:
    #: no transport threads; one machine only) or ``"zenoh"`` (peers on loopback, or
    #: clients of the routers)
    transport: Literal["auto", "zenoh", "udp"] = "auto"


def node_transport(asked: str, across_machines: bool) -> str:
    """The transport a run's nodes use: ``asked`` (``"auto"``: UDP on one machine, Zenoh
    across machines); :class:`ScenarioError` for UDP across machines."""
    if asked == "auto":
        return "zenoh" if across_machines else "udp"
    if asked == "udp" and across_machines:
        raise ScenarioError(
            "--transport",
            "udp carries messages on one machine only; across machines (--router, --nodes, "
            "--host, [[swarm.hosts]]) use --transport zenoh (or auto)",
        )
    if asked not in ("udp", "zenoh"):
        raise ScenarioError("--transport", f"{asked!r}: choose auto, udp or zenoh")
    return asked
