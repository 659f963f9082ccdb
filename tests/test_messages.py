"""The wire format: round trips, and every way a message must be refused."""

import hashlib
import hmac

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formflight.runtime.messages import (
    HEADER,
    MAGIC,
    PLANT_ID,
    TAG_SIZE,
    VERSION,
    Codec,
    Gate,
    Kind,
    Message,
    MessageError,
    control_message,
    drone_message,
    full_information_count,
    leader_message,
    payload_count,
    sensed_message,
    state_message,
    wire_size,
)

KEY = bytes(range(32))
N, PHI = 5, 4
CODEC = Codec(KEY, 0x1234_5678_9ABC_DEF0, N, PHI)

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
seqs = st.integers(0, 2**64 - 1)


@st.composite
def messages(draw: st.DrawFn) -> Message:
    kind = draw(st.sampled_from(list(Kind)))
    drone = draw(st.integers(1, N))
    seq = draw(seqs)
    stamp = draw(finite)
    if kind == Kind.SENSED:  # some of the other drones, ascending, with their states
        others = [j for j in range(1, N + 1) if j != drone]
        ids = sorted(draw(st.lists(st.sampled_from(others), unique=True, max_size=N - 1)))
        pv = np.array(draw(st.lists(finite, min_size=6 * len(ids), max_size=6 * len(ids))))
        pv = pv.reshape(-1, 6)
        return sensed_message(drone, seq, np.array(ids), pv[:, :3], pv[:, 3:], stamp)
    vals = np.array(draw(st.lists(finite, min_size=payload_count(kind, PHI), max_size=10)))
    vals = vals[: payload_count(kind, PHI)]
    if kind == Kind.DRONE:
        return drone_message(drone, seq, vals[:PHI], vals[PHI:], stamp)
    if kind == Kind.LEADER:
        return leader_message(seq, vals[:PHI], vals[PHI:], stamp)
    if kind == Kind.STATE:
        return state_message(drone, seq, vals[:3], vals[3:], stamp)
    return control_message(drone, seq, vals, stamp)


def sign(body: bytes, key: bytes = KEY) -> bytes:
    return body + hmac.new(key, body, hashlib.sha256).digest()


def raw(
    kind: int = 1,
    sender: int = 2,
    subject: int = 2,
    values: np.ndarray | None = None,
    session: int = CODEC.session,
    seq: int = 7,
    version: int = VERSION,
    magic: bytes = MAGIC,
) -> bytes:
    """A hand-made body (no tag), to build messages ``Codec.encode`` would never produce."""
    v = np.arange(PHI + 3, dtype="<f8") if values is None else np.asarray(values, "<f8")
    head = HEADER.pack(magic, version, kind, sender, subject, v.size, session, seq, 0.5)
    return head + v.tobytes()


def reason(data: bytes, codec: Codec = CODEC) -> str:
    with pytest.raises(MessageError) as info:
        codec.decode(data)
    return info.value.reason


@given(messages())
def test_round_trip(msg):
    data = CODEC.encode(msg)
    assert len(data) == wire_size(msg.values.size)
    if msg.kind != Kind.SENSED:
        assert msg.values.size == payload_count(msg.kind, PHI)
    out = CODEC.decode(data)
    assert (out.kind, out.sender, out.subject, out.seq) == (
        msg.kind,
        msg.sender,
        msg.subject,
        msg.seq,
    )
    assert out.stamp == msg.stamp
    np.testing.assert_array_equal(out.values, msg.values)
    assert not out.values.flags.writeable


def test_sizes_and_accessors():
    # a drone message carries phi + 3 numbers: 36-byte header, 56 bytes of values, 32 of tag
    assert HEADER.size == 36
    assert wire_size(PHI + 3) == 36 + 8 * 7 + 32 == 124
    assert full_information_count(4) == 16 + 12 + 4
    m = CODEC.decode(CODEC.encode(drone_message(3, 9, np.arange(4.0), np.array([7.0, 8, 9]))))
    np.testing.assert_array_equal(m.alpha, np.arange(4.0))
    np.testing.assert_array_equal(m.position, [7, 8, 9])
    s = CODEC.decode(CODEC.encode(state_message(2, 1, np.ones(3), np.full(3, 2.0))))
    assert s.sender == PLANT_ID and s.subject == 2
    np.testing.assert_array_equal(s.velocity, [2, 2, 2])


@given(messages(), st.data())
def test_truncated_is_refused(msg, data):
    full = CODEC.encode(msg)
    cut = data.draw(st.integers(0, len(full) - 1))
    assert reason(full[:cut]) in ("truncated", "length")


@given(messages(), st.binary(min_size=1, max_size=40))
def test_padded_is_refused(msg, extra):
    assert reason(CODEC.encode(msg) + extra) == "length"


@given(messages(), st.data())
def test_any_corrupted_byte_is_refused(msg, data):
    full = bytearray(CODEC.encode(msg))
    pos = data.draw(st.integers(0, len(full) - 1))
    full[pos] ^= data.draw(st.integers(1, 255))
    with pytest.raises(MessageError):
        CODEC.decode(bytes(full))


@given(messages())
def test_unsigned_or_wrongly_signed_is_refused(msg):
    full = CODEC.encode(msg)
    body = full[:-TAG_SIZE]
    assert reason(body + bytes(TAG_SIZE)) == "tag"  # tag field left empty
    assert reason(sign(body, b"not the swarm key, 32 bytes long")) == "tag"
    assert reason(body) in ("length", "truncated")  # no tag at all
    other = Codec(b"x" * 32, CODEC.session, N, PHI)
    assert reason(other.encode(msg)) == "tag"


def test_each_header_check_names_its_reason():
    assert reason(sign(raw(magic=b"XXXX"))) == "magic"
    assert reason(sign(raw(version=VERSION + 1))) == "version"
    assert reason(sign(raw(kind=9))) == "kind"
    assert reason(sign(raw(values=np.zeros(PHI + 4)))) == "count"  # phi mismatch
    assert reason(sign(raw(session=CODEC.session ^ 1))) == "session"  # another run
    assert reason(sign(raw(sender=0, subject=0))) == "sender"  # drone message from "0"
    assert reason(sign(raw(sender=N + 1, subject=N + 1))) == "sender"  # unknown drone
    assert reason(sign(raw(sender=2, subject=3))) == "sender"  # about someone else
    assert reason(sign(raw(kind=2, sender=1, subject=0))) == "sender"  # leader must be 0
    assert reason(sign(raw(kind=3, sender=1, subject=1, values=np.zeros(6)))) == "sender"
    bad = np.arange(PHI + 3.0)
    bad[2] = np.nan
    assert reason(sign(raw(values=bad))) == "non-finite"
    bad[2] = np.inf
    assert reason(sign(raw(values=bad))) == "non-finite"
    assert CODEC.decode(sign(raw())).seq == 7  # the reference body itself is fine


@given(st.lists(st.integers(0, 40), min_size=1, max_size=60))
def test_gate_accepts_only_newer_sequence_numbers(seq_list):
    gate = Gate(CODEC, [(Kind.DRONE, 1, 1)])
    accepted = []
    best = -1
    for s in seq_list:
        msg = gate.admit(CODEC.encode(drone_message(1, s, np.zeros(PHI), np.zeros(3))))
        if s > best:
            assert msg is not None and msg.seq == s
            accepted.append(s)
            best = s
        else:
            assert msg is None
    assert accepted == sorted(set(accepted))
    assert gate.rejected["replay"] == len(seq_list) - len(accepted)


def test_gate_refuses_replays_strangers_and_stale_numbers():
    logged = []
    now = [10.0]
    gate = Gate(
        CODEC,
        [(Kind.DRONE, 1, 1), (Kind.LEADER, 0, 0)],
        floor=3,
        clock=lambda: now[0],
        max_age=5,
        log=logged.append,
    )
    genuine = CODEC.encode(drone_message(1, 9, np.zeros(PHI), np.zeros(3)))
    assert gate.admit(genuine) is not None
    assert gate.admit(genuine) is None  # the same message again
    stranger = CODEC.encode(drone_message(4, 10, np.zeros(PHI), np.zeros(3)))
    assert gate.admit(stranger) is None  # signed, but not an in-neighbour
    assert gate.admit(CODEC.encode(leader_message(2, np.zeros(PHI), np.zeros(3)))) is None
    assert gate.admit(CODEC.encode(leader_message(4, np.zeros(PHI), np.zeros(3)))) is None
    assert gate.admit(CODEC.encode(leader_message(99, np.zeros(PHI), np.zeros(3)))) is None
    assert gate.admit(CODEC.encode(leader_message(11, np.zeros(PHI), np.zeros(3)))) is not None
    assert gate.admit(b"\x00" * 10) is None
    assert dict(gate.rejected) == {
        "replay": 1,
        "not-neighbour": 1,
        "too-old": 2,  # below the floor; older than the freshness window
        "future": 1,
        "truncated": 1,
    }
    assert gate.rejected_from[(4, "not-neighbour")] == 1
    assert [r.reason for r in logged] == [
        "replay",
        "not-neighbour",
        "too-old",
        "too-old",
        "future",
        "truncated",
    ]
    assert gate.last == {(Kind.DRONE, 1, 1): 9, (Kind.LEADER, 0, 0): 11}


def test_codec_refuses_short_keys_and_wrong_sizes():
    with pytest.raises(ValueError):
        Codec(b"short", 1, N, PHI)
    with pytest.raises(ValueError):
        CODEC.encode(Message(Kind.CONTROL, 1, 1, 0, np.zeros(4)))


class CountingCodec(Codec):
    """A codec that counts the HMACs it computes."""

    tags = 0

    def _tag(self, body):
        self.tags += 1
        return super()._tag(body)


def test_size_is_checked_before_the_hmac():
    """A message whose declared or actual size is wrong for its kind costs no HMAC, and the
    gate counts it as rejected like any other refusal."""
    codec = CountingCodec(KEY, CODEC.session, N, PHI)
    gate = Gate(codec, [(Kind.DRONE, 2, 2)])
    big = raw(values=np.zeros(60_000))  # 480 kB declared and present: wrong count for a drone
    assert gate.admit(sign(big)) is None
    head = raw()[: HEADER.size]
    assert gate.admit(head + bytes(1_000_000)) is None  # right count, 1 MB of payload
    assert gate.admit(sign(raw(kind=3, sender=PLANT_ID, subject=2))) is None  # 7 values, needs 6
    assert codec.tags == 0
    assert dict(gate.rejected) == {"count": 2, "length": 1}
    assert gate.admit(sign(raw())) is not None and codec.tags == 1


@given(st.binary(min_size=16, max_size=200), st.lists(st.binary(max_size=300), max_size=4))
def test_the_tag_is_hmac_sha256_of_the_body_under_the_key(key, bodies):
    """The codec's copied keyed state gives the standard tag, message after message."""
    codec = Codec(key, 1, 5, 4)
    for body in bodies:
        assert codec._tag(body) == hmac.new(key, body, hashlib.sha256).digest()
        assert codec._tag(memoryview(body)) == hmac.digest(key, body, "sha256")
