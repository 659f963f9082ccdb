"""numpy's legacy ``RandomState`` (MT19937) inside compiled kernels, draw for draw.

RotorPy's gusts and motor noise draw from numpy's global legacy stream; a compiled plant
that draws the same numbers in the same order from the same state repeats those flights.
A stream is one row of ``key`` (M, 624) uint32 with its ``pos`` (M,), ``has_gauss`` (M,)
and ``gauss`` (M,): the fields of ``RandomState.get_state()``. :func:`uniform` is
``RandomState.uniform(low, high)``, :func:`normal` ``RandomState.normal(loc, scale)``
(the polar method with its cached second value), bit for bit (``tests/test_pairs.py``).
Rows are independent: disjoint rows may be drawn from in parallel threads. (numba's cache
of a caller in another module, ``quadrotor.fleet_advance``, does not see edits here: clear
``kernels/__pycache__/quadrotor.*`` after one.)
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ._args import Arr

_inline = nb.njit(cache=True, nogil=True, inline="always")

#: the generator's word count and shift (MT19937's N and M)
WORDS, SHIFT = 624, 397
_U = np.uint64
_MATRIX_A, _UPPER, _LOWER, _MASK = _U(0x9908B0DF), _U(0x80000000), _U(0x7FFFFFFF), _U(0xFFFFFFFF)
_B, _C = _U(0x9D2C5680), _U(0xEFC60000)
_ONE, _ZERO = _U(1), _U(0)


@_inline
def _mix(key: Arr, i: int, k: int, k1: int, km: int) -> None:
    y = (_U(key[i, k]) & _UPPER) | (_U(key[i, k1]) & _LOWER)
    mag = _MATRIX_A if (y & _ONE) != _ZERO else _ZERO
    key[i, k] = np.uint32(_U(key[i, km]) ^ (y >> _ONE) ^ mag)


@_inline
def _twist(key: Arr, i: int) -> None:
    """The next 624 words of row ``i`` (numpy's ``mt19937_gen``)."""
    for k in range(WORDS - SHIFT):
        _mix(key, i, k, k + 1, k + SHIFT)
    for k in range(WORDS - SHIFT, WORDS - 1):
        _mix(key, i, k, k + 1, k + SHIFT - WORDS)
    _mix(key, i, WORDS - 1, 0, SHIFT - 1)


@_inline
def next32(key: Arr, pos: Arr, i: int) -> np.uint64:
    """The next tempered 32-bit word of stream ``i`` (as an unsigned 64-bit value)."""
    if pos[i] >= WORDS:
        _twist(key, i)
        pos[i] = 0
    y = _U(key[i, pos[i]])
    pos[i] += 1
    y ^= y >> _U(11)
    y ^= (y << _U(7)) & _B
    y ^= (y << _U(15)) & _C
    y ^= y >> _U(18)
    return y & _MASK


@_inline
def double(key: Arr, pos: Arr, i: int) -> float:
    """``random_sample()``: 53 random bits in [0, 1)."""
    a = next32(key, pos, i) >> _U(5)
    b = next32(key, pos, i) >> _U(6)
    return (float(a) * 67108864.0 + float(b)) / 9007199254740992.0


@_inline
def uniform(key: Arr, pos: Arr, i: int, low: float, high: float) -> float:
    """``uniform(low, high)``."""
    return low + (high - low) * double(key, pos, i)


@_inline
def normal(
    key: Arr, pos: Arr, has_gauss: Arr, gauss: Arr, i: int, loc: float, scale: float
) -> float:
    """``normal(loc, scale)``: the polar method, keeping its second value for the next call."""
    if has_gauss[i]:
        g = gauss[i]
        has_gauss[i] = 0
        gauss[i] = 0.0
        return loc + scale * g
    while True:
        x1 = 2.0 * double(key, pos, i) - 1.0
        x2 = 2.0 * double(key, pos, i) - 1.0
        r2 = x1 * x1 + x2 * x2
        if r2 < 1.0 and r2 != 0.0:
            break
    f = np.sqrt(-2.0 * np.log(r2) / r2)
    gauss[i] = f * x1
    has_gauss[i] = 1
    return loc + scale * (f * x2)


def streams(seeds: np.ndarray) -> tuple[Arr, Arr, Arr, Arr]:
    """``(key (M, 624) uint32, pos (M,) int64, has_gauss (M,) int64, gauss (M,))``: the
    states of ``RandomState(seed)`` for each of ``seeds`` (M,)."""
    m = len(seeds)
    key = np.empty((m, WORDS), dtype=np.uint32)
    pos = np.empty(m, dtype=np.int64)
    has, gauss = np.zeros(m, dtype=np.int64), np.zeros(m)
    for j, seed in enumerate(seeds):
        _, key[j], pos[j], has[j], gauss[j] = np.random.RandomState(int(seed)).get_state()
    return key, pos, has, gauss


def state_of(key: Arr, pos: Arr, has_gauss: Arr, gauss: Arr, i: int) -> tuple:
    """Stream ``i`` as ``RandomState.set_state`` takes it."""
    return ("MT19937", key[i].copy(), int(pos[i]), int(has_gauss[i]), float(gauss[i]))
