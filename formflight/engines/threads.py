"""Spreading the sampled engine's per-drone work over threads.

Within a tick every drone's gain refresh, consensus terms and step read the tick's values
and write only the drone's own rows, so disjoint ranges of drones can run at once: the
compiled kernels release the GIL (``nogil``), and each drone's arithmetic is the same in
any thread, so the results are those of one thread bit for bit. The ranges are cut only
for swarms of at least :data:`PARALLEL_MIN_DRONES` drones (below it a thread hand-off
costs more than it saves).

The thread count is :func:`thread_count`: ``FORMFLIGHT_THREADS`` when set, else the CPUs
this process may run on; :func:`compute_threads` sets it for a block (1: the serial path).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from contextvars import ContextVar
from functools import cache

#: the smallest swarm whose ticks are cut into ranges for threads
PARALLEL_MIN_DRONES = 512
#: environment variable of the default thread count
THREADS_ENV = "FORMFLIGHT_THREADS"

_threads: ContextVar[int | None] = ContextVar("formflight_threads", default=None)


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def thread_count() -> int:
    """Threads for the per-drone work: :func:`compute_threads`'s, else ``FORMFLIGHT_THREADS``,
    else the CPUs this process may use."""
    own = _threads.get()
    if own is not None:
        return own
    text = os.environ.get(THREADS_ENV, "").strip()
    if text:
        try:
            return max(1, int(text))
        except ValueError:
            raise ValueError(
                f"{THREADS_ENV}={text!r} is not a whole number of threads; unset it or give "
                "e.g. 1 or 2"
            ) from None
    return _cpus()


@contextmanager
def compute_threads(n: int | None) -> Iterator[None]:
    """The thread count inside the ``with`` block (None: the default); results do not
    depend on it."""
    if n is not None and n < 1:
        raise ValueError(f"threads = {n}: must be >= 1")
    token = _threads.set(n)
    try:
        yield
    finally:
        _threads.reset(token)


def ranges(n: int, threads: int) -> list[tuple[int, int]]:
    """``[lo, hi)`` ranges cutting ``0..n`` into ``threads`` near-equal parts (one range
    below :data:`PARALLEL_MIN_DRONES` drones or with one thread)."""
    return _cut(n, 1 if n < PARALLEL_MIN_DRONES else threads)


def split(count: int, threads: int) -> list[tuple[int, int]]:
    """``[lo, hi)`` ranges cutting ``count`` items of per-drone work (e.g. the drones whose
    gains are refreshed this tick) into ``threads`` near-equal parts, one part when there
    are fewer than ``PARALLEL_MIN_DRONES / 8`` (a thread hand-off would cost more)."""
    return _cut(count, 1 if count < PARALLEL_MIN_DRONES // 8 else threads)


def _cut(n: int, parts: int) -> list[tuple[int, int]]:
    """``0..n`` as ``parts`` near-equal ``[lo, hi)`` ranges (at most ``n``, at least one)."""
    parts = max(1, min(parts, n))
    cuts = [n * k // parts for k in range(parts + 1)]
    return list(zip(cuts[:-1], cuts[1:]))


@cache
def _pool(threads: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=threads, thread_name_prefix="formflight-drones")


def over_ranges(work: Callable[[int, int], int | None], parts: list[tuple[int, int]]) -> list:
    """``work(lo, hi)`` for every range, at once when there are several; their results in
    order (an exception in one is raised here, after all have finished)."""
    if len(parts) == 1:
        return [work(*parts[0])]
    # the first range in this thread, the others in the pool's: one hand-off fewer
    futures = [_pool(len(parts) - 1).submit(work, lo, hi) for lo, hi in parts[1:]]
    try:
        first = work(*parts[0])
    finally:
        rest = [f.result() for f in futures]  # all finished before anything is raised
    return [first, *rest]
