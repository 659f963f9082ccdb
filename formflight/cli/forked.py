"""A part of a command's work done in a forked copy of its process, on another core.

``formflight paper`` integrates its gain sets and renders its figures side by side on a
machine with several cores (:mod:`formflight.cli.simulate`). A :class:`Forked` part starts
as a copy of the command's process (``os.fork``): the modules, numba's loaded kernels and
the datasets already made are there, nothing is sent to it. It computes one value and
sends it back pickled through a pipe; the parent reads it with :meth:`Forked.result`.
The child computes exactly what the parent would (the same code on the same numbers), so
the results are those of the serial path bit for bit.

A child that fails for any reason (an error in the work, a value that does not pickle,
a signal) gives ``None``: the caller then does that work itself, so that every error is
raised, and said, as the serial path raises it. The child never runs the parent's clean-up
(it leaves with ``os._exit``); ctrl-c, SIGTERM or SIGHUP kill it at once, and a parent
that stops (an error, a signal) kills and reaps its children on the way out
(:meth:`Forked.cancel`, or the ``with`` block).
"""

from __future__ import annotations

import logging
import os
import pickle
import signal
import sys
from collections.abc import Callable
from os import _exit  # bound here: a caller that wraps os._exit (a benchmark) never runs in a child
from types import TracebackType
from typing import Generic, TypeVar

T = TypeVar("T")

log = logging.getLogger(__name__)

#: bytes written to or read from the pipe at a time
_CHUNK = 1 << 20


def can_fork() -> bool:
    """Whether parts can run in forked processes here: Linux (``fork`` is the platform's
    own way to start a process; macOS's system libraries do not support it without
    ``exec``)."""
    return sys.platform.startswith("linux") and hasattr(os, "fork")


class Forked(Generic[T]):
    """``work()`` computed in a forked child; :meth:`result` waits for its value."""

    def __init__(self, work: Callable[[], T]) -> None:
        read, write = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: never returns into the parent's frames
            status = 1
            try:
                os.close(read)
                for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                    signal.signal(sig, signal.SIG_DFL)
                payload = memoryview(pickle.dumps(work(), protocol=pickle.HIGHEST_PROTOCOL))
                while payload:
                    payload = payload[os.write(write, payload[:_CHUNK]) :]
                status = 0
            except BaseException:  # the parent does the work itself and says why
                pass
            finally:
                _exit(status)
        os.close(write)
        self._pid: int | None = pid
        self._read: int | None = read

    def result(self) -> T | None:
        """The child's value, or None when it failed (the caller then does the work)."""
        if self._read is None:
            raise RuntimeError("the result of a forked part is read once")
        chunks = []
        try:
            while chunk := os.read(self._read, _CHUNK):
                chunks.append(chunk)
        except BaseException:  # ctrl-c, a signal: the child is not waited for
            self.cancel()
            raise
        self._close()
        status = self._reap()
        if status != 0:
            log.debug("a forked part ended with status %s; doing it in this process", status)
            return None
        value: T = pickle.loads(b"".join(chunks))
        return value

    def cancel(self) -> None:
        """Kill the child (when not yet reaped) and reap it."""
        if self._pid is None:
            self._close()
            return
        try:
            os.kill(self._pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self._reap()
        self._close()

    def _close(self) -> None:
        if self._read is not None:
            os.close(self._read)
            self._read = None

    def _reap(self) -> int:
        if self._pid is None:
            return 0
        _, status = os.waitpid(self._pid, 0)
        self._pid = None
        return os.waitstatus_to_exitcode(status)

    def __enter__(self) -> Forked[T]:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.cancel()
