"""How many threads formflight's per-drone work uses (:mod:`formflight.engines.threads`
spreads it): ``FORMFLIGHT_THREADS`` when set, else the CPUs this process may run on.

On the lowest floor, importing nothing of formflight's: the command line reads it before
``formflight run`` (or ``paper``) imports the engines, to fork the figures' child first
(:func:`formflight.cli.runs.prime_figures`)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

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
