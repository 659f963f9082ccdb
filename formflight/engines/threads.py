"""Spreading the sampled engine's per-drone work over threads.

Within a tick every drone's gain refresh, consensus terms and step read the tick's values
and write only the drone's own rows, so disjoint ranges of drones can run at once: the
compiled kernels release the GIL (``nogil``), and each drone's arithmetic is the same in
any thread, so the results are those of one thread bit for bit. The ranges are cut only
for swarms of at least :data:`PARALLEL_MIN_DRONES` drones (below it a thread hand-off
costs more than it saves). Large swarms are cut into several ranges per thread, which
the threads take one after another as they finish (:func:`over_ranges`): a thread that
shares its core with something else (the results writer, another process) does less of
the work instead of holding the others up.

The thread count is :func:`formflight.cores.thread_count`: ``FORMFLIGHT_THREADS`` when
set, else the CPUs this process may run on; :func:`formflight.cores.compute_threads` sets
it for a block (1: the serial path). Both are also importable from here.
"""

from __future__ import annotations

import _thread
import itertools
import os
import threading
from collections.abc import Callable
from typing import Any

from ..cores import THREADS_ENV as THREADS_ENV
from ..cores import compute_threads as compute_threads
from ..cores import thread_count as thread_count

#: the smallest swarm whose ticks are cut into ranges for threads
PARALLEL_MIN_DRONES = 512
#: at most this many ranges per thread ...
CHUNKS_PER_THREAD = 4
#: ... of at least this many drones' ticks (about 0.3 us each) or refreshes (about 10 us)
CHUNK_DRONES, CHUNK_REFRESHES = 1024, 32
#: one piece of per-drone work for :func:`over_tasks`: ``work(lo, hi)``
Task = tuple[Callable[[int, int], Any], int, int]


def ranges(n: int, threads: int) -> list[tuple[int, int]]:
    """``[lo, hi)`` ranges cutting ``0..n`` drones into near-equal parts for ``threads``
    threads (:func:`over_ranges`): one per thread, up to :data:`CHUNKS_PER_THREAD` per
    thread for large swarms (each at least :data:`CHUNK_DRONES`), one range below
    :data:`PARALLEL_MIN_DRONES` drones or with one thread."""
    if n < PARALLEL_MIN_DRONES or threads == 1:
        return _cut(n, 1)
    return _cut(n, threads * _per_thread(n, threads, CHUNK_DRONES))


def split(count: int, threads: int) -> list[tuple[int, int]]:
    """``[lo, hi)`` ranges cutting ``count`` items of per-drone work (e.g. the drones whose
    gains are refreshed this tick) into near-equal parts for ``threads`` threads, as
    :func:`ranges` (chunks of at least :data:`CHUNK_REFRESHES`), one part when there are
    fewer than ``PARALLEL_MIN_DRONES / 8`` (a thread hand-off would cost more)."""
    if count < PARALLEL_MIN_DRONES // 8 or threads == 1:
        return _cut(count, 1)
    return _cut(count, threads * _per_thread(count, threads, CHUNK_REFRESHES))


def _per_thread(n: int, threads: int, least: int) -> int:
    return max(1, min(CHUNKS_PER_THREAD, n // (threads * least)))


def _cut(n: int, parts: int) -> list[tuple[int, int]]:
    """``0..n`` as ``parts`` near-equal ``[lo, hi)`` ranges (at most ``n``, at least one)."""
    parts = max(1, min(parts, n))
    cuts = [n * k // parts for k in range(parts + 1)]
    return list(zip(cuts[:-1], cuts[1:]))


class _Helper:
    """One persistent thread doing one ``work(lo, hi)`` at a time for :func:`over_ranges`.

    Raw locks hand the job over and back: a hand-off costs about 20 us against a
    ``ThreadPoolExecutor``'s 70 (its queue, futures and conditions), and a sampled tick
    makes two or three, 10,000 ticks in a 100 s run.
    """

    def __init__(self) -> None:
        self._go, self._done = _thread.allocate_lock(), _thread.allocate_lock()
        self._go.acquire()
        self._done.acquire()
        self._job: tuple[Callable[[int, int], Any], int, int] | None = None
        self._result: Any = None
        self._error: BaseException | None = None
        threading.Thread(target=self._serve, name="formflight-drones", daemon=True).start()

    def _serve(self) -> None:
        while True:
            self._go.acquire()
            assert self._job is not None
            work, lo, hi = self._job
            self._job = None
            try:
                self._result, self._error = work(lo, hi), None
            except BaseException as exc:  # handed to the caller
                self._result, self._error = None, exc
            self._done.release()

    def start(self, work: Callable[[int, int], Any], lo: int, hi: int) -> None:
        self._job = (work, lo, hi)
        self._go.release()

    def wait(self) -> tuple[Any, BaseException | None]:
        """The job's result and exception (None when it returned), once it has finished."""
        self._done.acquire()
        result, error = self._result, self._error
        self._result = self._error = None
        return result, error


#: each calling thread's helpers (a helper serves one caller at a time), by count
_crews: dict[tuple[int, int], list[_Helper]] = {}
_crews_lock = threading.Lock()


def _crew(size: int) -> list[_Helper]:
    key = (threading.get_ident(), size)
    with _crews_lock:
        if key not in _crews:
            _crews[key] = [_Helper() for _ in range(size)]
        return _crews[key]


def _forget_crews() -> None:
    """In a forked child the helpers' threads do not exist: start afresh."""
    global _crews_lock
    _crews.clear()
    _crews_lock = threading.Lock()


os.register_at_fork(after_in_child=_forget_crews)


def over_ranges(
    work: Callable[[int, int], Any], parts: list[tuple[int, int]], threads: int | None = None
) -> list:
    """``work(lo, hi)`` for every range, their results in order (an exception in one is
    raised here, after all have finished). With several ranges they run in ``threads``
    threads (default: one per range), this one and helpers, each taking the next range
    not yet taken when it is done with one."""
    return over_tasks([(work, lo, hi) for lo, hi in parts], threads)


def over_split(work: Callable[[int, int], Any], n: int) -> None:
    """``work(lo, hi)`` over :func:`split`'s ranges of ``n`` items in :func:`thread_count`
    threads: per-item work of microseconds (a plant's vehicles over a period)."""
    threads = thread_count()
    over_ranges(work, split(n, threads), threads)


def over_tasks(tasks: list[Task], threads: int | None = None) -> list:
    """:func:`over_ranges` for ``work(lo, hi)`` tasks of different works, in one parallel
    phase: the threads take them in order, so the later (smaller) ones fill the time a
    thread would wait for the others at the phase's end."""
    count = len(tasks)
    workers = count if threads is None else max(1, min(threads, count))
    if workers == 1:
        return [work(lo, hi) for work, lo, hi in tasks]
    results: list[Any] = [None] * count
    take = itertools.count().__next__  # atomic: one C call under the GIL

    def drain(_lo: int = 0, _hi: int = 0) -> None:
        k = take()
        while k < count:
            work, lo, hi = tasks[k]
            results[k] = work(lo, hi)
            k = take()

    helpers = _crew(workers - 1)
    for helper in helpers:
        helper.start(drain, 0, 0)
    try:
        drain()
    finally:
        rest = [helper.wait() for helper in helpers]  # all finished before anything is raised
    for _, error in rest:
        if error is not None:
            raise error
    return results
