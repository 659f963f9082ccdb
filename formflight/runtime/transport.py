"""Moving message bytes between the nodes of a swarm: a small interface, two implementations.

* :class:`InProcessBus` -- synchronous delivery inside one process (tests, lockstep runs).
* :class:`ZenohTransport` -- Eclipse Zenoh in peer mode on explicit loopback endpoints:
  each process listens on its own ``tcp/127.0.0.1:PORT`` and connects to the endpoints of
  the processes it must hear from; multicast scouting, gossip and shared memory are off, so
  the links are exactly the ones configured and nothing is left in ``/dev/shm``. Across
  machines (``routers``) every node is instead a client of a Zenoh router
  (:func:`router_config`; ``formflight router`` or ``zenohd``), with the credentials of
  :func:`router_credentials`, and still subscribes only to its in-neighbours' keys. With
``credentials`` (derived from the swarm key by :func:`zenoh_credentials`) Zenoh's own
user/password authentication refuses, at the handshake, every peer that does not hold the
key; a handshake that does not finish within :data:`ACCEPT_TIMEOUT_MS` is dropped (an idle
raw TCP connection holds a pending slot that long, not Zenoh's default 10 s), and a node
keeps at most ``max_sessions`` sessions.

Key expressions: ``formflight/<swarm-id>/drone/<i>`` (``alpha_i, phat_i``),
``formflight/<swarm-id>/leader``, ``formflight/<swarm-id>/state/<i>`` (plant -> drone i) and
``formflight/<swarm-id>/control/<i>`` (drone i -> plant). A node subscribes only to the keys
of its in-neighbours. Callbacks may run on the transport's own threads.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import os
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterable
from typing import Any, Protocol

Callback = Callable[[str, bytes], None]

#: Zenoh user of every node; the password is derived from the swarm key.
ZENOH_USER = "formflight"
#: ms a peer has to finish the handshake on a link it opened to us (Zenoh's default: 10 s).
ACCEPT_TIMEOUT_MS = 2000
#: ms we give a peer to answer a link we open (Zenoh's default: 10 s); then we retry.
OPEN_TIMEOUT_MS = 2000
#: Handshakes in progress at once (Zenoh's default: 100). Held idle connections beyond it
#: make Zenoh close and re-accept in a loop that starves the real links (measured: 750
#: reconnecting connections against 100 slots lost 78 % of a link's messages), so it is
#: above what one local process can hold open at little cost.
ACCEPT_PENDING = 1024
#: Samples a pulled subscription keeps until :meth:`ZenohTransport.pump` (per key; the
#: oldest are dropped beyond): a node pumps every period, and one key carries one message
#: per period.
PULL_DEPTH = 64
#: Largest message Zenoh reassembles (default 1 GiB); ours are a few hundred bytes.
MAX_MESSAGE_SIZE = 65536


def drone_key(swarm: str, i: int) -> str:
    return f"formflight/{swarm}/drone/{i}"


def leader_key(swarm: str) -> str:
    return f"formflight/{swarm}/leader"


def state_key(swarm: str, i: int) -> str:
    return f"formflight/{swarm}/state/{i}"


def control_key(swarm: str, i: int) -> str:
    return f"formflight/{swarm}/control/{i}"


def sensed_key(swarm: str, i: int) -> str:
    """Where the plant publishes what drone ``i`` senses (the safety filter's input)."""
    return f"formflight/{swarm}/sensed/{i}"


class Transport(Protocol):
    """Publish bytes on a key; deliver what others publish on subscribed keys."""

    def publish(self, key: str, payload: bytes) -> None: ...

    def subscribe(self, key: str, callback: Callback, wake: bool = False) -> None:
        """Deliver what others publish on ``key`` to ``callback``; ``wake``: as soon as it
        arrives, even on a pulled transport (a receiver blocks on it)."""

    def close(self) -> None: ...


class InProcessBus:
    """Synchronous in-process delivery: :meth:`endpoint` gives one node's transport.

    ``publish`` calls every callback subscribed to exactly that key, in subscription order,
    before it returns.
    """

    def __init__(self) -> None:
        self._subs: dict[str, list[tuple[int, Callback]]] = defaultdict(list)
        self._lock = threading.Lock()
        self._next = 0

    def endpoint(self) -> BusEndpoint:
        with self._lock:
            self._next += 1
            return BusEndpoint(self, self._next)

    def _publish(self, key: str, payload: bytes) -> None:
        with self._lock:
            subs = list(self._subs.get(key, ()))
        for _, cb in subs:
            cb(key, payload)

    def _subscribe(self, owner: int, key: str, callback: Callback) -> None:
        with self._lock:
            self._subs[key].append((owner, callback))

    def _drop(self, owner: int) -> None:
        with self._lock:
            for key in list(self._subs):
                self._subs[key] = [s for s in self._subs[key] if s[0] != owner]


class BusEndpoint:
    """One node's view of an :class:`InProcessBus`."""

    def __init__(self, bus: InProcessBus, owner: int) -> None:
        self._bus = bus
        self._owner = owner
        self._closed = False

    def publish(self, key: str, payload: bytes) -> None:
        if not self._closed:
            self._bus._publish(key, payload)

    def subscribe(self, key: str, callback: Callback, wake: bool = False) -> None:
        self._bus._subscribe(self._owner, key, callback)

    def close(self) -> None:
        self._closed = True
        self._bus._drop(self._owner)


def loopback(port: int) -> str:
    return f"tcp/127.0.0.1:{int(port)}"


def zenoh_credentials(key: bytes, session: int) -> tuple[str, str]:
    """The Zenoh user and password of every node of run ``session`` (from the swarm key)."""
    label = b"formflight zenoh usrpwd " + int(session).to_bytes(8, "little")
    return ZENOH_USER, hmac.new(key, label, hashlib.sha256).hexdigest()


def router_credentials(key: bytes) -> tuple[str, str]:
    """The Zenoh user and password of every client of a router (from the swarm key alone:
    a router serves many runs, so the session id is not in it; the messages still are)."""
    return ZENOH_USER, hmac.new(key, b"formflight zenoh router usrpwd", hashlib.sha256).hexdigest()


def zenoh_config(
    listen_port: int | None,
    connect_ports: Iterable[int],
    credentials: tuple[str, str] | None = None,
    dictionary_file: str | None = None,
    max_sessions: int | None = None,
    routers: Iterable[str] = (),
) -> Any:
    """A Zenoh configuration with scouting and shm off: a peer bound to loopback only, or,
    with ``routers`` (endpoints ``tcp/HOST:PORT``), a client of those routers (it listens
    on nothing and links only to the first router it reaches).

    ``credentials``: this node's user and password; ``dictionary_file``: the ``user:password``
    lines accepted from peers (with both, unauthenticated peers are refused).
    """
    import zenoh

    cfg = zenoh.Config()
    via = list(routers)
    listen = [loopback(listen_port)] if listen_port is not None and not via else []
    cfg.insert_json5("mode", '"client"' if via else '"peer"')
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    connect = via or [loopback(p) for p in connect_ports]
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    _common(cfg, credentials, dictionary_file, max_sessions)
    return cfg


def router_config(
    listen: Iterable[str],
    connect: Iterable[str] = (),
    dictionary_file: str | None = None,
    credentials: tuple[str, str] | None = None,
) -> Any:
    """A Zenoh router on the ``listen`` endpoints (linked to the routers at ``connect``),
    scouting and shm off, its admin space readable (who subscribes to what, for the
    launchers' check). ``dictionary_file``: the clients accepted (others are refused);
    ``credentials``: how it authenticates to the routers it connects to."""
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    cfg.insert_json5("adminspace/enabled", "true")
    cfg.insert_json5("adminspace/permissions", "{read: true, write: false}")
    _common(cfg, credentials, dictionary_file, None)
    return cfg


def _common(
    cfg: Any,
    credentials: tuple[str, str] | None,
    dictionary_file: str | None,
    max_sessions: int | None,
) -> None:
    """What every session of ours sets: retries, no scouting, no shm, limits, the auth."""
    # keep retrying a neighbour that is not up yet or went away (a restarted drone rejoins)
    cfg.insert_json5(
        "connect/retry", "{period_init_ms: 100, period_max_ms: 400, period_increase_factor: 1.5}"
    )
    cfg.insert_json5("connect/exit_on_failure", "false")
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("transport/shared_memory/enabled", "false")
    # room for 16 unbatched messages per priority: a node that loses the CPU for a while
    # (several processes share two cores here) queues instead of dropping
    for prio in ("real_time", "interactive_high", "interactive_low", "data_high", "data"):
        cfg.insert_json5(f"transport/link/tx/queue/size/{prio}", "16")
    cfg.insert_json5("transport/unicast/accept_timeout", str(ACCEPT_TIMEOUT_MS))
    cfg.insert_json5("transport/unicast/open_timeout", str(OPEN_TIMEOUT_MS))
    cfg.insert_json5("transport/unicast/accept_pending", str(ACCEPT_PENDING))
    cfg.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_SIZE))
    if max_sessions is not None:
        cfg.insert_json5("transport/unicast/max_sessions", str(int(max_sessions)))
    if credentials is not None:
        user, password = credentials
        cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    if dictionary_file is not None:
        cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(dictionary_file))


def open_session(make_config: Callable[[str | None], Any], accepted: str | None) -> Any:
    """``zenoh.open(make_config(dictionary))``, the ``accepted`` ``user:password`` line in an
    anonymous memory file (``memfd``, closed once Zenoh has read it), never on disk."""
    import zenoh

    if accepted is None:
        return zenoh.open(make_config(None))
    fd = os.memfd_create("formflight-zenoh-users", os.MFD_CLOEXEC)
    try:
        os.write(fd, f"{accepted}\n".encode())
        return zenoh.open(make_config(f"/proc/self/fd/{fd}"))
    finally:  # Zenoh has read the dictionary when the session is open
        with contextlib.suppress(OSError):
            os.close(fd)


class ZenohTransport:
    """A Zenoh session: a peer that listens on ``listen_port`` and connects to
    ``connect_ports``, or (``routers``) a client of the first router it reaches.

    Publications use express (unbatched) puts. Received samples are handed to the
    callback as ``(key, bytes)``: on a thread of zenoh-python's, or, with ``pull``, kept in
    a ring of :data:`PULL_DEPTH` per key (the oldest dropped) until the receiver's own
    thread calls :meth:`pump` (a node process pumps when it needs its inputs: no Python
    runs on Zenoh's threads, no thread switch per message). With ``credentials`` the session
    authenticates itself and accepts only peers with the same ones: the dictionary Zenoh
    reads lives in an anonymous memory file of this process (``memfd``), never on disk.
    """

    def __init__(
        self,
        listen_port: int | None,
        connect_ports: Iterable[int] = (),
        credentials: tuple[str, str] | None = None,
        max_sessions: int | None = None,
        routers: Iterable[str] = (),
        pull: bool = False,
    ) -> None:
        self.connect_ports = list(connect_ports)
        self.pull = pull
        self._pulled: list[tuple[Any, str, Callback]] = []
        self.routers = list(routers)
        # a client accepts no links: it needs no dictionary
        accepted = None if credentials is None or self.routers else ":".join(credentials)
        self.session = open_session(
            lambda dictionary: zenoh_config(
                listen_port, self.connect_ports, credentials, dictionary, max_sessions, self.routers
            ),
            accepted,
        )
        self._pubs: dict[str, Any] = {}
        self._subs: list[Any] = []
        self._lock = threading.Lock()
        self._closed = False

    def publisher(self, key: str) -> Any:
        with self._lock:
            pub = self._pubs.get(key)
            if pub is None:
                pub = self.session.declare_publisher(key, express=True)
                self._pubs[key] = pub
            return pub

    def publish(self, key: str, payload: bytes) -> None:
        if not self._closed:
            self.publisher(key).put(payload)

    def subscribe(self, key: str, callback: Callback, wake: bool = False) -> None:
        """Deliver what arrives on ``key`` to ``callback(key, bytes)``: on a thread of
        zenoh-python's as it arrives, or (``pull``, unless ``wake``) on the thread that
        calls :meth:`pump`. A receiver that blocks on a key subscribes it with ``wake``."""
        if self.pull and not wake:
            import zenoh

            sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(PULL_DEPTH))
            self._subs.append(sub)
            self._pulled.append((sub, key, callback))
            return

        def handler(sample: Any) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        self._subs.append(self.session.declare_subscriber(key, handler))

    def pump(self) -> int:
        """Hand every sample waiting in the pulled subscriptions to its callback, on this
        thread; the number handed. Nothing to do for callback subscriptions."""
        n = 0
        for sub, key, callback in self._pulled:
            while (sample := sub.try_recv()) is not None:
                callback(key, sample.payload.to_bytes())
                n += 1
        return n

    def peers(self) -> int:
        """Number of peers (a client: routers) this session has a link with now."""
        info = self.session.info
        return len(list(info.routers_zid() if self.routers else info.peers_zid()))

    def zid(self) -> str:
        """This session's Zenoh id (how a router names it in its admin space)."""
        return str(self.session.info.zid())

    def matched(self, key: str) -> bool:
        """Whether some remote subscriber matches our publisher on ``key``."""
        return bool(self.publisher(key).matching_status.matching)

    def wait_links(
        self,
        peers: int,
        matched: Iterable[str] = (),
        timeout: float = 10.0,
        stop: Callable[[], bool] | None = None,
    ) -> bool:
        """Block until ``peers`` links are up and every key in ``matched`` has a subscriber."""
        keys = list(matched)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if stop is not None and stop():
                return False
            if self.peers() >= peers and all(self.matched(k) for k in keys):
                return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # session already closing
                pass
        for pub in self._pubs.values():
            try:
                pub.undeclare()
            except Exception:
                pass
        self.session.close()
