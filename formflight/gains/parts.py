"""One batch of per-drone work outside a tick (the gains of a whole swarm, ``formflight
check``'s closed loops): its threads, whose count the caller gives (the command line takes
it from :func:`engines.threads.thread_count`, one floor up; the work of each drone is the
same in any thread, so the numbers do not depend on it), and its distinct drones
(:func:`distinct`: drones alike are worked on once)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor, wait
from typing import Any

import numpy as np

#: the fewest drones a thread is given (below it a thread costs more than it saves)
LEAST_PER_THREAD = 64


def cut(count: int, threads: int, least: int = LEAST_PER_THREAD) -> list[tuple[int, int]]:
    """``[lo, hi)`` near-equal ranges of ``0..count`` for ``threads`` threads, each of at
    least ``least`` items (one range when there are too few)."""
    parts = max(1, min(threads, count // max(least, 1)))
    cuts = [count * k // parts for k in range(parts + 1)]
    return list(zip(cuts[:-1], cuts[1:]))


def over_parts(
    work: Callable[[int, int], Any], count: int, threads: int, least: int = LEAST_PER_THREAD
) -> list[Any]:
    """``work(lo, hi)`` over :func:`cut`'s ranges, in up to ``threads`` threads (this one
    and helpers, for compiled or numpy work that releases the GIL); the results in order,
    an exception raised after every range has finished."""
    ranges = cut(count, threads, least)
    if len(ranges) == 1:
        return [work(*ranges[0])]
    with ThreadPoolExecutor(len(ranges) - 1, thread_name_prefix="formflight-parts") as pool:
        futures = [pool.submit(work, lo, hi) for lo, hi in ranges[1:]]
        try:
            first = work(*ranges[0])
        finally:
            wait(futures)  # every range done before anything is raised
        return [first] + [f.result() for f in futures]


#: the hash of a row of :func:`distinct`: its 64-bit words times these odd numbers, summed
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def distinct(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(first, which)`` of the rows of ``keys`` (M, ...), floats: the index of each
    distinct row's first occurrence, in the order they first occur, and for every row the
    index of its distinct one in ``first`` (M,). Rows are alike when their numbers are
    equal (``-0.0`` as ``0.0``; a NaN as the same NaN), as ``np.unique(keys, axis=0)``
    groups them. Rows are grouped by a hash, checked exactly (on a collision, by
    ``np.unique``): 0.04 s for 100,000 rows of 37 numbers, where ``np.unique`` took 0.9 s."""
    M = keys.shape[0]
    if M == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    rows = np.ascontiguousarray(np.reshape(keys, (M, -1)), dtype=float) + 0.0
    bits = rows.view(np.uint64)
    odd = (np.arange(1, bits.shape[1] + 1, dtype=np.uint64) * _GOLDEN) | np.uint64(1)
    _, first, which = np.unique(
        (bits * odd).sum(axis=1, dtype=np.uint64), return_index=True, return_inverse=True
    )
    if not (bits == bits[first[which.reshape(M)]]).all():  # two rows of one hash
        _, first, which = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return first[order], rank[which.reshape(M)]


#: rows :func:`spread` copies at once (its temporary copy stays small)
_SPREAD_ROWS = 4096


def spread(arrays: Iterable[np.ndarray], first: np.ndarray, which: np.ndarray) -> None:
    """Each row ``r`` of every array (M, ...) set to row ``first[which[r]]``, in place (the
    result of :func:`distinct` on their drones: the work of drones alike done once, its
    outcome copied to the others), a block of rows at a time."""
    src = np.asarray(first)[np.asarray(which)]
    rows = np.flatnonzero(src != np.arange(src.size))  # the first rows stay as they are
    for a in arrays:
        for k in range(0, rows.size, _SPREAD_ROWS):
            block = rows[k : k + _SPREAD_ROWS]
            a[block] = a[src[block]]
