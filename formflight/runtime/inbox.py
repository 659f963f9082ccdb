"""What a node has heard: :class:`Inbox`, and :class:`InboxView`, a drone's view of it at a tick.

:class:`Inbox` stores what a node's :class:`runtime.messages.Gate` accepted (thread-safe: transport
callbacks may run on other threads), a few sequence numbers deep per source; with a pulled
transport (:meth:`~.transport.ZenohTransport.pump`) the node's own thread takes its samples
in when it needs them.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from .messages import Gate, Message, Source


@dataclass(frozen=True)
class InboxView:
    """What a drone reads at tick ``tick``: newest message per source with ``seq <= tick``.

    ``neighbours`` follows :attr:`DroneAgent.neighbours`; ``None`` where nothing was heard.
    """

    tick: int
    neighbours: tuple[Message | None, ...]
    stale: tuple[bool, ...]
    leader: Message | None = None
    leader_stale: bool = False

    @property
    def used(self) -> tuple[int, ...]:
        """Sequence number used per neighbour (-1: never heard)."""
        return tuple(-1 if m is None else m.seq for m in self.neighbours)


class Inbox:
    """Accepted messages of one node, ``history`` sequence numbers deep per source.

    ``deliver`` is the transport callback: it passes the bytes through ``gate`` and stores
    what is accepted, with its arrival time (``clock``) for the link statistics.
    """

    def __init__(
        self,
        gate: Gate,
        history: int | None = 16,
        clock: Callable[[], float] = time.time,
        pump: Callable[[], int] | None = None,
        block: Callable[[float], bool] | None = None,
    ) -> None:
        self.gate = gate
        #: a pulled transport's :meth:`~.transport.ZenohTransport.pump` (None: the
        #: transport delivers by itself): :meth:`pull` and :meth:`wait_for` call it
        self.pump = pump
        #: a transport that delivers only when pumped waits on its own socket
        #: (:meth:`~.datagram.DatagramTransport.wait`: up to ``s`` seconds for input);
        #: None: a pulled key that :meth:`wait_for` waits on is delivered by the transport
        self.block = block
        self.history = history
        self.clock = clock
        self._store: dict[Source, dict[int, Message]] = {}
        self._cond = threading.Condition()
        #: accepted messages ``(kind, sender, subject, seq, stamp, arrival)`` not yet drained
        self.receipts: list[tuple[int, int, int, int, float, float]] = []

    def deliver(self, key: str, data: bytes) -> None:
        at = self.clock()
        with self._cond:
            msg = self.gate.admit(data, at)
            if msg is None:
                return
            src = (msg.kind, msg.sender, msg.subject)
            ring = self._store.setdefault(src, {})
            ring[msg.seq] = msg
            if self.history is not None and len(ring) > self.history:
                del ring[min(ring)]
            self.receipts.append((int(msg.kind), msg.sender, msg.subject, msg.seq, msg.stamp, at))
            self._cond.notify_all()

    def latest(self, src: Source, tick: int) -> Message | None:
        """The newest accepted message from ``src`` with ``seq <= tick``."""
        with self._cond:
            ring = self._store.get(src)
            if not ring:
                return None
            if tick in ring:  # the usual case: the message for this very tick is in
                return ring[tick]
            best = max((s for s in ring if s <= tick), default=None)
            return None if best is None else ring[best]

    def since(self, src: Source, seq: int) -> list[Message]:
        """The accepted messages from ``src`` with a sequence number above ``seq``, oldest
        first (at most ``history`` of them)."""
        with self._cond:
            ring = self._store.get(src, {})
            return [ring[s] for s in sorted(ring) if s > seq]

    def exact(self, src: Source, seq: int) -> Message | None:
        with self._cond:
            return self._store.get(src, {}).get(seq)

    def pull(self) -> None:
        """Take in what a pulled transport holds for this inbox (nothing to do otherwise)."""
        if self.pump is not None:
            self.pump()

    def wait_for(self, src: Source, seq: int, deadline: float) -> Message | None:
        """Wait (until ``clock() >= deadline``) for ``src``'s message ``seq``; then the newest
        with ``seq`` or lower. With a pulled transport, pump first; ``src`` must then be
        subscribed with ``wake`` (delivered as it arrives), or the transport blocks on its
        socket (``block``) and is pumped as input comes: nothing polls."""
        if self.pump is not None:
            self.pump()
        if self.block is not None and self.pump is not None:
            while seq not in self._store.get(src, {}):
                left = deadline - self.clock()
                if left <= 0:
                    break
                if self.block(left):
                    self.pump()
            return self.latest(src, seq)
        with self._cond:
            while seq not in self._store.get(src, {}):
                left = deadline - self.clock()
                if left <= 0:
                    break
                self._cond.wait(left)
        return self.latest(src, seq)

    def drain_receipts(self) -> list[tuple[int, int, int, int, float, float]]:
        with self._cond:
            out, self.receipts = self.receipts, []
            return out
