"""Per-link, per-message decisions, from ``(seed, sender, receiver, message index)`` alone.

A link ``j -> i`` (ids; ``0`` is the leader) has its own random stream: numpy's PCG64
seeded by ``SeedSequence([seed, j, i, STREAM_TAG])`` (:func:`stream_seed`). Message ``m``
(the sender's ``m``-th send slot, stamped ``m / rate_hz`` s) uses the stream's three
doubles ``3m, 3m+1, 3m+2``: the loss draw, the Gilbert-Elliott transition draw, the delay
draw. Every slot consumes its three doubles whether or not a message is sent (a trigger or a
dropout may keep it silent), so a decision never depends on the drone count, the order of
the drones, the other links or what was sent before; a Bernoulli link's decision for ``m``
is reached directly (``PCG64.advance``), a Gilbert-Elliott link's by replaying its chain
from slot 0 (its state is a function of the slots before).

:class:`LinkChannel` is one link (what a receiver in another process builds for each of its
incoming links); :class:`LinkBank` stacks many for the sampled engine, a block of slots at a
time.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .model import Delay, Loss

#: Mixed into every link's seed, so that link streams differ from other seeded draws.
STREAM_TAG = 0x4C494E4B  # "LINK"
#: The wire format of formflight's messages (``runtime.messages``: a 36-byte header with
#: version, kind, sender, subject, count, session, sequence and timestamp; the float64
#: values; a 32-byte HMAC-SHA256 tag), so the engine counts what the swarm would send.
#: tests/test_network.py ties these to ``runtime.messages.wire_size``.
HEADER_BYTES = 36
TAG_BYTES = 32


def message_bytes(phi: int) -> int:
    """Bytes on the wire of one drone message: ``alpha_i`` (phi) and ``p_hat_i`` (3)."""
    return HEADER_BYTES + 8 * (phi + 3) + TAG_BYTES


def stream_seed(seed: int, sender: int, receiver: int) -> np.random.SeedSequence:
    """The seed of link ``sender -> receiver`` (ids, 0 the leader)."""
    return np.random.SeedSequence([int(seed), int(sender), int(receiver), STREAM_TAG])


class Decisions(NamedTuple):
    """Decisions for consecutive slots ``m0 .. m0 + count - 1`` of one link (or a bank)."""

    lost: np.ndarray  # (..., count) bool
    delay: np.ndarray  # (..., count) s; NaN where lost
    bad: np.ndarray  # (..., count) bool: the Gilbert-Elliott state was bad


class LinkChannel:
    """One link's decisions. ``period``: the sender's send period in s (the Gilbert-Elliott
    transition probabilities are per slot).

    ``decide(m0, count)`` is exact for any ``m0``; consecutive calls continue the stream
    without replaying it.
    """

    def __init__(
        self, seed: int, sender: int, receiver: int, loss: Loss, delay: Delay, period: float
    ) -> None:
        self.seed, self.sender, self.receiver = int(seed), int(sender), int(receiver)
        self.loss, self.delay, self.period = loss, delay, float(period)
        self.p_gb, self.p_bg = loss.transition(period)
        self._restart()

    def _restart(self) -> None:
        self._bits = np.random.PCG64(stream_seed(self.seed, self.sender, self.receiver))
        self._gen = np.random.Generator(self._bits)
        self._next = 0
        self._state_bad = False

    def _seek(self, m0: int) -> None:
        if m0 == self._next:
            return
        if self.loss.bursty:  # the chain's state at m0 depends on every earlier slot
            if m0 < self._next:
                self._restart()
            while self._next < m0:
                self.decide(self._next, min(m0 - self._next, 65536))
            return
        self._restart()
        self._bits.advance(3 * m0)
        self._next = m0

    def decide(self, m0: int, count: int) -> Decisions:
        """Decisions for slots ``m0 .. m0 + count - 1``."""
        self._seek(m0)
        u = self._gen.random((count, 3))
        self._next = m0 + count
        lo = self.loss
        if lo.bursty:
            bad = np.empty(count, dtype=bool)
            s = self._state_bad
            for k in range(count):  # the chain: move, then lose with the state's probability
                s = (u[k, 1] >= self.p_bg) if s else (u[k, 1] < self.p_gb)
                bad[k] = s
            self._state_bad = s
            p = np.where(bad, lo.bad, lo.good)
        else:
            bad = np.zeros(count, dtype=bool)
            p = np.full(count, lo.good)
        lost = u[:, 0] < p
        de = self.delay
        if de.jitter == 0.0 or de.distribution == "constant":
            d = np.full(count, de.base)
        elif de.distribution == "uniform":
            d = de.base + de.jitter * u[:, 2]
        else:
            d = de.base - de.jitter * np.log1p(-u[:, 2])
            lost |= d > de.bound  # beyond the truncation: never arrives
        return Decisions(lost, np.where(lost, np.nan, d), bad)


class LinkBank:
    """Many links' decisions, ``block`` slots at a time: ``lost`` and ``delay_ticks`` (E,)
    for one slot ``m`` of every link (slots asked in increasing order)."""

    def __init__(self, channels: list[LinkChannel], rate_hz: float, block: int = 512) -> None:
        self.channels = channels
        self.rate_hz = float(rate_hz)
        self.block = int(block)
        self._m0 = -self.block  # slots held: _m0 .. _m0 + block - 1
        e = len(channels)
        self._lost = np.zeros((e, 0), dtype=bool)
        self._ticks = np.zeros((e, 0), dtype=np.int64)

    def slot(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """``(lost (E,), delay in controller ticks (E,))`` of slot ``m``: a message stamped at
        tick ``k`` arrives at tick ``k + delay_ticks`` (the first tick at or after the
        arrival time); ``delay_ticks`` is -1 where lost."""
        if not self._m0 <= m < self._m0 + self.block:
            self._m0 = m
            rows = [c.decide(m, self.block) for c in self.channels]
            e = len(rows)
            lost = np.array([r.lost for r in rows]).reshape(e, self.block)
            d = np.array([r.delay for r in rows]).reshape(e, self.block)
            ticks = np.ceil(np.nan_to_num(d, nan=0.0) * self.rate_hz - 1e-9).astype(np.int64)
            self._lost, self._ticks = lost, np.where(lost, -1, np.maximum(ticks, 0))
        c = m - self._m0
        return self._lost[:, c], self._ticks[:, c]
