"""A helper launcher of a swarm across machines: one that runs some drones (and maybe the
leader), not the plant. It says ``hello`` until the recorder welcomes it, reports its
nodes ``ready``, flies from the recorder's ``start`` and delivers its logs afterwards
(the messages and their sealing: :mod:`~formflight.runtime.rendezvous`)."""

from __future__ import annotations

import hashlib
import json
import secrets
import time
from pathlib import Path
from typing import Any

from ..scenario.model import Scenario
from .events import Event, SwarmError
from .hosts import HostPlan
from .linkwatch import LOST_GRACE, LinkWatch
from .rendezvous import CHUNK, LOGS_TIMEOUT, MAX_SKEW, REPEAT, Rendezvous
from .routes import bundle


class Helper(Rendezvous):
    """A launcher that runs some drones (and maybe the leader), not the plant."""

    def __init__(self, sc: Scenario, key: bytes, plan: HostPlan, timeout: float) -> None:
        super().__init__(sc, key, plan, "down")
        self.nonce = secrets.token_hex(16)
        try:
            self.channel.wait_router(10.0)
            self.session = self._join(timeout)
        except BaseException:
            self.close()
            raise
        self._said = 0.0
        self.acked = False

    recorder = ""  # the recorder's launcher id (from its welcome)

    def _mine(self, h: dict[str, Any]) -> bool:
        return h.get("to") == self.id and h.get("nonce") == self.nonce

    def _join(self, timeout: float) -> int:
        """Say hello until the recorder welcomes (or refuses) this launcher."""
        end = time.monotonic() + timeout
        hello = {
            "kind": "hello",
            "id": self.id,
            "nonce": self.nonce,
            "host": self.plan.host,
            "nodes": str(self.plan.local),
            "plan": self.plan.plan,
        }
        while time.monotonic() < end:
            self.channel.send("up", {**hello, "time": time.time()})
            for h, _ in self.channel.messages(REPEAT):
                if self._mine(h) and h.get("kind") == "welcome":
                    self.recorder = str(h.get("id", ""))
                    return int(h["session"])
                if self._mine(h) and h.get("kind") == "refuse":
                    raise SwarmError(f"the recorder refused this launcher: {h.get('reason')}")
        raise SwarmError(
            f"no recorder answered within {timeout:g} s: start the launcher that runs the "
            f"plant (--nodes ...,plant) with the same --router and swarm key, and keep the "
            f"hosts' clocks synchronised (within {MAX_SKEW:g} s)"
        )

    def poll(self, zids: dict[str, str] | None) -> float | None:
        for h, _ in self.channel.messages():
            if h.get("session") != self.session:
                continue
            kind = h.get("kind")
            if kind == "beat" and self.watch is not None and h.get("id") == self.recorder:
                self.watch.heard(self.recorder, h)
            elif kind == "start" and self.epoch is None:
                self.epoch = float(h["epoch"])
                self.watch = LinkWatch(
                    self.channel, "up", self.id, self.session, self.epoch, self.plan.routers
                )
                self.watch.add(self.recorder, "the recorder (the launcher that runs the plant)")
                if self.epoch < time.time():
                    self.events.append(
                        Event(
                            0.0,
                            "the start reached this host after the epoch: check the clocks (NTP)",
                        )
                    )
            elif kind == "abort":
                self.aborted = f"the recorder gave up: {h.get('reason')}"
            elif kind == "ack" and h.get("to") == self.id:
                self.acked = True
        if self.aborted:
            raise SwarmError(self.aborted)
        self._watch()
        if zids is not None and self.epoch is None:
            now = time.monotonic()
            if now - self._said > REPEAT:
                self._said = now
                self.channel.send(
                    "up", {"kind": "ready", "id": self.id, "session": self.session, "zids": zids}
                )
        return self.epoch

    def abort(self, reason: str) -> None:
        self.channel.send(
            "up", {"kind": "abort", "session": self.session, "reason": reason, "id": self.id}
        )

    def deliver(self, run_dir: Path, events: list[Event], failures: list[str]) -> None:
        """After the flight: this launcher's logs to the recorder, until it acknowledges."""
        data = bundle(run_dir, self.plan.local)
        meta = json.dumps(
            {"events": [(e.t, e.what, e.fault) for e in events], "failures": failures}
        )
        parts = [data[i : i + CHUNK] for i in range(0, len(data), CHUNK)] or [b""]
        digest = hashlib.sha256(data).hexdigest()
        start = time.monotonic()
        while time.monotonic() < start + LOGS_TIMEOUT:
            for i, part in enumerate(parts):
                header = {
                    "kind": "logs",
                    "id": self.id,
                    "session": self.session,
                    "part": i,
                    "parts": len(parts),
                    "digest": digest,
                    "launcher": meta,
                }
                self.channel.send("up", header, part)
            stop = time.monotonic() + 5.0
            while time.monotonic() < stop and not self.acked:
                self.poll(None)  # raises if the recorder gave up
                time.sleep(0.05)
            if self.acked:
                return
            if self._cut_off() and time.monotonic() > start + LOST_GRACE:
                break
        raise SwarmError("the recorder never acknowledged this launcher's logs" + self._why())

    def _cut_off(self) -> bool:
        """Whether this launcher lost its router or the recorder."""
        w = self.watch
        return w is not None and (w.router_lost_at is not None or w.lost(self.recorder))

    def _why(self) -> str:
        w = self.watch
        if w is None:
            return ""
        if w.router_lost_at is not None:
            return f" (this launcher lost its router at t = {w.router_lost_at:.2f} s)"
        peer = w.peers.get(self.recorder)
        if peer is not None and peer.lost_at is not None:
            return f" (nothing heard from the recorder since t = {peer.lost_at:.2f} s)"
        return ""
