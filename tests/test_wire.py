"""The compiled wire format (``kernels.wire``) against the message layer's Python codec:
the same bytes for every message encoded, the same verdict (the first refusal's reason)
for every message decoded, valid, corrupted or forged."""

from __future__ import annotations

import hmac

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.kernels import wire
from formflight.runtime.messages import (
    HEADER,
    PLANT_ID,
    Codec,
    Kind,
    Message,
    MessageError,
    sensed_message,
)

pytestmark = pytest.mark.skipif(wire.load() is not None, reason="no shared libcrypto here")

KEY = bytes(range(32))
SESSION = 0xF00D_0000_0000_BEEF  # above 2**63: the session's top bit set
N, PHI = 7, 2
#: The swarm key's HMAC context (lives as long as the tests).
MAC = wire.mac_new(np.frombuffer(KEY, np.uint8).copy()) if wire.load() is None else 0


def _codec() -> Codec:
    return Codec(KEY, SESSION, N, PHI)


def _compiled_decode(data: bytes) -> tuple[int, np.ndarray, np.ndarray]:
    buf = np.zeros(max(len(data), 1) + 8, np.uint8)
    buf[: len(data)] = np.frombuffer(data, np.uint8)
    head = np.zeros(6, np.int64)
    values = np.zeros(7 * 1000)
    r = wire.decode(
        buf, len(data), MAC, np.uint64(SESSION), N, PHI,
        np.zeros(32, np.uint8), head, values, np.zeros(1),
    )  # fmt: skip
    return r, head, values


def _python_reason(data: bytes) -> str | None:
    try:
        _codec().decode(data)
    except MessageError as exc:
        return exc.reason
    return None


def test_reasons_are_the_message_layers() -> None:
    assert wire.REASONS == MessageError.REASONS


def _messages() -> st.SearchStrategy[Message]:
    seq = st.integers(0, 2**64 - 1)
    stamp = st.floats(-1e9, 1e9, allow_nan=False)
    finite = st.floats(-1e6, 1e6, allow_nan=False)

    def values(n: int) -> st.SearchStrategy[np.ndarray]:
        return st.lists(finite, min_size=n, max_size=n).map(np.array)

    drone = st.builds(
        lambda i, s, v, t: Message(Kind.DRONE, i, i, s, v, t),
        st.integers(1, N), seq, values(PHI + 3), stamp,
    )  # fmt: skip
    leader = st.builds(
        lambda s, v, t: Message(Kind.LEADER, 0, 0, s, v, t), seq, values(PHI + 3), stamp
    )
    state = st.builds(
        lambda i, s, v, t: Message(Kind.STATE, PLANT_ID, i, s, v, t),
        st.integers(1, N), seq, values(6), stamp,
    )  # fmt: skip
    control = st.builds(
        lambda i, s, v, t: Message(Kind.CONTROL, i, i, s, v, t),
        st.integers(1, N), seq, values(3), stamp,
    )  # fmt: skip
    sensed = st.builds(
        lambda i, s, ids, p, t: sensed_message(
            i, s, np.array(sorted(set(ids) - {i}), dtype=float),
            np.resize(p, (len(set(ids) - {i}), 3)), np.resize(p[::-1], (len(set(ids) - {i}), 3)), t,
        ),
        st.integers(1, N), seq, st.lists(st.integers(1, N), max_size=N), values(3), stamp,
    )  # fmt: skip
    return st.one_of(drone, leader, state, control, sensed)


@settings(deadline=None)
@given(_messages())
def test_encode_is_the_codecs_bytes(msg: Message) -> None:
    want = _codec().encode(msg)
    buf = np.zeros(len(want) + 64, np.uint8)
    values = np.ascontiguousarray(msg.values, dtype=float)
    n = wire.encode(
        buf, MAC, int(msg.kind), msg.sender, msg.subject,
        np.uint64(SESSION), np.int64(np.uint64(msg.seq).astype(np.int64)), msg.stamp, values,
        np.zeros(1),
    )  # fmt: skip
    assert bytes(buf[:n]) == want
    r, head, got = _compiled_decode(want)
    assert r == 0
    assert head[0] == msg.kind and head[1] == msg.sender and head[2] == msg.subject
    assert int(np.int64(head[4]).astype(np.uint64)) == msg.seq
    np.testing.assert_array_equal(got[: msg.values.size], msg.values)


def _forge(data: bytes, where: int, byte: int, cut: int, resign: bool, drop: int) -> bytes:
    """A message changed: one byte set, cut short or lengthened, optionally re-signed."""
    b = bytearray(data)
    if where < len(b):
        b[where] = byte
    b = b[: max(0, len(b) - drop)] if drop else b + bytes(cut)
    if resign and len(b) > 32:
        body = bytes(b[:-32])
        b = bytearray(body + hmac.digest(KEY, body, "sha256"))
    return bytes(b)


@settings(deadline=None)
@given(
    _messages(),
    st.integers(0, 120),
    st.integers(0, 255),
    st.integers(0, 3),
    st.booleans(),
    st.integers(0, 40),
)
def test_decode_gives_the_codecs_verdict(
    msg: Message, where: int, byte: int, cut: int, resign: bool, drop: int
) -> None:
    data = _forge(_codec().encode(msg), where, byte, cut, resign, drop)
    want = _python_reason(data)
    r, head, _ = _compiled_decode(data)
    assert (None if r == 0 else wire.REASONS[r - 1]) == want
    if len(data) >= HEADER.size:
        assert head[1] == HEADER.unpack_from(data)[3]  # the sender it claims


def test_non_finite_and_foreign_session() -> None:
    codec = _codec()
    bad = Message(Kind.STATE, PLANT_ID, 1, 3, np.array([0, 0, np.nan, 0, 0, 0.0]))
    body = HEADER.pack(b"FFLY", 1, 3, PLANT_ID, 1, 6, SESSION, 3, 0.0) + bad.values.tobytes()
    data = body + hmac.digest(KEY, body, "sha256")
    assert (
        _compiled_decode(data)[0] == wire.NON_FINITE == 1 + MessageError.REASONS.index("non-finite")
    )
    other = Codec(KEY, SESSION ^ 1, N, PHI).encode(
        bad.__class__(Kind.CONTROL, 2, 2, 1, np.zeros(3))
    )
    assert _compiled_decode(other)[0] == wire.SESSION
    assert _python_reason(other) == "session"
    assert codec.decode(codec.encode(Message(Kind.CONTROL, 2, 2, 1, np.zeros(3)))).seq == 1
