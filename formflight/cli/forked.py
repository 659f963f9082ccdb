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
from typing import Any, Generic, TypeVar

T = TypeVar("T")
A = TypeVar("A")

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


class Primed(Generic[A, T]):
    """``work(arg)`` computed in a child forked early, which runs ``prime()`` (imports, say)
    on another core while the command goes on, then waits for ``arg`` (:meth:`send`).

    :meth:`result` is :class:`Forked`'s: the value, or None when the child failed (the
    caller then does the work). A child that is never sent its argument (the command
    stopped, or :meth:`cancel`) reads the end of its pipe and leaves."""

    def __init__(self, prime: Callable[[], Any], work: Callable[[A], T]) -> None:
        read, write = os.pipe()

        parent = os.getpid()

        def child() -> T:
            os.close(write)
            _die_with(parent)
            prime()
            arg: A = pickle.loads(_read_exactly(read, int.from_bytes(_read_exactly(read, 8))))
            os.close(read)
            return work(arg)

        self._forked: Forked[T] = Forked(child)
        os.close(read)
        self._write: int | None = write

    def send(self, arg: A) -> None:
        """Give the child its argument (once)."""
        if self._write is None:
            raise RuntimeError("a primed part is sent its argument once")
        data = pickle.dumps(arg, protocol=pickle.HIGHEST_PROTOCOL)
        # its length first: a process forked later shares the pipe, so its end is no sign
        payload = memoryview(len(data).to_bytes(8) + data)
        try:
            while payload:
                payload = payload[os.write(self._write, payload[:_CHUNK]) :]
        except BrokenPipeError:  # the child is gone: result() says None
            pass
        finally:
            self._close()

    def result(self) -> T | None:
        """The child's value, or None when it failed (the caller then does the work)."""
        self._close()
        return self._forked.result()

    def cancel(self) -> None:
        """Kill the child (when not yet reaped) and reap it."""
        self._close()
        self._forked.cancel()

    def _close(self) -> None:
        if self._write is not None:
            os.close(self._write)
            self._write = None


def _die_with(parent: int) -> None:
    """This child killed when ``parent`` ends (Linux's ``PR_SET_PDEATHSIG``), so that a
    primed child whose command stopped (an error, ``--help``) does not prime on alone."""
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL))
    except (OSError, AttributeError):  # not Linux's libc: the pipe's end still ends it
        return
    if os.getppid() != parent:  # it ended before the call
        _exit(1)


#: prctl's option for the signal a process gets when its parent ends (linux/prctl.h)
_PR_SET_PDEATHSIG = 1


def _read_exactly(fd: int, size: int) -> bytes:
    """``size`` bytes from ``fd``; the pipe's end before them leaves the child (never asked)."""
    chunks, left = [], size
    while left:
        chunk = os.read(fd, min(left, _CHUNK))
        if not chunk:
            raise SystemExit(1)
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)
