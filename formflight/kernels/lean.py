"""A drone process's period compiled whole (``runtime.lean``): wait for its tick, take in
its datagrams (the message layer's checks and gate), read what it heard, run the law
(:func:`.drone.drone_step`), log the tick and send its messages: the work
``runtime.nodes.DroneNode`` and ``runtime.loops.drone_loop`` do in Python, here in one
call a period with no allocation and no Python object.

The system calls (``clock_nanosleep``, ``ppoll``, ``recv``, ``sendto``, ``write``) are the
C library's, linked by name (:mod:`.lean_io`); the HMAC is OpenSSL's (:mod:`.wire`). What a
period returns is a set of :data:`FLAGS` bits; the Python side handles the rare ones (a
gain refresh, a refused message to log, a link that fell silent, a signal) and calls
again.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numba as nb
import numpy as np

from ._args import DroneRows, LawRows, Neighbours
from .drone import drone_step
from .lean_io import (
    _CLOCK_NANOSLEEP,
    _CLOCK_REALTIME,
    _EAGAIN,
    _EINTR,
    _ERRNO,
    _MSG_DONTWAIT,
    _POLLIN,
    _PPOLL,
    _RECV,
    _SENDTO,
    _TIMER_ABSTIME,
    _set_ts,
    _write_all,
    now,
)
from .swarm import _moved
from .wire import (
    FUTURE,
    NOT_NEIGHBOUR,
    REPLAY,
    TOO_OLD,
    decode,
    encode,
    stamp_of,
)

Arr = Any
_jit = nb.njit(cache=True, nogil=True)


#: Bits of what :func:`period` did or needs.
NO_STATE = 1  # no state message at all: nothing was done (the Python node's tick too)
INTERRUPTED = 2  # a signal came while waiting: call again with ``mode = RESUME``
NEED_MODEL = 4  # the gains moved (or the period changed): refresh, then ``mode = ACT``
STALE_CHANGED = 8  # a link fell silent or was heard again (``stale`` against ``stale_was``)
ACTED = 16  # the tick was logged and its messages sent
REJECTED = 32  # refused messages wait in ``rejections`` (``counts[REJECTIONS]`` of them)
RECEIPTS_FULL = 64  # the receipts buffer is half full: drain it
LOG_FAILED = 128  # the tick record could not be written (``counts[LOG_ERRNO]``)
FLAGS = (
    "NO_STATE", "INTERRUPTED", "NEED_MODEL", "STALE_CHANGED", "ACTED", "REJECTED",
    "RECEIPTS_FULL", "LOG_FAILED",
)  # fmt: skip

#: ``mode`` of :func:`period`.
FRESH, RESUME, ACT = 0, 1, 2

#: ``counts`` slots: receipts and refusals held, refusals beyond them, datagrams of keys
#: not subscribed, failed sends, the errno of a failed log write, waits for the state,
#: receipts beyond ``rcpt_i``'s rows (their link statistics lost).
RECEIPTS, REJECTIONS, LOST, FOREIGN, SEND_ERRORS, LOG_ERRNO, WAITS, RECEIPTS_LOST = range(8)
#: ``conf`` slots (int64): the socket, the swarm, the drone, its gate, its log; then
#: :func:`run`'s schedule: the next tick, the last one flown (-1: none), the tick now
#: being flown and its periods since the last; the HMAC context (``wire.mac_new``).
(
    FD, N_DRONES, PHI, INDEX, FLOOR, STALE_AFTER, N_NEIGHBOURS, HEARS_LEADER, LOG_FD, NEXT,
    LAST_TICK, CURRENT, ELAPSED, MAC,
) = range(14)  # fmt: skip
#: ``timing`` slots (float64): the run's ``t_0`` (s), the period (s), the gate's window
#: (ticks), the gain tolerance, ``a_i0``, the drone's phase in a period, the period the
#: model is discretised for (s), the wait for the state (phase).
EPOCH, DT, MAX_AGE, MAX_AHEAD, TOL, LEADER_WEIGHT, PHASE, MODEL_DT, STATE_WAIT = range(9)
#: ``view`` slots after the neighbours' used seqs: the leader's, the state's.
#: ``clock`` slots (float64): start of the tick, its target, its deadline.
START, TARGET, DEADLINE = range(3)
#: ``rej_i`` columns: reason, kind, claimed sender (-1: none), subject, count, seq, bytes,
#: the source's last seq, the floor; ``rej_f``: arrival (s), the receiver's tick then.
REJ_COLUMNS = 9
#: Bytes of a refused datagram kept for its message (the Python codec reads them again).
RAW_KEPT = 2048
#: The tick record's fields, in ``runtime.records.drone_dtype`` order (their offsets).
RECORD_FIELDS = (
    "tick", "wall", "late", "busy", "elapsed", "state_seq", "nb_seq", "leader_seq", "stale",
    "refreshed", "sent", "alpha", "phat", "u", "p", "v",
)  # fmt: skip


class Wire(NamedTuple):
    """One lean drone's fixed data and buffers (every array allocated once)."""

    session: Arr  # (1,) uint64
    conf: Arr  # (14,) int64, the ``conf`` slots
    timing: Arr  # (9,) float64, the ``timing`` slots
    keys: Arr  # (NK, 256) uint8 the subscribed keys; key_len (NK,) their lengths
    key_len: Arr
    src: Arr  # (S, 3) int64 kind, sender, subject of each source (neighbours, leader, state)
    last: Arr  # (S,) int64 last seq accepted (-1: none)
    ring_seq: Arr  # (S, H) int64 the accepted messages' seqs (-1: empty)
    ring_val: Arr  # (S, H, C) float64 their values
    ring_head: Arr  # (S,) int64 next slot
    rcpt_i: Arr  # (R, 4) int64 kind, sender, subject, seq of each accepted message
    rcpt_f: Arr  # (R, 2) float64 its stamp and arrival
    rej_i: Arr  # (Q, REJ_COLUMNS) int64 the refused messages
    rej_f: Arr  # (Q, 2) float64
    rej_raw: Arr  # (Q, RAW_KEPT) uint8
    counts: Arr  # (8,) int64, the ``counts`` slots
    lost_by: Arr  # (len(REASONS) + 1,) int64 refusals beyond ``rej_i``'s rows, by code
    control_to: Arr  # (A, 16) uint8 sockaddr_in of the control key's subscribers
    drone_to: Arr  # (B, 16) uint8 of the drone key's
    control_head: Arr  # (1 + n,) uint8 a datagram's head: the key's length, the key
    drone_head: Arr
    used: Arr  # (n_nb + 2,) int64 seqs used: neighbours', the leader's, the state's
    stale: Arr  # (n_nb + 1,) bool the links silent this tick; stale_was: the last tick's
    stale_was: Arr
    clock: Arr  # (3,) float64 start, target, deadline of this tick
    model_alpha: Arr  # (1, phi) the alpha the gains were formed at
    rec: Arr  # (itemsize,) uint8 the tick record; off (16,) int64 its fields' offsets
    off: Arr
    buf: Arr  # (65536,) uint8 a datagram in; out (2048,) uint8 one out
    out: Arr
    mac: Arr  # (32,) uint8
    head: Arr  # (6,) int64
    values: Arr  # (7000,) float64 a decoded message's values; msg (phi + 3,) one out
    msg: Arr
    stop: Arr  # (1,) int64 set to 1 to stop (``runtime.loops.StopFlag.cells``): :func:`run`
    f8: Arr  # (1,) float64 scratch; ts (2,) int64 a timespec; pfd (2,) int32 a pollfd
    ts: Arr
    pfd: Arr


class Law(NamedTuple):
    """The arrays of ``runtime.compiled_tick.CompiledTick`` (one drone's law)."""

    Phi: Arr
    Gam: Arr
    K: Arr
    rows: DroneRows
    graph: Neighbours
    alpha0: Arr
    p0: Arr
    law: LawRows
    u: Arr
    ia: Arr
    ip: Arr
    scratch: Arr


@_jit
def _latest(w: Wire, s: int, tick: int) -> int:
    """Slot of the newest message of source ``s`` with ``seq <= tick``; -1: none."""
    best, at = -1, -1
    for h in range(w.ring_seq.shape[1]):
        q = w.ring_seq[s, h]
        if 0 <= q <= tick and q > best:
            best, at = q, h
    return at


@_jit
def _has(w: Wire, s: int, seq: int) -> bool:
    for h in range(w.ring_seq.shape[1]):
        if w.ring_seq[s, h] == seq:
            return True
    return False


@_jit
def _refuse(w: Wire, reason: int, start: int, n: int, at: float, tick: float, s: int) -> None:
    c = w.counts
    q = c[REJECTIONS]
    if q >= w.rej_i.shape[0]:
        c[LOST] += 1
        w.lost_by[reason] += 1
        return
    r, h = w.rej_i[q], w.head
    r[0], r[1], r[2], r[3], r[4], r[5] = reason, h[0], h[1], h[2], h[3], h[4]
    r[6], r[7], r[8] = n, -1 if s < 0 else w.last[s], w.conf[FLOOR]
    w.rej_f[q, 0], w.rej_f[q, 1] = at, tick
    kept = min(n, w.rej_raw.shape[1])
    w.rej_raw[q, :kept] = w.buf[start : start + kept]
    c[REJECTIONS] = q + 1


@_jit
def _deliver(w: Wire, start: int, n: int) -> None:
    """The message ``buf[start:start + n]`` through the codec's checks and the gate: into
    its source's ring (and the receipts) if accepted, else into the refusals."""
    cf, tm = w.conf, w.timing
    at = now(w.ts)
    tick = (at - tm[EPOCH]) / tm[DT]
    data = w.buf[start:]
    reason = decode(
        data, n, cf[MAC], w.session[0], cf[N_DRONES], cf[PHI], w.mac, w.head, w.values, w.f8
    )
    if reason != 0:
        _refuse(w, reason, start, n, at, tick, -1)
        return
    h = w.head
    s = -1
    for i in range(w.src.shape[0]):
        if w.src[i, 0] == h[0] and w.src[i, 1] == h[1] and w.src[i, 2] == h[2]:
            s = i
            break
    seq = h[4]
    if s < 0:
        reason = NOT_NEIGHBOUR
    elif seq >= 0 and w.last[s] >= 0 and seq <= w.last[s]:
        reason = REPLAY
    elif seq >= 0 and seq < cf[FLOOR]:
        reason = TOO_OLD
    elif seq >= 0 and seq < tick - tm[MAX_AGE]:
        reason = TOO_OLD
    elif seq < 0 or seq > tick + tm[MAX_AHEAD]:
        reason = FUTURE
    if reason != 0:
        _refuse(w, reason, start, n, at, tick, s)
        return
    w.last[s] = seq
    slot = w.ring_head[s]
    w.ring_seq[s, slot] = seq
    w.ring_val[s, slot, : h[3]] = w.values[: h[3]]
    w.ring_head[s] = (slot + 1) % w.ring_seq.shape[1]
    r = w.counts[RECEIPTS]
    if r >= w.rcpt_i.shape[0]:
        w.counts[RECEIPTS_LOST] += 1
    else:
        w.rcpt_i[r, 0], w.rcpt_i[r, 1], w.rcpt_i[r, 2], w.rcpt_i[r, 3] = h[0], h[1], h[2], seq
        w.rcpt_f[r, 0], w.rcpt_f[r, 1] = stamp_of(data, w.f8), at
        w.counts[RECEIPTS] = r + 1


@_jit
def pump(w: Wire) -> int:
    """Every datagram waiting on the socket taken in (``DatagramTransport.pump``: a key
    not subscribed is counted in ``counts[FOREIGN]`` and dropped); how many were messages."""
    fd, buf, got, errors = w.conf[FD], w.buf, 0, 0
    while True:
        n = _RECV(fd, buf.ctypes.data, buf.size, _MSG_DONTWAIT)
        if n < 0:
            e = _ERRNO()[0]
            errors += 1
            if e == _EAGAIN or e == _EINTR or errors > 64:
                return got
            continue  # an error the kernel queued (a peer's port closed): nothing to read
        if n == 0:
            w.counts[FOREIGN] += 1
            continue
        kl = int(buf[0])
        match = -1
        if 1 + kl <= n:
            for i in range(w.keys.shape[0]):
                if w.key_len[i] == kl:
                    same = True
                    for b in range(kl):
                        if w.keys[i, b] != buf[1 + b]:
                            same = False
                            break
                    if same:
                        match = i
                        break
        if match < 0:
            w.counts[FOREIGN] += 1
            continue
        _deliver(w, 1 + kl, n - 1 - kl)
        got += 1


@_jit
def _wait_state(w: Wire, k: int) -> bool:
    """Take in datagrams until the state message of tick ``k`` is in or the deadline has
    passed (``Inbox.wait_for``); False if a signal interrupted the wait."""
    state = w.src.shape[0] - 1
    pump(w)
    while not _has(w, state, k):
        left = w.clock[DEADLINE] - now(w.ts)
        if left <= 0:
            break
        _set_ts(w.ts, left)
        w.pfd[0], w.pfd[1] = w.conf[FD], _POLLIN
        r = _PPOLL(w.pfd.ctypes.data, 1, w.ts.ctypes.data, 0)
        w.counts[WAITS] += 1
        if r < 0:
            if _ERRNO()[0] == _EINTR:
                return False
            break  # the socket cannot be waited on: tick with what is in
        if r > 0:
            pump(w)
    return True


@_jit
def _put(w: Wire, field: int, at: int, v: float) -> None:
    w.f8[0] = v
    o = w.off[field] + 8 * at
    w.rec[o : o + 8] = w.f8.view(np.uint8)


@_jit
def _put_int(w: Wire, field: int, at: int, v: int) -> None:
    o = w.off[field] + 8 * at
    for b in range(8):
        w.rec[o + b] = (v >> (8 * b)) & 0xFF


@_jit
def _take(w: Wire, L: Law, k: int) -> int:
    """The tick's inputs (after the state is in): the view, the law's rows, its flags."""
    cf, tm, view = w.conf, w.timing, w.used
    nb_, state = cf[N_NEIGHBOURS], w.src.shape[0] - 1
    rows, phi = L.rows, cf[PHI]
    at = _latest(w, state, k)  # the state the wait found, before what came since
    view[nb_ + 1] = w.ring_seq[state, at]
    for j in range(3):
        rows.p[0, j] = w.ring_val[state, at, j]
        rows.v[0, j] = w.ring_val[state, at, 3 + j]
    pump(w)
    flags = 0
    for r in range(nb_ + 1):
        if r == nb_ and cf[HEARS_LEADER] == 0:
            view[r] = -1
            w.stale[r] = False
            continue
        at = _latest(w, r, k)
        view[r] = -1 if at < 0 else w.ring_seq[r, at]
        w.stale[r] = k - (cf[FLOOR] if at < 0 else view[r]) > cf[STALE_AFTER]
        if r < nb_:
            if at < 0:
                rows.alpha[1 + r] = rows.alpha[0]
                rows.zeta[1 + r, 0] = rows.zeta[0, 0]
            else:
                rows.alpha[1 + r] = w.ring_val[r, at, :phi]
                rows.zeta[1 + r, 0] = w.ring_val[r, at, phi : phi + 3]
        elif at < 0:
            L.graph.lead_w[0] = 0.0
        else:
            L.graph.lead_w[0] = tm[LEADER_WEIGHT]
            L.alpha0[:] = w.ring_val[r, at, :phi]
            L.p0[:] = w.ring_val[r, at, phi : phi + 3]
        if w.stale[r] != w.stale_was[r]:
            flags |= STALE_CHANGED
    if cf[HEARS_LEADER] == 0:
        L.graph.lead_w[0] = 0.0
    if _moved(rows.alpha, w.model_alpha, 0, tm[TOL]):
        flags |= NEED_MODEL
    return flags


@_jit
def _act(w: Wire, L: Law, k: int, elapsed: int, dt: float, refreshed: bool) -> int:
    """The law over ``dt``, the record written, the control and drone messages sent."""
    cf, view, rows = w.conf, w.used, L.rows
    nb_, phi = cf[N_NEIGHBOURS], cf[PHI]
    start = w.clock[START]
    _put_int(w, 0, 0, k)
    _put(w, 1, 0, start)
    _put(w, 2, 0, start - w.clock[TARGET])
    _put_int(w, 4, 0, elapsed)
    _put_int(w, 5, 0, view[nb_ + 1])
    for r in range(nb_):
        _put_int(w, 6, r, view[r])
    _put_int(w, 7, 0, view[nb_])
    for r in range(nb_ + 1):
        w.rec[w.off[8] + r] = 1 if w.stale[r] else 0
        w.stale_was[r] = w.stale[r]
    w.rec[w.off[9]] = 1 if refreshed else 0
    w.rec[w.off[10]] = 1  # SENT_NEXT: with no [network] rules every message goes out
    for j in range(phi):
        _put(w, 11, j, rows.alpha[0, j])
    for j in range(3):
        _put(w, 12, j, rows.zeta[0, 0, j])
        _put(w, 14, j, rows.p[0, j])
        _put(w, 15, j, rows.v[0, j])
    drone_step(
        L.Phi, L.Gam, L.K, rows, L.graph, L.alpha0, L.p0, L.law, dt, L.u, L.ia, L.ip, L.scratch
    )
    for j in range(3):
        _put(w, 13, j, L.u[0, j])
    _put(w, 3, 0, now(w.ts) - start)
    flags = ACTED
    # log first: a tick that was logged may not have been sent
    if not _write_all(cf[LOG_FD], w.rec):
        w.counts[LOG_ERRNO] = _ERRNO()[0]
        return flags | LOG_FAILED
    t = now(w.ts)
    _send(w, w.control_head, w.control_to, 4, k, t, L.u[0])
    w.msg[:phi] = rows.alpha[0]
    w.msg[phi:] = rows.zeta[0, 0]
    _send(w, w.drone_head, w.drone_to, 1, k + 1, t, w.msg)
    return flags


@_jit
def _send(w: Wire, head: Arr, to: Arr, kind: int, seq: int, t: float, values: Arr) -> None:
    """The message (``DatagramTransport.publish``: ``head`` then the encoded message) to
    every address of ``to``."""
    me, h = w.conf[INDEX], head.size
    w.out[:h] = head
    n = h + encode(w.out[h:], w.conf[MAC], kind, me, me, w.session[0], seq, t, values, w.f8)
    for a in range(to.shape[0]):
        if _SENDTO(w.conf[FD], w.out.ctypes.data, n, 0, to[a].ctypes.data, 16) < 0:
            w.counts[SEND_ERRORS] += 1


@_jit
def period(
    w: Wire, L: Law, mode: int, k: int, elapsed: int, dt: float, model_ok: bool,
    refreshed: bool,
) -> int:  # fmt: skip
    """Tick ``k`` of the drone, from ``mode``: :data:`FRESH` sleeps until
    ``clock[TARGET]``, waits for the state (until ``clock[DEADLINE]``), reads the inbox and
    acts unless the gains moved or ``model_ok`` is false (the period ``dt`` of ``elapsed``
    ticks is not the model's); :data:`RESUME` goes on waiting after a signal; :data:`ACT`
    acts on the inputs read (after the Python side refreshed the model). The bits of
    :data:`FLAGS` say what happened."""
    if mode == FRESH:
        w.clock[START] = -1.0  # not started: a signal in the sleep means FRESH again
        _set_ts(w.ts, w.clock[TARGET])
        rc = _CLOCK_NANOSLEEP(_CLOCK_REALTIME, _TIMER_ABSTIME, w.ts.ctypes.data, 0)
        if rc == _EINTR:
            return INTERRUPTED  # (any other error: a target it cannot sleep to, now)
        w.clock[START] = now(w.ts)
    flags = 0
    if mode != ACT:
        if not _wait_state(w, k):
            return INTERRUPTED
        if _latest(w, w.src.shape[0] - 1, k) < 0:
            return NO_STATE | _held(w)
        flags = _take(w, L, k)
        if flags & NEED_MODEL or not model_ok:
            return flags | NEED_MODEL | _held(w)
    flags |= _act(w, L, k, elapsed, dt, refreshed)
    return flags | _held(w)


@_jit
def _held(w: Wire) -> int:
    """``REJECTED`` if refusals wait to be logged, ``RECEIPTS_FULL`` if the receipts
    buffer is half full."""
    flags = 0
    if w.counts[REJECTIONS] > 0 or w.counts[LOST] > 0:
        flags |= REJECTED
    if 2 * w.counts[RECEIPTS] >= w.rcpt_i.shape[0]:
        flags |= RECEIPTS_FULL
    return flags


@_jit
def run(w: Wire, L: Law, n_ticks: int, chunk: int) -> int:
    """``runtime.loops.drone_loop``'s schedule compiled: from tick ``conf[NEXT]``, at most
    ``chunk`` ticks up to ``n_ticks`` (a drone a whole period behind skips to the current
    tick, the next tick then spans the periods skipped). Returns the flags of the last
    period when the Python side is needed: a signal (``INTERRUPTED``, tick
    ``conf[CURRENT]`` not done), a gain refresh (``NEED_MODEL``: tick ``conf[CURRENT]``
    read, not acted), a link's silence, refusals to log, a full receipts buffer, a failed
    log; else after ``chunk`` ticks, the last, or once ``stop[0]`` is set (by another
    thread: the call holds no lock). ``conf[NEXT]`` is then the tick to fly next."""
    cf, tm, clock = w.conf, w.timing, w.clock
    k, done, flags = int(cf[NEXT]), 0, 0
    dt, epoch, phase = tm[DT], tm[EPOCH], tm[PHASE]
    while k <= n_ticks and done < chunk and w.stop[0] == 0:
        late = int(np.floor((now(w.ts) - epoch) / dt - phase))
        k = max(k, min(late, n_ticks))
        clock[TARGET] = epoch + (k + phase) * dt
        clock[DEADLINE] = epoch + (k + tm[STATE_WAIT]) * dt
        elapsed = 1 if cf[LAST_TICK] < 0 else k - cf[LAST_TICK]
        step = elapsed * dt
        cf[CURRENT], cf[ELAPSED], cf[NEXT] = k, elapsed, k
        flags = period(w, L, FRESH, k, elapsed, step, step == tm[MODEL_DT], False)
        if flags & INTERRUPTED:
            return flags
        done += 1
        if flags & NO_STATE:
            k += 1
            if flags & (RECEIPTS_FULL | REJECTED):
                cf[NEXT] = k
                return flags
            continue
        cf[LAST_TICK] = k
        if flags & NEED_MODEL:
            return flags
        k += 1
        cf[NEXT] = k
        if flags & (STALE_CHANGED | RECEIPTS_FULL | LOG_FAILED | REJECTED):
            return flags
    cf[NEXT] = k
    return flags
