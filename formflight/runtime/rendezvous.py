"""The launchers of a swarm across machines agreeing on one run, over the Zenoh routers.

One launcher runs the plant: the **recorder**. It picks the run's session id, welcomes
every other launcher (a *helper*: :mod:`~formflight.runtime.helper`), starts the flight
once every node of the swarm is up, collects the helpers' logs afterwards and writes the
results. Each launcher talks to the others through its own Zenoh client session (the node
processes have their own) on two keys under ``formflight/<rendezvous>/launch``
(``<rendezvous>``: derived from the swarm key, so swarms with different keys never meet):

===========  =============================  ==============================================
message      from -> to                     bound to (against replays)
===========  =============================  ==============================================
``hello``    helper -> recorder, repeated   its clock (refused outside :data:`MAX_SKEW` s)
``welcome``  recorder -> helper             the helper's fresh nonce; gives the session
``refuse``   recorder -> helper             the nonce; why (overlap, different scenario)
``ready``    helper -> recorder, repeated   the session; the Zenoh id of each of its nodes
``start``    recorder -> all                the session; the start epoch
``abort``    either way                     the session (or the nonce); why
``logs``     helper -> recorder, in parts   the session; a digest over the whole bundle
``ack``      recorder -> helper             the session
``beat``     either way, every 0.5 s        the session; a rising number
                                            (:mod:`~formflight.runtime.linkwatch`)
===========  =============================  ==============================================

Every message is ``HMAC-SHA256(key, "formflight launch v1" || body) || body`` with
``body = u32 length || JSON header || bytes``; one without a valid tag is ignored. Before
the start, the recorder reads the routers' admin space (``@/*/router/subscriber/...``,
``@/*/router/publisher/...``: who declared what) and checks that every node subscribes
and publishes only its own keys (:func:`check_routes`).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import queue
import secrets
import sys
import time
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any

from ..scenario.model import Scenario
from .events import Event, SwarmError
from .hosts import HostPlan, NodeSet, parse_nodes
from .kept import Missing
from .linkwatch import LOST_GRACE, LinkWatch
from .routes import LOG_FILE as LOG_FILE
from .routes import Routes as Routes
from .routes import bundle as bundle
from .routes import check_routes as check_routes
from .routes import format_routes as format_routes
from .routes import read_routes, unbundle
from .transport import open_session, router_credentials, zenoh_config

#: Seconds a ``hello`` may be older or newer than the recorder's clock (a replayed one is
#: refused; hosts of one swarm need synchronised clocks anyway: ticks are wall-clock times).
MAX_SKEW = 30.0
#: Seconds between repeats of ``hello`` and ``ready`` (until answered).
REPEAT = 0.5
#: Bytes of one ``logs`` part (under the routers' 64 KiB message limit).
CHUNK = 32768
#: Seconds the recorder waits for the helpers' logs after its own nodes are done.
LOGS_TIMEOUT = 60.0
#: Seconds the recorder waits for the routers to show every node's subscriptions.
ROUTES_TIMEOUT = 5.0
#: Seconds between the start message and the first tick (it crosses the network).
REMOTE_START_MARGIN = 1.0
_LABEL = b"formflight launch v1"


def rendezvous_name(key: bytes) -> str:
    """The launchers' namespace for swarm key ``key`` (reveals nothing about the key)."""
    return hmac.new(key, b"formflight rendezvous", hashlib.sha256).hexdigest()[:16]


def seal(key: bytes, header: dict[str, Any], body: bytes = b"") -> bytes:
    """One launcher message: the tag, then the header's length, the JSON header, ``body``."""
    h = json.dumps(header, sort_keys=True).encode()
    msg = len(h).to_bytes(4, "little") + h + body
    return hmac.new(key, _LABEL + msg, hashlib.sha256).digest() + msg


def unseal(key: bytes, data: bytes) -> tuple[dict[str, Any], bytes] | None:
    """``(header, body)`` of a message :func:`seal` made with ``key``; ``None`` otherwise."""
    if len(data) < 36:
        return None
    tag, msg = data[:32], data[32:]
    if not hmac.compare_digest(tag, hmac.new(key, _LABEL + msg, hashlib.sha256).digest()):
        return None
    n = int.from_bytes(msg[:4], "little")
    try:
        header = json.loads(msg[4 : 4 + n])
    except ValueError:
        return None
    return (header, msg[4 + n :]) if isinstance(header, dict) else None


# ---------------------------------------------------------------------------------------
# The launchers' session


class _Channel:
    """A launcher's Zenoh client session on the rendezvous keys; what it hears is queued."""

    def __init__(self, key: bytes, plan: HostPlan, listen: str) -> None:
        self.key = key
        self.base = f"formflight/{rendezvous_name(key)}/launch"
        creds = router_credentials(key)
        try:
            self.session = open_session(
                lambda d: zenoh_config(None, (), creds, d, None, plan.routers), None
            )
        except Exception as exc:  # zenoh.ZError: no router answered the handshake
            raise SwarmError(
                f"no Zenoh router reachable at {', '.join(plan.routers)} ({exc}): check "
                "--router, that the router runs, the firewall, and that the router was "
                "started with the same swarm key"
            ) from None
        self.inbox: queue.Queue[tuple[dict[str, Any], bytes]] = queue.Queue()

        def heard(sample: Any) -> None:
            got = unseal(self.key, sample.payload.to_bytes())
            if got is not None:
                self.inbox.put(got)

        self._sub = self.session.declare_subscriber(f"{self.base}/{listen}", heard)

    def send(self, to: str, header: dict[str, Any], body: bytes = b"", drop: bool = False) -> None:
        """Publish; ``drop``: rather lose the message than wait for a congested link."""
        import zenoh

        self.session.put(
            f"{self.base}/{to}",
            seal(self.key, header, body),
            congestion_control=(
                zenoh.CongestionControl.DROP if drop else zenoh.CongestionControl.BLOCK
            ),
        )

    def wait_router(self, timeout: float) -> None:
        """Until the session has its router (``timeout`` s at most)."""
        end = time.monotonic() + timeout
        while not list(self.session.info.routers_zid()):
            if time.monotonic() > end:
                raise SwarmError(
                    "no Zenoh router reachable (check --router, that the router runs, the "
                    "firewall, and that it was started with the same swarm key)"
                )
            time.sleep(0.05)

    def messages(self, timeout: float = 0.0) -> list[tuple[dict[str, Any], bytes]]:
        """What was heard (authentic messages only), waiting up to ``timeout`` s for one."""
        out = []
        try:
            out.append(self.inbox.get(timeout=timeout) if timeout > 0 else self.inbox.get_nowait())
            while True:
                out.append(self.inbox.get_nowait())
        except queue.Empty:
            pass
        return out

    def close(self) -> None:
        try:
            self._sub.undeclare()
        finally:
            self.session.close()


class Rendezvous(ABC):
    """What a launcher of a swarm across machines does besides running its nodes; the
    :class:`~formflight.runtime.launcher.Launcher` calls it at the start, during the flight
    and at the end."""

    session: int
    epoch: float | None = None
    aborted: str | None = None

    def __init__(self, sc: Scenario, key: bytes, plan: HostPlan, listen: str) -> None:
        self.sc = sc
        self.key = key
        self.plan = plan
        self.id = secrets.token_hex(8)
        self.events: list[Event] = []
        self.failures: list[str] = []
        self.channel = _Channel(key, plan, listen)
        self.watch: LinkWatch | None = None  # from the start on

    def close(self) -> None:
        self.channel.close()

    def _watch(self) -> None:
        """Beat, and record what the watch saw (a lost launcher or router is a fault)."""
        if self.watch is None:
            return
        for e in self.watch.check():
            self.events.append(e)
            if e.fault:
                self.failures.append(e.what)

    @abstractmethod
    def abort(self, reason: str) -> None:
        """Tell the other launchers this one gives up (best effort)."""

    @abstractmethod
    def poll(self, zids: dict[str, str] | None) -> float | None:
        """Handle what the others sent; ``zids`` (node -> Zenoh id) once every local node is
        up. The epoch once the flight may start; raises :class:`SwarmError` if aborted."""


class Recorder(Rendezvous):
    """The launcher that runs the plant: session, start, logs, results."""

    def __init__(self, sc: Scenario, key: bytes, plan: HostPlan) -> None:
        super().__init__(sc, key, plan, "up")
        self.session = secrets.randbits(64)
        self.swarm = f"{self.session:016x}"  # as the launcher names it
        self.helpers: dict[str, dict[str, Any]] = {}  # id -> nodes, host, zids, logs
        self.zids: dict[str, str] = {}  # zid -> node, every node of the swarm
        self.routes: Routes | None = None
        self.missing_logs: list[Missing] = []  # the helpers whose logs never arrived
        self._said = 0.0
        try:
            self.channel.wait_router(10.0)
        except BaseException:
            self.close()
            raise

    def covered(self) -> NodeSet:
        out = self.plan.local
        for h in self.helpers.values():
            out = out | h["nodes"]
        return out

    def missing(self) -> list[str]:
        have = set(self.covered().names())
        return [x for x in NodeSet.everything(self.sc.n_drones).names() if x not in have]

    def _handle(self, h: dict[str, Any]) -> None:
        kind, sender = h.get("kind"), str(h.get("id", ""))
        if kind == "hello":
            self._hello(h, sender)
        elif h.get("session") != self.session or sender not in self.helpers:
            return  # of another run, or of a launcher we did not welcome
        elif kind == "beat":
            if self.watch is not None:
                self.watch.heard(sender, h)
        elif kind == "ready":
            helper = self.helpers[sender]
            zids = {str(z): str(node) for node, z in dict(h.get("zids", {})).items()}
            if set(zids.values()) == set(helper["nodes"].names()):
                helper["zids"] = zids
            if self.epoch is not None:  # a repeat after the start went out
                self.channel.send(
                    "down", {"kind": "start", "session": self.session, "epoch": self.epoch}
                )
        elif kind == "abort":
            what = f"the launcher on {self.helpers[sender]['host']} gave up: {h.get('reason')}"
            if self.epoch is None:
                self.aborted = what
            else:
                self._fault(what)

    def _hello(self, h: dict[str, Any], sender: str) -> None:
        reply = {"to": sender, "nonce": h.get("nonce"), "id": self.id}
        host = str(h.get("host", "?"))
        if sender in self.helpers:  # a repeat: welcome it again
            self.channel.send("down", {**reply, "kind": "welcome", "session": self.session})
            return
        if abs(float(h.get("time", 0.0)) - time.time()) > MAX_SKEW:
            return  # replayed, or a clock far off (the helper says so after its timeout)
        why = None
        try:
            nodes = parse_nodes(str(h.get("nodes", "")), self.sc.n_drones, "--nodes")
        except Exception as exc:
            nodes, why = NodeSet(), str(exc)
        if why is None and h.get("plan") != self.plan.plan:
            why = (
                f"it flies another plan than the recorder on {self.plan.host}: give every "
                "launcher the same scenario file, --duration, --rate, --stale-after, --zero-after "
                "and formflight version"
            )
        if why is None and self.epoch is not None:
            why = "the flight has started already"
        if why is None:
            both = nodes & self.covered()
            if both:
                owner = (
                    self.plan.host
                    if both & self.plan.local
                    else next(x["host"] for x in self.helpers.values() if x["nodes"] & both)
                )
                why = f"{', '.join(both.names())} already run by the launcher on {owner}"
        if why is not None:
            self.channel.send("down", {**reply, "kind": "refuse", "reason": why})
            self.events.append(Event(0.0, f"refused the launcher on {host}: {why}"))
            return
        self.helpers[sender] = {
            "nodes": nodes,
            "host": host,
            "zids": None,
            "parts": {},
            "logs": None,
        }
        self.channel.send("down", {**reply, "kind": "welcome", "session": self.session})
        self.events.append(Event(0.0, f"launcher on {host} joined with {nodes}"))

    def _fault(self, what: str, t: float = 0.0) -> None:
        self.events.append(Event(t, what, fault=True))
        self.failures.append(what)

    def poll(self, zids: dict[str, str] | None) -> float | None:
        for h, body in self.channel.messages():
            if h.get("kind") == "logs" and h.get("session") == self.session:
                part = self.helpers.get(str(h.get("id")), {}).get("parts")
                if part is not None:
                    part[int(h["part"])] = (h, body)
                continue
            self._handle(h)
        if self.aborted:
            raise SwarmError(self.aborted)
        self._watch()
        if self.epoch is not None or zids is None:
            return self.epoch
        if self.missing() or any(h["zids"] is None for h in self.helpers.values()):
            now = time.monotonic()
            if now - self._said > 10.0:
                self._said = now
                waiting = ", ".join(self.missing()) or "their nodes to be up"
                print(f"waiting for launchers with {waiting}", file=sys.stderr, flush=True)
            return None
        self.zids = {z: n for n, z in zids.items()}
        for h in self.helpers.values():
            self.zids.update(h["zids"])
        self._check_routes()
        self.epoch = time.time() + REMOTE_START_MARGIN
        self.watch = LinkWatch(
            self.channel, "down", self.id, self.session, self.epoch, self.plan.routers
        )
        for hid, h in self.helpers.items():
            self.watch.add(hid, f"the launcher on {h['host']} ({h['nodes']})")
        self.channel.send(
            "down", {"kind": "start", "session": self.session, "epoch": self.epoch, "id": self.id}
        )
        return self.epoch

    def _check_routes(self) -> None:
        names = NodeSet.everything(self.sc.n_drones).names()
        end = time.monotonic() + ROUTES_TIMEOUT
        while True:
            routes = read_routes(self.channel.session, self.swarm, self.zids)
            bad, missing = check_routes(self.sc, self.swarm, routes, names)
            if not routes.readable or not missing or time.monotonic() > end:
                break
            time.sleep(0.1)
        self.routes = routes
        for b in bad:
            self._fault(f"router: {b}")
        if routes.readable and missing:
            self.events.append(Event(0.0, "router shows no subscription for " + "; ".join(missing)))

    def abort(self, reason: str) -> None:
        self.channel.send(
            "down", {"kind": "abort", "session": self.session, "reason": reason, "id": self.id}
        )

    def collect(self, run_dir: Path) -> None:
        """After the flight: every helper's logs into ``run_dir`` (each acknowledged); a
        helper lost during the flight is waited for :data:`LOST_GRACE` s, not
        :data:`LOGS_TIMEOUT`."""
        start = time.monotonic()
        while time.monotonic() < start + LOGS_TIMEOUT:
            self.poll(None)
            for hid, h in self.helpers.items():
                if h["logs"] is not None:
                    continue
                parts = h["parts"]
                first = next(iter(parts.values()), None)
                if first is None or first[1] is None:
                    continue
                total = int(first[0]["parts"])
                if len(parts) < total or any(b is None for _, b in parts.values()):
                    continue
                data = b"".join(parts[i][1] for i in range(total))
                if hashlib.sha256(data).hexdigest() != first[0]["digest"]:
                    parts.clear()  # a mixed resend: wait for a whole one
                    continue
                unbundle(data, run_dir, h["nodes"])
                meta = json.loads(first[0].get("launcher", "{}"))
                for t, what, fault in meta.get("events", []):
                    self.events.append(Event(float(t), f"[{h['host']}] {what}", bool(fault)))
                self.failures += [f"[{h['host']}] {f}" for f in meta.get("failures", [])]
                h["logs"] = len(data)
                self.events.append(
                    Event(
                        self.sc.simulation.duration,
                        f"logs of the launcher on {h['host']} ({h['nodes']}) received "
                        f"({len(data):,} bytes)",
                    )
                )
                if self.watch is not None:
                    self.watch.done(hid)
                self.channel.send("down", {"kind": "ack", "to": hid, "session": self.session})
            waiting = [hid for hid, h in self.helpers.items() if h["logs"] is None]
            if not waiting:
                return
            lost = self.watch is not None and all(self.watch.lost(hid) for hid in waiting)
            if lost and time.monotonic() > start + LOST_GRACE:
                break
            time.sleep(0.05)
        for hid, h in self.helpers.items():
            if h["logs"] is None:
                peer = None if self.watch is None else self.watch.peers.get(hid)
                lost_at = None if peer is None else peer.lost_at
                m = Missing(h["host"], str(h["nodes"]), lost_at)
                self.missing_logs.append(m)
                self._fault(m.fault(), t=0.0 if lost_at is None else lost_at)
