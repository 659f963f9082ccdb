"""The C library's calls a compiled drone period makes (:mod:`.lean`), linked by name:
the wall clock, sleeping to an instant, waiting on a socket, datagrams in and out, a
record appended to a file, ``errno``."""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np
from numba import types

Arr = Any
_jit = nb.njit(cache=True, nogil=True)

_i32, _ip, _vp, _up = types.int32, types.intp, types.voidptr, types.uintp
_RECV: Any = types.ExternalFunction("recv", _ip(_i32, _vp, _up, _i32))
_SENDTO: Any = types.ExternalFunction("sendto", _ip(_i32, _vp, _up, _i32, _vp, _i32))
_PPOLL: Any = types.ExternalFunction("ppoll", _i32(_vp, _up, _vp, _vp))
_CLOCK_GETTIME: Any = types.ExternalFunction("clock_gettime", _i32(_i32, _vp))
_CLOCK_NANOSLEEP: Any = types.ExternalFunction("clock_nanosleep", _i32(_i32, _i32, _vp, _vp))
_WRITE: Any = types.ExternalFunction("write", _ip(_i32, _vp, _up))
_ERRNO: Any = types.ExternalFunction("__errno_location", types.CPointer(_i32)())
_CLOCK_REALTIME, _TIMER_ABSTIME, _MSG_DONTWAIT, _POLLIN = 0, 1, 0x40, 1
_EAGAIN, _EINTR = 11, 4


@_jit
def now(ts: Arr) -> float:
    """``time.time()``: the wall clock (s); ``ts`` (2,) int64 a timespec scratch."""
    _CLOCK_GETTIME(_CLOCK_REALTIME, ts.ctypes.data)
    return ts[0] + ts[1] * 1e-9


@_jit
def _set_ts(ts: Arr, s: float) -> None:
    """``s`` (seconds, >= 0) into the timespec ``ts``."""
    whole = np.floor(s)
    ts[0] = np.int64(whole)
    ts[1] = min(np.int64((s - whole) * 1e9), 999_999_999)


@_jit
def _write_all(fd: int, rec: Arr) -> bool:
    """``rec`` (uint8) appended to ``fd`` whole (a short write goes on from where it
    stopped, a signal's ``EINTR`` is retried); False on an error (``errno`` says which)."""
    done = 0
    while done < rec.size:
        n = _WRITE(fd, rec[done:].ctypes.data, rec.size - done)
        if n < 0:
            if _ERRNO()[0] == _EINTR:
                continue
            return False
        done += n
    return True
