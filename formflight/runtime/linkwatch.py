"""During a flight across machines: does each launcher still hear the others, and its router?

From the start epoch until its logs are exchanged, every launcher sends a ``beat`` every
:data:`BEAT` s on the rendezvous keys (a helper up to the recorder, the recorder down to
every helper), bound to the session and numbered (a replayed or reordered beat is
ignored), and checks each :data:`BEAT` s that its own Zenoh session still has a router.
A launcher not heard for :data:`LOST_AFTER` s is **lost**: a fault stamped with the
flight time of its last beat, naming its host and nodes (its router died, the link
between two routers broke, its machine or network went away); heard again, an event says
for how long it was gone. A launcher whose session has no router left reports that too.
At the end, a lost launcher's logs (or the recorder's acknowledgement) are waited for
:data:`LOST_GRACE` s, not the whole logs timeout.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from .events import Event

#: Seconds between two beats of a launcher.
BEAT = 0.5
#: Seconds without a beat after which a launcher is reported lost (four beats).
LOST_AFTER = 2.0
#: Seconds the end of a run waits for a lost launcher's logs or acknowledgement.
LOST_GRACE = 10.0


@dataclass
class Peer:
    """Another launcher as this one hears it."""

    label: str  # "the launcher on HOST (drones 3-5)"
    heard: float  # time.time() of its last beat (or of the start)
    seq: int = -1  # the number of its last beat
    lost_at: float | None = None  # flight time of its last beat, once lost
    done: bool = False  # its part of the run is over: no longer watched


class LinkWatch:
    """One launcher's watch over the others and its router (module docstring).

    ``channel``: the launcher's rendezvous channel (``send(to, header)``, ``session``);
    ``to``: the key its beats go to ("up" from a helper, "down" from the recorder);
    ``me``: its id; ``session``: the run's session; ``epoch``: the start (time.time()).
    """

    def __init__(
        self,
        channel: Any,
        to: str,
        me: str,
        session: int,
        epoch: float,
        routers: Sequence[str],
    ) -> None:
        self.channel = channel
        self.to = to
        self.me = me
        self.session = session
        self.epoch = epoch
        self.routers = routers
        self.peers: dict[str, Peer] = {}
        self._seq = 0
        self._next = 0.0
        self.router_lost_at: float | None = None

    def add(self, peer: str, label: str) -> None:
        """Watch ``peer`` (its launcher id) from now on."""
        self.peers[peer] = Peer(label, max(time.time(), self.epoch))

    def heard(self, peer: str, header: dict[str, Any]) -> None:
        """A beat from ``peer`` (already authenticated and of this session)."""
        p = self.peers.get(peer)
        seq = header.get("seq")
        if p is None or not isinstance(seq, int) or seq <= p.seq:
            return  # not watched, or a replayed / reordered beat
        p.seq = seq
        p.heard = time.time()

    def done(self, peer: str) -> None:
        """``peer``'s part is over (its logs arrived): silence from it is no fault."""
        if peer in self.peers:
            self.peers[peer].done = True

    def lost(self, peer: str) -> bool:
        """Whether ``peer`` is lost now."""
        p = self.peers.get(peer)
        return p is not None and p.lost_at is not None

    def _t(self, wall: float) -> float:
        return max(0.0, wall - self.epoch)

    def check(self) -> list[Event]:
        """Beat when due; the new faults (lost launchers, a lost router) and recoveries."""
        now = time.time()
        if now < self._next:
            return []
        self._next = now + BEAT
        self._seq += 1
        beat = {"kind": "beat", "id": self.me, "session": self.session, "seq": self._seq}
        self.channel.send(self.to, beat, drop=True)  # never wait on a dead link
        out: list[Event] = []
        for p in self.peers.values():
            if p.done:
                continue
            silent = now - p.heard
            if p.lost_at is None and silent > LOST_AFTER:
                p.lost_at = self._t(p.heard)
                out.append(
                    Event(
                        p.lost_at,
                        f"lost {p.label} at t = {p.lost_at:.2f} s: nothing heard from it for "
                        f"{silent:.1f} s (its router, the link between the routers, or its "
                        "machine is down); the messages of its nodes no longer reach this "
                        "launcher's",
                        fault=True,
                    )
                )
            elif p.lost_at is not None and silent < BEAT * 2:
                gone = self._t(now) - p.lost_at
                out.append(Event(self._t(now), f"heard {p.label} again after {gone:.1f} s"))
                p.lost_at = None
        has_router = bool(list(self.channel.session.info.routers_zid()))
        if not has_router and self.router_lost_at is None:
            self.router_lost_at = self._t(now)
            out.append(
                Event(
                    self.router_lost_at,
                    f"this launcher lost its router ({', '.join(self.routers)}) at t = "
                    f"{self.router_lost_at:.2f} s: no router is connected to its session, so "
                    "its nodes hear no other launcher's nodes",
                    fault=True,
                )
            )
        elif has_router and self.router_lost_at is not None:
            gone = self._t(now) - self.router_lost_at
            out.append(Event(self._t(now), f"this launcher's router is back after {gone:.1f} s"))
            self.router_lost_at = None
        return out
