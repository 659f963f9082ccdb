"""Threads for one batch of per-drone work outside a tick (the gains of a whole swarm,
``formflight check``'s closed loops): the caller gives the count (the command line takes
it from :func:`engines.threads.thread_count`, one floor up); the work of each drone is the
same in any thread, so the numbers do not depend on it."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, wait
from typing import Any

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
