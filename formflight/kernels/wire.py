"""The swarm's wire format compiled: encoding, the HMAC tag and the strict decoding checks of
``runtime.messages.Codec``, on bytes in numpy arrays, for a node's compiled period
(:mod:`.lean`).

The HMAC-SHA256 is OpenSSL's (``libcrypto``, the library Python's own :mod:`hmac` calls),
linked by name into the compiled code once :func:`load` has made its symbols visible, and
the tag is compared with OpenSSL's constant-time ``CRYPTO_memcmp``; nothing cryptographic
is written here. The layout and the order of the checks are the message layer's (its
module docstring); :data:`REASONS` is ``MessageError.REASONS`` in the same order, so a
compiled refusal ``r`` (1-based; 0 accepts) is ``REASONS[r - 1]``. ``tests/test_wire.py``
holds every byte encoded and every verdict against the Python codec.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from typing import Any

import numba as nb
import numpy as np
from numba import types

_jit = nb.njit(cache=True, nogil=True)

#: The refusals, in ``runtime.messages.MessageError.REASONS`` order (1-based codes).
REASONS = (
    "truncated",
    "magic",
    "version",
    "length",
    "tag",
    "kind",
    "count",
    "session",
    "sender",
    "non-finite",
    "content",
    "not-neighbour",
    "replay",
    "too-old",
    "future",
)
(
    TRUNCATED, MAGIC, VERSION, LENGTH, TAG, KIND, COUNT, SESSION, SENDER, NON_FINITE, CONTENT,
    NOT_NEIGHBOUR, REPLAY, TOO_OLD, FUTURE,
) = range(1, len(REASONS) + 1)  # fmt: skip

HEADER_SIZE = 36
TAG_SIZE = 32
#: ``b"FFLY"`` and the version the layout is of.
_MAGIC = np.frombuffer(b"FFLY", np.uint8)
_VERSION = 1
PLANT_ID = 0xFFFF
STATE, SENSED, LEADER = 3, 5, 2
SENSED_STRIDE = 7
#: The values' offset in a message, and where each header field is.
VALUES_AT = HEADER_SIZE

_vp, _i32, _up = types.voidptr, types.int32, types.uintp
_ip = types.intp
_EVP_SHA256: Any = types.ExternalFunction("EVP_sha256", _vp())
_CTX_NEW: Any = types.ExternalFunction("HMAC_CTX_new", _ip())
_CTX_FREE: Any = types.ExternalFunction("HMAC_CTX_free", types.void(_ip))
_INIT: Any = types.ExternalFunction("HMAC_Init_ex", _i32(_ip, _vp, _i32, _vp, _vp))
_UPDATE: Any = types.ExternalFunction("HMAC_Update", _i32(_ip, _vp, _up))
_FINAL: Any = types.ExternalFunction("HMAC_Final", _i32(_ip, _vp, _vp))
_MEMCMP: Any = types.ExternalFunction("CRYPTO_memcmp", _i32(_vp, _vp, _up))
#: OpenSSL's symbols the compiled code calls.
SYMBOLS = (
    "EVP_sha256", "HMAC_CTX_new", "HMAC_CTX_free", "HMAC_Init_ex", "HMAC_Update",
    "HMAC_Final", "CRYPTO_memcmp",
)  # fmt: skip

_LOADED: list[str] = []


def load() -> str | None:
    """Make OpenSSL's HMAC functions (:data:`SYMBOLS`) visible to the compiled code;
    ``None`` when done, else why it cannot be (no shared ``libcrypto`` here: a Python
    built with OpenSSL linked in statically). Call before the first compiled call."""
    if _LOADED:
        return None
    import llvmlite.binding as llvm

    name = ctypes.util.find_library("crypto")
    if name is None:
        return "no shared libcrypto (OpenSSL) found"
    try:
        lib = ctypes.CDLL(name)
        for symbol in SYMBOLS:
            getattr(lib, symbol)
        llvm.load_library_permanently(name)
    except (OSError, AttributeError, RuntimeError) as exc:
        return f"{name}: {exc}"
    _LOADED.append(name)
    return None


@_jit
def _u(buf: np.ndarray, at: int, size: int) -> int:
    """The little-endian unsigned number of ``size`` bytes at ``at``."""
    v = 0
    for i in range(size - 1, -1, -1):
        v = (v << 8) | int(buf[at + i])
    return v


@_jit
def _put_u(buf: np.ndarray, at: int, size: int, v: int) -> None:
    for i in range(size):
        buf[at + i] = (v >> (8 * i)) & 0xFF


@_jit
def mac_new(key: np.ndarray) -> int:
    """A keyed HMAC-SHA256 context (OpenSSL's ``HMAC_CTX``) for ``key`` (uint8): the
    key's pads are hashed once, not per message (as ``Codec``'s copied ``hmac`` state).
    Free it with :func:`mac_free`."""
    ctx = _CTX_NEW()
    if ctx != 0 and _INIT(ctx, key.ctypes.data, key.size, _EVP_SHA256(), 0) != 1:
        _CTX_FREE(ctx)
        return 0
    return ctx


@_jit
def mac_free(ctx: int) -> None:
    _CTX_FREE(ctx)


@_jit
def tag(ctx: int, buf: np.ndarray, n: int, out: np.ndarray) -> None:
    """HMAC-SHA256 under ``ctx``'s key (:func:`mac_new`) of ``buf[:n]`` into ``out[:32]``."""
    _INIT(ctx, 0, 0, 0, 0)  # the key and digest of the context's first initialisation
    _UPDATE(ctx, buf.ctypes.data, n)
    _FINAL(ctx, out.ctypes.data, 0)


@_jit
def encode(
    buf: np.ndarray,
    ctx: int,
    kind: int,
    sender: int,
    subject: int,
    session: np.uint64,
    seq: int,
    stamp: float,
    values: np.ndarray,
    f8: np.ndarray,
) -> int:
    """The message into ``buf`` (uint8, long enough), tagged under ``ctx``
    (:func:`mac_new`); its length. ``f8``: a float64 (1,)
    whose bytes are ``f8.view(uint8)``, the last argument's (a scratch for the stamp and
    the values)."""
    u8 = f8.view(np.uint8)
    return _encode(buf, ctx, kind, sender, subject, session, seq, stamp, values, f8, u8)


@_jit
def _encode(
    buf: np.ndarray,
    ctx: int,
    kind: int,
    sender: int,
    subject: int,
    session: np.uint64,
    seq: int,
    stamp: float,
    values: np.ndarray,
    f8: np.ndarray,
    f8u: np.ndarray,
) -> int:
    for i in range(4):
        buf[i] = _MAGIC[i]
    buf[4] = _VERSION
    buf[5] = kind
    _put_u(buf, 6, 2, sender)
    _put_u(buf, 8, 2, subject)
    count = values.size
    _put_u(buf, 10, 2, count)
    s = np.uint64(session)
    for i in range(8):
        buf[12 + i] = np.uint8((s >> np.uint64(8 * i)) & np.uint64(0xFF))
    _put_u(buf, 20, 8, seq)
    f8[0] = stamp
    buf[28:36] = f8u
    at = VALUES_AT
    for j in range(count):
        f8[0] = values[j]
        buf[at : at + 8] = f8u
        at += 8
    tag(ctx, buf, at, buf[at:])
    return at + TAG_SIZE


@_jit
def decode(
    buf: np.ndarray,
    n: int,
    ctx: int,
    session: np.uint64,
    n_drones: int,
    phi: int,
    mac: np.ndarray,
    head: np.ndarray,
    values: np.ndarray,
    f8: np.ndarray,
) -> int:
    """Check the message ``buf[:n]`` as ``Codec.decode`` does, in its order (the tag
    under ``ctx``, :func:`mac_new`); 0 if it is
    valid, else the 1-based code of the first refusal (:data:`REASONS`). ``mac`` (32,)
    uint8 scratch. ``head`` (6,) int64 gets what could be read: kind, sender, subject,
    count, seq (negative when it does not fit in 63 bits: beyond any clock), and -1 for
    what could not; ``values`` (float64, as long as the largest count accepted) the
    values, copied out of the message (``head[3]`` of them); ``f8`` a float64 (1,) scratch."""
    head[:] = -1
    if n >= HEADER_SIZE:
        head[0], head[1], head[2] = buf[5], _u(buf, 6, 2), _u(buf, 8, 2)
        head[3] = _u(buf, 10, 2)
        head[4] = _u(buf, 20, 8)  # wraps negative above 2**63 - 1
    if n < HEADER_SIZE + TAG_SIZE:
        return TRUNCATED
    count = head[3]
    for i in range(4):
        if buf[i] != _MAGIC[i]:
            return MAGIC
    if buf[4] != _VERSION:
        return VERSION
    kind = int(buf[5])
    if kind < 1 or kind > 5:
        return KIND
    if kind == SENSED:
        limit = max(0, min(n_drones - 1, 1000))
        if count % SENSED_STRIDE != 0 or count // SENSED_STRIDE > limit:
            return COUNT
    elif count != (6 if kind == STATE else 3 if kind == 4 else phi + 3):
        return COUNT
    body = HEADER_SIZE + 8 * count
    if n != body + TAG_SIZE:
        return LENGTH
    tag(ctx, buf, body, mac)
    if _MEMCMP(mac.ctypes.data, buf[body:].ctypes.data, TAG_SIZE) != 0:
        return TAG
    s = np.uint64(0)
    for i in range(7, -1, -1):
        s = (s << np.uint64(8)) | np.uint64(buf[12 + i])
    if s != np.uint64(session):
        return SESSION
    sender, subject = head[1], head[2]
    if kind == LEADER:
        ok = sender == 0 and subject == 0
    elif kind == STATE or kind == SENSED:
        ok = sender == PLANT_ID and 1 <= subject <= n_drones
    else:
        ok = 1 <= sender <= n_drones and subject == sender
    if not ok:
        return SENDER
    vu = values.view(np.uint8)
    vu[: 8 * count] = buf[HEADER_SIZE:body]
    f8.view(np.uint8)[:] = buf[28:36]
    if not np.isfinite(f8[0]):
        return NON_FINITE
    for j in range(count):
        if not np.isfinite(values[j]):
            return NON_FINITE
    if kind == SENSED:
        last = 0.0
        for j in range(0, count, SENSED_STRIDE):
            d = values[j]
            if d < 1 or d > n_drones or d != np.floor(d) or d <= last or d == subject:
                return CONTENT
            last = d
    return 0


@_jit
def stamp_of(buf: np.ndarray, f8: np.ndarray) -> float:
    """The sender's stamp (s) of a message that :func:`decode` accepted (``f8``: a
    float64 (1,) scratch)."""
    f8.view(np.uint8)[:] = buf[28:36]
    return f8[0]
