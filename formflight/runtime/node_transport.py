"""A node process's transport, opened from the run spec: Zenoh peers on loopback, Zenoh
clients of the routers (across machines), or UDP datagrams on loopback (:mod:`.datagram`)."""

from __future__ import annotations

from ..scenario.model import Scenario
from .datagram import DatagramTransport, routes_for
from .spec import RunSpec, connections, node_keys, node_name, subscribers
from .transport import ZenohTransport, router_credentials, zenoh_credentials

#: A node process's transport: Zenoh (peers or clients of routers) or UDP on loopback.
NodeTransport = ZenohTransport | DatagramTransport

#: Zenoh sessions a node accepts beyond its graph links (restarted peers rejoining).
SPARE_SESSIONS = 4


def open_transport(
    spec: RunSpec, sc: Scenario, role: str, index: int | None, key: bytes
) -> tuple[NodeTransport, int]:
    """The transport of node ``role``/``index`` and the number of links it waits for."""
    name = node_name(role, index)
    if spec.transport == "udp":  # datagrams on loopback: no links, no transport threads
        publishes = node_keys(sc, spec.swarm, role, index)[1]
        routes = routes_for(subscribers(sc, spec.swarm), spec.ports, publishes)
        return DatagramTransport(spec.ports[name], routes), 0
    if spec.routers:  # a client of the routers: one link, the same keys
        client = ZenohTransport(
            None, routers=spec.routers, credentials=router_credentials(key), pull=True
        )
        return client, 1
    dial, heard_by = connections(sc, role, index)
    peer = ZenohTransport(
        spec.ports[name],
        [spec.ports[d] for d in dial],
        credentials=zenoh_credentials(key, spec.session),
        # its graph links, and room for links of killed peers not yet closed and restarts
        max_sessions=len(dial) + len(heard_by) + SPARE_SESSIONS,
        pull=True,  # inputs taken in on this thread when the node needs them
    )
    return peer, len(dial) + len(heard_by)
