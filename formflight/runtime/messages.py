"""The wire format of the distributed swarm: small, versioned, authenticated binary messages.

Layout (little endian)::

    offset  size  field
         0     4  magic b"FFLY"
         4     1  version (1)
         5     1  kind: 1 drone (alpha_i, phat_i), 2 leader (alpha_0, p0),
                        3 state (p_i, v_i; plant -> drone), 4 control (u_i; drone -> plant),
                        5 sensed (the drones within drone i's sensing radius; plant -> drone)
         6     2  sender: 0 leader, 1..N drones, 65535 the plant
         8     2  subject: the drone the values are about (0 for the leader)
        10     2  count: number of float64 values that follow
        12     8  session: id of this swarm run (a replay from another run is refused)
        20     8  seq: the controller tick the values are for (u64, increasing per sender)
        28     8  stamp: sender's wall clock at sending (s, f64), for latency statistics
        36  8*count  values (float64)
         ...   32  HMAC-SHA256 under the swarm key of every byte before it

A drone message carries ``phi + 3`` numbers (``alpha_i`` then ``phat_i``), the leader's
``alpha_0`` then ``p0(t)``. A sensed message (the safety filter's input, sent by the plant
process, which is the world and knows every true state) carries :data:`SENSED_STRIDE` = 7
numbers per drone within the subject's sensing radius -- its number, ``p_j``, ``v_j`` --,
the drones in ascending order: ``7 M`` values, ``0 <= M <= min(N - 1, MAX_SENSED)``,
``68 + 56 M`` bytes on the wire (at most 56,068, under the transport's 64 KiB).

:meth:`Codec.decode` checks, in this order, the length, magic, version, kind, declared
count (for the kind) and actual length -- all before the HMAC, so a mis-sized message
costs no hashing --, then the tag, session, sender/subject, finiteness and (sensed
messages) the drone numbers (whole numbers of this swarm's drones, ascending, none the
subject's), and raises :class:`MessageError` naming the first failure. Which senders a
node accepts, and the no-replay rule (a sequence number strictly newer than the last one
from that sender), are per receiver: :class:`Gate`.
"""

from __future__ import annotations

import hmac
import math
import struct
import sys
from collections import Counter, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

MAGIC = b"FFLY"
VERSION = 1
HEADER = struct.Struct("<4sBBHHHQQd")
TAG_SIZE = 32
PLANT_ID = 0xFFFF
LEADER_ID = 0
MAX_SEQ = 2**64 - 1
#: Wire order of the values (little-endian float64).
_F8 = np.dtype("<f8")


class Kind(IntEnum):
    DRONE = 1
    LEADER = 2
    STATE = 3
    CONTROL = 4
    SENSED = 5


#: Kind by its wire number.
_KINDS = {int(k): k for k in Kind}
#: ``memoryview.cast("d")`` reads native doubles: the finite check holds them as on the wire
assert sys.byteorder == "little", "the message layer reads little-endian float64 natively"

#: Numbers per sensed drone in a sensed message: its drone number, then ``p_j``, ``v_j``.
SENSED_STRIDE = 7
#: Most drones one sensed message carries (56,068 bytes on the wire, under the 64 KiB
#: Zenoh reassembles); the plant keeps the nearest this many (a swarm of processes is far
#: smaller: two cores hold about 12).
MAX_SENSED = 1000


class MessageError(ValueError):
    """A message that must be refused; ``reason`` is a short machine-readable code."""

    REASONS = (
        "truncated",  # shorter than a header and a tag
        "magic",
        "version",
        "length",  # does not match the declared number of values
        "tag",  # HMAC missing, wrong key or altered bytes
        "kind",
        "count",  # wrong number of values for the kind
        "session",  # from another swarm run
        "sender",  # sender / subject impossible for the kind or out of range
        "non-finite",
        "content",  # a sensed message whose drone numbers are not distinct, ascending drones
        "not-neighbour",  # a valid message from a node this receiver does not listen to
        "replay",  # sequence number not newer than the last accepted one
        "too-old",  # older than the receiver's freshness window
        "future",  # ahead of the receiver's clock by more than the allowed skew
    )

    def __init__(self, reason: str, detail: str) -> None:
        assert reason in self.REASONS, reason
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}")


def payload_count(kind: Kind, phi: int) -> int:
    """Number of float64 values a message of ``kind`` carries (a sensed message: the
    values of one sensed drone, :data:`SENSED_STRIDE`; it carries a multiple of them)."""
    return {
        Kind.DRONE: phi + 3,
        Kind.LEADER: phi + 3,
        Kind.STATE: 6,
        Kind.CONTROL: 3,
        Kind.SENSED: SENSED_STRIDE,
    }[kind]


def sensed_limit(n_drones: int) -> int:
    """Most drones a sensed message of a swarm of ``n_drones`` may carry."""
    return max(0, min(n_drones - 1, MAX_SENSED))


def count_allowed(kind: Kind, count: int, phi: int, n_drones: int) -> bool:
    """Whether a message of ``kind`` may carry ``count`` values."""
    if kind != Kind.SENSED:
        return count == payload_count(kind, phi)
    return count % SENSED_STRIDE == 0 and count // SENSED_STRIDE <= sensed_limit(n_drones)


def wire_size(count: int) -> int:
    """Bytes on the wire of a message with ``count`` values (header + values + tag)."""
    return HEADER.size + 8 * count + TAG_SIZE


def full_information_count(q: int) -> int:
    """Numbers per message of a full-information adaptive observer for a ``q``-state leader.

    Such an observer shares estimates of ``S0`` (q x q), ``W0`` (3 x q) and the leader
    state (q) instead of ``alpha`` (phi) and ``phat`` (3).
    """
    return q * q + 3 * q + q


@dataclass(frozen=True, eq=False)
class Message:
    """A decoded (or to-be-encoded) message; ``values`` is read-only float64."""

    kind: Kind
    sender: int
    subject: int
    seq: int
    values: np.ndarray
    stamp: float = 0.0

    @property
    def alpha(self) -> np.ndarray:
        """``alpha_i`` (drone) or ``alpha_0`` (leader)."""
        return self.values[:-3]

    @property
    def position(self) -> np.ndarray:
        """``phat_i`` (drone), ``p0`` (leader), ``p_i`` (state)."""
        return self.values[-3:] if self.kind in (Kind.DRONE, Kind.LEADER) else self.values[:3]

    @property
    def velocity(self) -> np.ndarray:
        """``v_i`` of a state message."""
        return self.values[3:6]

    @property
    def u(self) -> np.ndarray:
        """``u_i`` of a control message."""
        return self.values

    @property
    def sensed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A sensed message's drones ``(numbers (M,) int, 1-based ascending; p (M, 3) m;
        v (M, 3) m/s)``."""
        rows = self.values.reshape(-1, SENSED_STRIDE)
        return rows[:, 0].astype(np.int64), rows[:, 1:4], rows[:, 4:7]


def _values(*parts: Iterable[float] | np.ndarray) -> np.ndarray:
    v = np.concatenate([np.asarray(p, dtype=float).ravel() for p in parts])
    v.setflags(write=False)
    return v


def drone_message(
    sender: int, seq: int, alpha: np.ndarray, phat: np.ndarray, stamp: float = 0.0
) -> Message:
    return Message(Kind.DRONE, sender, sender, seq, _values(alpha, phat), stamp)


def leader_message(seq: int, alpha0: np.ndarray, p0: np.ndarray, stamp: float = 0.0) -> Message:
    return Message(Kind.LEADER, LEADER_ID, LEADER_ID, seq, _values(alpha0, p0), stamp)


def state_message(
    drone: int, seq: int, p: np.ndarray, v: np.ndarray, stamp: float = 0.0
) -> Message:
    return Message(Kind.STATE, PLANT_ID, drone, seq, _values(p, v), stamp)


def control_message(drone: int, seq: int, u: np.ndarray, stamp: float = 0.0) -> Message:
    return Message(Kind.CONTROL, drone, drone, seq, _values(u), stamp)


def sensed_message(
    drone: int, seq: int, numbers: np.ndarray, p: np.ndarray, v: np.ndarray, stamp: float = 0.0
) -> Message:
    """What drone ``drone`` senses at ``t_seq``: the drones ``numbers`` (M,) (1-based,
    ascending) at ``p`` (M, 3) m moving at ``v`` (M, 3) m/s."""
    rows = np.empty((len(numbers), SENSED_STRIDE))
    rows[:, 0], rows[:, 1:4], rows[:, 4:7] = numbers, p, v
    return Message(Kind.SENSED, PLANT_ID, drone, seq, _values(rows), stamp)


class Codec:
    """Encodes and strictly decodes messages of one swarm run.

    ``key``: the per-swarm HMAC key (at least 16 bytes); ``session``: the run's id;
    ``n_drones`` and ``phi`` fix which senders and sizes are possible.
    """

    def __init__(self, key: bytes, session: int, n_drones: int, phi: int) -> None:
        if len(key) < 16:
            raise ValueError("the swarm key must have at least 16 bytes")
        if not 0 <= session <= MAX_SEQ:
            raise ValueError("session must fit in 64 bits")
        self._key = bytes(key)
        #: the swarm key (a compiled node signs and checks with it: ``runtime.lean``)
        self.key = self._key
        #: the keyed HMAC-SHA256 state, copied per message: the key's pads are hashed once,
        #: not per message (the same tag as ``hmac.digest(key, body, "sha256")``)
        self._mac = hmac.new(self._key, digestmod="sha256")
        self.session = int(session)
        self.n_drones = int(n_drones)
        self.phi = int(phi)
        #: values per message of each fixed-size kind (a sensed message: a multiple, checked
        #: by :func:`count_allowed`), a lookup instead of a call per message
        self._count = {int(k): payload_count(k, self.phi) for k in Kind if k != Kind.SENSED}

    def _allowed(self, kind: int, count: int) -> bool:
        fixed = self._count.get(kind)
        if fixed is not None:
            return count == fixed
        return count_allowed(Kind(kind), count, self.phi, self.n_drones)

    def _tag(self, body: bytes | memoryview) -> bytes:
        mac = self._mac.copy()
        mac.update(body)
        return mac.digest()

    def encode(self, msg: Message) -> bytes:
        values = msg.values
        if values.dtype != _F8 or not values.flags.c_contiguous:
            values = np.ascontiguousarray(values, dtype=_F8)
        if values.ndim != 1 or not self._allowed(msg.kind, values.size):
            raise ValueError(
                f"{msg.kind.name} message needs {self._needs(msg.kind)} values, got {values.size}"
            )
        body = (
            HEADER.pack(
                MAGIC,
                VERSION,
                int(msg.kind),
                msg.sender,
                msg.subject,
                values.size,
                self.session,
                msg.seq,
                float(msg.stamp),
            )
            + values.tobytes()
        )
        return body + self._tag(body)

    def _needs(self, kind: Kind) -> str:
        if kind != Kind.SENSED:
            return str(payload_count(kind, self.phi))
        return f"a multiple of {SENSED_STRIDE} up to {SENSED_STRIDE * sensed_limit(self.n_drones)}"

    def decode(self, data: bytes) -> Message:
        """The message in ``data``; :class:`MessageError` names the first check that fails."""
        n = len(data)
        if n < HEADER.size + TAG_SIZE:
            raise MessageError("truncated", f"{n} bytes, a message has at least {wire_size(0)}")
        magic, version, kind, sender, subject, count, session, seq, stamp = HEADER.unpack_from(data)
        if magic != MAGIC:
            raise MessageError("magic", f"starts with {magic!r}, not {MAGIC!r}")
        if version != VERSION:
            raise MessageError("version", f"version {version}, this build speaks {VERSION}")
        k = _KINDS.get(kind)
        if k is None:
            raise MessageError("kind", f"unknown kind {kind}")
        # the declared and actual sizes are checked against the kind before any HMAC is
        # computed: an oversized or mis-sized message costs a header parse, nothing more
        if not self._allowed(kind, count):
            raise MessageError(
                "count",
                f"{k.name} message with {count} values; phi = {self.phi}, "
                f"N = {self.n_drones} needs {self._needs(k)}",
            )
        if n != wire_size(count):
            raise MessageError("length", f"{n} bytes, {count} values need {wire_size(count)}")
        view = memoryview(data)
        if not hmac.compare_digest(self._tag(view[: n - TAG_SIZE]), view[n - TAG_SIZE :]):
            raise MessageError("tag", "HMAC-SHA256 tag does not verify under the swarm key")
        if session != self.session:
            raise MessageError("session", f"session {session:#x}, this run is {self.session:#x}")
        n_drones = self.n_drones
        if k == Kind.LEADER:
            ok = sender == LEADER_ID and subject == LEADER_ID
        elif k == Kind.STATE or k == Kind.SENSED:
            ok = sender == PLANT_ID and 1 <= subject <= n_drones
        else:
            ok = 1 <= sender <= n_drones and subject == sender
        if not ok:
            raise MessageError("sender", f"{k.name} message from {sender} about {subject}")
        # the values as a read-only view of the message's own bytes (no copy), checked
        # finite number by number in C (math.isfinite over the memory, no array temporaries)
        numbers = view[HEADER.size : HEADER.size + 8 * count]
        if not (math.isfinite(stamp) and all(map(math.isfinite, numbers.cast("d")))):
            raise MessageError("non-finite", f"{k.name} message from {sender} has NaN or inf")
        values = np.frombuffer(
            bytes(data) if not isinstance(data, bytes) else data, _F8, count, HEADER.size
        )
        if k == Kind.SENSED:
            self._check_sensed(values, subject)
        return Message(k, sender, subject, seq, values, stamp)

    def _check_sensed(self, values: np.ndarray, subject: int) -> None:
        """The drone numbers of a sensed message about ``subject``: whole numbers of
        drones of this swarm, strictly ascending, none ``subject`` itself."""
        ids = values[::SENSED_STRIDE]
        ok = bool(((ids >= 1) & (ids <= self.n_drones) & (ids == np.floor(ids))).all())
        ok = ok and bool((np.diff(ids) > 0).all()) and not bool((ids == subject).any())
        if not ok:
            raise MessageError(
                "content",
                f"SENSED message about {subject} names drones {ids[:8].tolist()}: not "
                f"distinct drones 1..{self.n_drones} in ascending order other than {subject}",
            )


Source = tuple[Kind, int, int]  # (kind, sender, subject)


@dataclass(frozen=True)
class Rejection:
    reason: str
    detail: str
    sender: int | None  # as claimed by the message, when it could be read
    at: float  # receiver's wall clock


class Gate:
    """What one node accepts: decodable, from an expected source, fresh and not replayed.

    ``sources``: the ``(kind, sender, subject)`` this node listens to (its in-neighbours'
    drone messages, the leader's if it hears it, the plant's state messages about itself).
    A message is accepted only if its sequence number is newer than the last one accepted
    from that source and at least ``floor`` (a restarted node sets ``floor`` to its first
    tick so that nothing it may have seen before its restart is taken again). With a
    ``clock`` (the receiver's current tick, fractional), messages more than ``max_age`` ticks
    old or more than ``max_ahead`` ticks ahead are refused too (a forged far-future number
    would otherwise lock a sender out). Every refusal is counted by reason and passed to
    ``log``; nothing else happens with it.
    """

    def __init__(
        self,
        codec: Codec,
        sources: Iterable[Source],
        floor: int = 0,
        clock: Callable[[], float] | None = None,
        max_age: float = 1e9,
        max_ahead: float = 2.5,
        log: Callable[[Rejection], None] | None = None,
    ) -> None:
        self.codec = codec
        self.sources = frozenset(sources)
        self.floor = int(floor)
        self.clock = clock
        self.max_age = float(max_age)
        self.max_ahead = float(max_ahead)
        self.last: dict[Source, int] = {}
        self.rejected: Counter[str] = Counter()
        self.rejected_from: Counter[tuple[int | None, str]] = Counter()
        self.recent: deque[Rejection] = deque(maxlen=64)
        self.log = log

    def _refuse(self, exc: MessageError, sender: int | None, at: float) -> None:
        self.rejected[exc.reason] += 1
        self.rejected_from[(sender, exc.reason)] += 1
        rej = Rejection(exc.reason, exc.detail, sender, at)
        self.recent.append(rej)
        if self.log is not None:
            self.log(rej)

    def admit(self, data: bytes, at: float = 0.0) -> Message | None:
        """The message if accepted (and the replay window advanced), else ``None``."""
        try:
            msg = self.codec.decode(data)
        except MessageError as exc:
            claimed = None
            if len(data) >= HEADER.size:
                claimed = int(HEADER.unpack_from(data)[3])
            self._refuse(exc, claimed, at)
            return None
        try:
            self.check(msg)
        except MessageError as exc:
            self._refuse(exc, msg.sender, at)
            return None
        self.last[(msg.kind, msg.sender, msg.subject)] = msg.seq
        return msg

    def check(self, msg: Message) -> None:
        src = (msg.kind, msg.sender, msg.subject)
        now = None if self.clock is None else self.clock()
        refusal = gate_refusal(
            msg, src in self.sources, self.last.get(src), self.floor, now, self.max_age,
            self.max_ahead,
        )  # fmt: skip
        if refusal is not None:
            raise refusal


def gate_refusal(
    msg: Message,
    known: bool,
    last: int | None,
    floor: int,
    now: float | None,
    max_age: float,
    max_ahead: float,
) -> MessageError | None:
    """Why a receiver refuses a valid ``msg`` (None: it accepts it), in the gate's order:
    not one of its sources (``known``), not newer than the ``last`` seq accepted from it,
    below its ``floor``, older than ``max_age`` or more than ``max_ahead`` ticks ahead of
    its clock ``now`` (in ticks; None: no clock). :class:`Gate`'s rule, and the compiled
    gate's (``runtime.lean``) words."""
    if not known:
        return MessageError(
            "not-neighbour",
            f"{msg.kind.name} message from {msg.sender} about {msg.subject} is not one "
            "this node listens to",
        )
    if last is not None and msg.seq <= last:
        return MessageError("replay", f"seq {msg.seq} from {msg.sender}, last was {last}")
    if msg.seq < floor:
        return MessageError("too-old", f"seq {msg.seq} below this node's floor {floor}")
    if now is not None:
        if msg.seq < now - max_age:
            return MessageError("too-old", f"seq {msg.seq} at tick {now:.1f}")
        if msg.seq > now + max_ahead:
            return MessageError("future", f"seq {msg.seq} at tick {now:.1f}")
    return None
