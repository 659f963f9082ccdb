"""The swarm's lean transport on one machine: UDP datagrams on loopback.

Each node process binds one UDP socket on ``127.0.0.1`` (its port of the run spec) and
sends each message it publishes to the sockets of the nodes that subscribe to the key, one
``sendto`` each, from its own thread; it takes what came in with non-blocking reads on its
own thread too (:meth:`DatagramTransport.pump`) and blocks on its socket, not on a lock
another thread releases, when it waits for a message (:meth:`DatagramTransport.wait`).
There is no transport thread, no connection and no handshake: a message costs one system
call each way. Measured against Zenoh's peer-to-peer TCP (and ZeroMQ's PUB/SUB) in
``benchmarks/transports.py``; the choice and its numbers are in ``docs/swarm.md``.

What it keeps from the Zenoh transport: a node hears only the keys it subscribed (a
datagram names its key; others are counted in :attr:`DatagramTransport.foreign` and
dropped), and every message is still authenticated, session-bound, replay-checked and
neighbour-checked by the message layer's gate (:mod:`.messages`), which is what makes a
message trusted; what it does not give: the routing across machines (routers) and Zenoh's
handshake authentication (a datagram from a process without the swarm key costs its
receiver a header parse and an HMAC before the gate drops it).

A datagram is ``u8 n, key (n bytes, ASCII), payload``.
"""

from __future__ import annotations

import select
import socket
from collections.abc import Callable, Mapping, Sequence

Callback = Callable[[str, bytes], None]

#: Host every node of a one-machine swarm binds and sends to.
LOOPBACK = "127.0.0.1"
#: Largest datagram read (a message of ours is a few hundred bytes; a longer datagram is
#: truncated to this and refused by the gate for its length).
MAX_DATAGRAM = 65536
#: Receive buffer asked for (bytes): a node that loses the CPU for a while finds its
#: datagrams queued, not dropped (the kernel may grant less: ``net.core.rmem_max``).
RECEIVE_BUFFER = 4 << 20


class DatagramTransport:
    """One node's UDP socket on ``port``; ``routes``: key -> ports of its subscribers.

    Always pulled (:attr:`pull`): callbacks run on the thread that calls :meth:`pump`.
    """

    pull = True

    def __init__(self, port: int, routes: Mapping[str, Sequence[int]]) -> None:
        self.port = int(port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
            self.sock.bind((LOOPBACK, self.port))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self._poll = select.poll()
        self._poll.register(self.sock.fileno(), select.POLLIN)
        self._routes = {k: tuple((LOOPBACK, int(p)) for p in ps) for k, ps in routes.items()}
        self._heads: dict[str, bytes] = {}
        self._subs: dict[bytes, tuple[str, Callback]] = {}
        #: datagrams of a key this node did not subscribe (dropped)
        self.foreign = 0
        #: datagrams the kernel refused to send (a full buffer: the message is lost)
        self.send_errors = 0
        self._closed = False

    def _head(self, key: str) -> bytes:
        head = self._heads.get(key)
        if head is None:
            raw = key.encode("ascii")
            if len(raw) > 255:
                raise ValueError(f"key {key!r} longer than 255 bytes")
            head = self._heads[key] = bytes([len(raw)]) + raw
        return head

    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` to every subscriber of ``key`` (nothing if it has none)."""
        if self._closed:
            return
        data = self._head(key) + payload
        send = self.sock.sendto
        for addr in self._routes.get(key, ()):
            try:
                send(data, addr)
            except OSError:  # a full buffer (or a receiver gone, on some kernels)
                self.send_errors += 1

    def subscribe(self, key: str, callback: Callback, wake: bool = False) -> None:
        """Hand what arrives on ``key`` to ``callback(key, bytes)`` at :meth:`pump`
        (``wake`` is the Zenoh transport's; here every key is read by :meth:`wait`)."""
        self._subs[key.encode("ascii")] = (key, callback)

    def pump(self) -> int:
        """Hand every datagram waiting on the socket to its key's callback, on this
        thread; the number handed."""
        n = 0
        recv, subs = self.sock.recv, self._subs
        while not self._closed:
            try:
                data = recv(MAX_DATAGRAM)
            except BlockingIOError:
                break
            except OSError:  # an error queued by the kernel: nothing to read
                continue
            if not data:
                self.foreign += 1
                continue
            end = 1 + data[0]
            sub = subs.get(data[1:end])
            if sub is None:
                self.foreign += 1
                continue
            sub[1](sub[0], data[end:])
            n += 1
        return n

    def wait(self, timeout: float) -> bool:
        """Block up to ``timeout`` s until a datagram is waiting; whether one is."""
        if self._closed:
            return False
        return bool(self._poll.poll(max(0, int(timeout * 1000.0 + 0.999))))

    def addresses(self, key: str) -> tuple[tuple[str, int], ...]:
        """Where a message of ``key`` is sent: its subscribers' ``(host, port)``."""
        return self._routes.get(key, ())

    def peers(self) -> int:
        """Nodes this one sends to (there are no links to count)."""
        return len({a for addrs in self._routes.values() for a in addrs})

    def zid(self) -> str:
        return f"udp/{LOOPBACK}:{self.port}"

    def matched(self, key: str) -> bool:
        """Whether ``key`` has a subscriber (from the routes: nothing is declared)."""
        return bool(self._routes.get(key))

    def wait_links(
        self,
        peers: int,
        matched: Sequence[str] = (),
        timeout: float = 10.0,
        stop: Callable[[], bool] | None = None,
    ) -> bool:
        """Nothing to wait for: every socket of the run is bound before any node is
        ready, and the flight starts once every node is."""
        return True

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.sock.close()


def routes_for(
    subscribers: Mapping[str, Sequence[str]], ports: Mapping[str, int], publishes: Sequence[str]
) -> dict[str, list[int]]:
    """``key -> ports`` for the keys a node ``publishes``, from who subscribes to each key
    (:func:`~.spec.subscribers`) and the nodes' ``ports``."""
    return {k: [ports[n] for n in subscribers.get(k, ())] for k in publishes}
