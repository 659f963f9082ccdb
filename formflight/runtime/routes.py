"""The routers' view of a swarm across machines: who declared which key, from the Zenoh
routers' admin space (``@/*/router/subscriber/...``, ``@/*/router/publisher/...``), checked
against the graph before the start (a node may subscribe and publish only its own keys),
and the log bundles a helper's nodes' logs travel in after the flight."""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..scenario.model import Scenario
from .events import SwarmError
from .hosts import NodeSet
from .kept import LOG_FILE as LOG_FILE
from .spec import node_keys, node_role

# ---------------------------------------------------------------------------------------
# The logs of a helper's nodes, as one bundle


def bundle(run_dir: Path, local: NodeSet) -> bytes:
    """The log files of ``local``'s nodes in ``run_dir``: ``(u16 name length, name, u64
    size, bytes)`` each."""
    names = set(local.names())
    out = bytearray()
    for p in sorted(run_dir.iterdir()):
        m = LOG_FILE.fullmatch(p.name)
        if m is None or m.group(1) not in names:
            continue
        data = p.read_bytes()
        name = p.name.encode()
        out += len(name).to_bytes(2, "little") + name + len(data).to_bytes(8, "little") + data
    return bytes(out)


def unbundle(data: bytes, run_dir: Path, allowed: NodeSet) -> list[str]:
    """Write a :func:`bundle` into ``run_dir``: only log files of ``allowed``'s nodes."""
    names = set(allowed.names())
    written = []
    i = 0
    while i < len(data):
        n = int.from_bytes(data[i : i + 2], "little")
        name = data[i + 2 : i + 2 + n].decode("ascii", "replace")
        size = int.from_bytes(data[i + 2 + n : i + 10 + n], "little")
        body = data[i + 10 + n : i + 10 + n + size]
        i += 10 + n + size
        m = LOG_FILE.fullmatch(name)
        if m is None or m.group(1) not in names or len(body) != size:
            raise SwarmError(f"a helper's log bundle holds {name!r}, not a log of its nodes")
        (run_dir / name).write_bytes(body)
        written.append(name)
    return written


# ---------------------------------------------------------------------------------------
# The routers' view: who subscribes to and publishes what


@dataclass
class Routes:
    """What the routers' admin space showed: per node, the keys it declared."""

    subscribes: dict[str, set[str]] = field(default_factory=dict)
    publishes: dict[str, set[str]] = field(default_factory=dict)
    strangers: dict[str, set[str]] = field(default_factory=dict)  # zid -> swarm keys
    readable: bool = False  # the admin space answered


def read_routes(session: Any, swarm: str, zids: dict[str, str]) -> Routes:
    """The routers' declarations on ``formflight/<swarm>/**``, by node (``zids``: zid ->
    node name; declarations of other clients go to ``strangers``)."""
    routes = Routes()
    for what, into in (("subscriber", routes.subscribes), ("publisher", routes.publishes)):
        prefix = f"/router/{what}/"
        for reply in session.get(f"@/*/router/{what}/formflight/{swarm}/**", timeout=2.0):
            try:
                sample = reply.ok
            except Exception:  # an error reply
                continue
            if sample is None:
                continue
            routes.readable = True
            key = str(sample.key_expr).split(prefix, 1)[-1]
            try:
                clients = json.loads(sample.payload.to_bytes()).get("clients", [])
            except (ValueError, AttributeError):
                continue
            for zid in clients:
                node = zids.get(str(zid))
                if node is None:
                    routes.strangers.setdefault(str(zid), set()).add(key)
                else:
                    into.setdefault(node, set()).add(key)
    return routes


def check_routes(
    sc: Scenario, swarm: str, routes: Routes, nodes: Iterable[str]
) -> tuple[list[str], list[str]]:
    """``(violations, missing)``: declarations of keys a node has no business with (or of
    clients that are no node), and the subscriptions of its own not (yet) declared."""
    bad: list[str] = []
    missing: list[str] = []
    for name in nodes:
        subs, pubs = node_keys(sc, swarm, *node_role(name))
        for key in sorted(routes.subscribes.get(name, set()) - set(subs)):
            bad.append(f"{name} subscribed to {key}, not one of its neighbours' keys")
        for key in sorted(routes.publishes.get(name, set()) - set(pubs)):
            bad.append(f"{name} declared a publisher on {key}, not one of its keys")
        missing += [f"{name}: {k}" for k in subs if k not in routes.subscribes.get(name, set())]
    for zid, keys in sorted(routes.strangers.items()):
        bad.append(f"a client {zid} that is no node of this run declared {', '.join(sorted(keys))}")
    return bad, missing


def format_routes(sc: Scenario, swarm: str, routes: Routes, nodes: Iterable[str]) -> str:
    """The summary's section on the routers' view (one line per node)."""
    if not routes.readable:
        return (
            "Routers: admin space not readable (zenohd without adminspace read permission): "
            "the nodes' declarations were not checked"
        )
    bad, _ = check_routes(sc, swarm, routes, nodes)
    prefix = f"formflight/{swarm}/"
    lines = [
        "Routers: what each node declared, from the routers' admin space "
        f"({'all within its own keys' if not bad else f'{len(bad)} violation(s)'})"
    ]
    for name in nodes:
        subs = sorted(k.removeprefix(prefix) for k in routes.subscribes.get(name, set()))
        pubs = sorted(k.removeprefix(prefix) for k in routes.publishes.get(name, set()))
        lines.append(f"  {name:<10} subscribes {' '.join(subs) or '-'}; publishes {' '.join(pubs)}")
    lines += [f"  VIOLATION: {b}" for b in bad]
    return "\n".join(lines)
