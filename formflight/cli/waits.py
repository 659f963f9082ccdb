"""No silent waits: a line when a long step starts, its time while it runs, and when it ends.

:class:`Wait` is for the steps of a command that take seconds and have no progress bar of
their own (compiling the kernels, drawing the figures; reading a large scenario file,
checking it, moving a run's files into place, which a :class:`Wait` with ``after`` says
only once they have taken :data:`AFTER_S` seconds). It says the step on the
``formflight`` logger (a notice: ``-q`` hides it); on a terminal it then counts the
seconds in place on that line, elsewhere (a log, CI) it adds a line every
:data:`EVERY_S` seconds; at the end it says how long the step took (after an error,
only the error is said).
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from types import TracebackType
from typing import TextIO

log = logging.getLogger(__name__)

#: Seconds between two "still ..." lines when standard error is not a terminal.
EVERY_S = 15.0
#: Seconds between two updates of the count on a terminal.
TICK_S = 1.0
#: Seconds a step may take before a :class:`Wait` with ``after`` says it (the house's
#: "progress on every wait over 2 s").
AFTER_S = 2.0


class Wait:
    """``with Wait(count=True) as wait: wait("drawing the figures")``: the step said when
    ``wait`` is called (it may never be: a compile on a warm cache says nothing), then
    counted until the block ends. ``count``: count in place on a terminal (``--no-progress``
    turns it off); ``stream``: where the count goes (standard error); ``after``: say the
    step only once it has taken that many seconds (:data:`AFTER_S`; a step that ends
    sooner says nothing), for steps that take seconds only for large swarms."""

    def __init__(
        self, count: bool = True, stream: TextIO | None = None, after: float = 0.0
    ) -> None:
        self.count = count
        self.stream = stream if stream is not None else sys.stderr
        self.after = after
        self.what = ""
        self.started: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tty = False
        self._said = False

    def __call__(self, what: str) -> None:
        self.what = what
        self.started = time.monotonic()
        if not log.isEnabledFor(logging.INFO):
            return
        self._tty = self.count and self.stream.isatty()
        if self.after <= 0:
            self._say()
        self._thread = threading.Thread(target=self._talk, daemon=True)
        self._thread.start()

    def _say(self) -> None:
        """The notice, with its count on a terminal."""
        self._said = True
        if self._tty:  # the notice and its count share one line
            self._write(f"{self.what} [{self.elapsed():.0f} s]")
        else:
            log.info("%s", self.what)

    def _write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except OSError:  # the terminal is gone (SIGHUP): nothing to tell
            pass

    def _talk(self) -> None:
        if not self._said:
            if self._stop.wait(self.after):
                return  # done before it was worth saying
            self._say()
        while not self._stop.wait(TICK_S if self._tty else EVERY_S):
            if self._tty:
                self._write(f"\r{self.what} [{self.elapsed():.0f} s]")
            else:
                log.info("still %s: %.0f s so far", _gerund(self.what), self.elapsed())

    def elapsed(self) -> float:
        """Seconds since the step was said (0 before)."""
        return 0.0 if self.started is None else time.monotonic() - self.started

    def __enter__(self) -> Wait:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._stop.set()
        if self._thread is None:
            return
        self._thread.join()
        if not self._said:
            return
        end = f"done in {self.elapsed():.0f} s"
        if self._tty:  # the line ends; an error's own line follows it
            self._write(f"\r{self.what} [{end if kind is None else 'stopped'}]\n")
        elif kind is None:
            log.info("%s: %s", _gerund(self.what), end)


def _gerund(what: str) -> str:
    """The step's first words, up to its first ``(`` or ``;``: ``compiling the kernels``."""
    for stop in ("(", ";", ":"):
        what = what.split(stop)[0]
    return what.strip()
