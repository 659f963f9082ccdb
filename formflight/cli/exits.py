"""Exit statuses of the command line: formflight errors as one line, never a traceback.

- 0: done.
- 1: a simulation failed, an output folder could not be written (read-only, no permission,
  full disk: :class:`~formflight.errors.OutputError`, "error: cannot write DIR: <cause>;
  nothing was written") or another formflight or operating-system error.
- 2: the input is invalid (a scenario file, an option) or an output exists.
- 3 (:data:`SAFETY_VIOLATED`): ``paper``, ``run`` or ``swarm`` finished and wrote every
  file, but two drones came closer than the safety radius (``[safety] radius`` or
  ``--safety-radius``); one warning line per run names the pair, the time and the
  distance. A swarm fault (exit 1) takes precedence.
- 130 / 143 / 129: ``paper`` or ``run`` stopped by SIGINT (ctrl-c) / SIGTERM / SIGHUP,
  i.e. 128 + the signal's number as a shell reports a process killed by it; the run's
  files are removed and one line says so ("stopped by SIGTERM; nothing was written").

``formflight check`` exits with its report's status.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Callable
from functools import wraps
from types import FrameType
from typing import Any, TypeVar

import click

from ..errors import (
    MAX_MESSAGE,
    FormflightError,
    OutputExistsError,
    ScenarioError,
    SimulationError,
    shorten,
)

F = TypeVar("F", bound=Callable[..., Any])

#: Exit status of a run whose drones came closer than the safety radius (files written).
SAFETY_VIOLATED = 3

#: the signals that stop a run the way ctrl-c does (SIGINT raises KeyboardInterrupt already)
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


class Stopped(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM or SIGHUP, so that they unwind like ctrl-c.

    ``written``: set to the output folder when the signal came after the run's files were
    already in place (the message then says so instead of "nothing was written").
    """

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


def _say(line: str) -> None:
    try:
        click.echo(shorten(line, 2 * MAX_MESSAGE), err=True)  # never a megabyte of error
    except OSError:  # the terminal is gone (SIGHUP): nothing to tell
        pass


def _exit(status: int) -> None:
    """``sys.exit``; but ``os._exit`` once HDF5 failed a write (its clean-up at interpreter
    exit could crash: :func:`formflight.results.dataset.hdf5_failed`)."""
    dataset = sys.modules.get("formflight.results.dataset")
    if dataset is not None and dataset.hdf5_failed():
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(status)
    sys.exit(status)


def exit_if_unsafe(warnings: list[str]) -> None:
    """Print each safety warning (one line each) and exit with :data:`SAFETY_VIOLATED`;
    nothing when there are none."""
    for line in warnings:
        _say(line)
    if warnings:
        sys.exit(SAFETY_VIOLATED)


def friendly(func: F) -> F:
    """Turn formflight errors into one clear line and an exit status, never a traceback."""

    @wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except (ScenarioError, OutputExistsError) as exc:
            _say(f"error: {exc}")
            sys.exit(2)
        except SimulationError as exc:
            _say(f"simulation failed: {exc}; nothing was written for this run")
            sys.exit(1)
        except FormflightError as exc:
            _say(f"error: {exc}")
            _exit(1)
        except OSError as exc:  # an operating-system failure outside formflight's writes
            where = f"{exc.filename}: " if exc.filename else ""
            _say(f"error: {where}{exc.strerror or exc}")
            sys.exit(1)
        except MemoryError:
            _say("error: out of memory; nothing was written (fewer drones or samples need less)")
            _exit(1)

    return wrapper  # type: ignore[return-value]


def stoppable(func: F) -> F:
    """Make SIGTERM and SIGHUP stop the command as ctrl-c does, with one line and 128 + N.

    The command cleans up on the way out (``KeyboardInterrupt`` unwinds through its
    ``finally`` blocks and output transaction); then one line names the signal. Installed
    only for the command it wraps (``formflight swarm`` has its own handling) and only in
    the main thread; a signal the caller set to be ignored (``nohup``) stays ignored.
    """

    @wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        def on_signal(signum: int, frame: FrameType | None) -> None:
            raise Stopped(signum)

        old: dict[signal.Signals, Any] = {}
        main = threading.current_thread() is threading.main_thread()
        if main:
            for sig in STOP_SIGNALS:
                if signal.getsignal(sig) != signal.SIG_IGN:
                    old[sig] = signal.signal(sig, on_signal)
        try:
            return func(*args, **kwargs)
        except KeyboardInterrupt as exc:
            if main:  # one message, however many signals follow
                for held in (signal.SIGINT, *old):
                    signal.signal(held, signal.SIG_IGN)
                old.clear()
            signum = int(getattr(exc, "signum", signal.SIGINT))  # a Stopped, or the swarm's
            written = getattr(exc, "written", None)
            outcome = f"the results were written to {written}" if written else "nothing was written"
            _say(f"stopped by {signal.Signals(signum).name}; {outcome}")
            sys.exit(128 + signum)
        finally:
            for again, handler in old.items():
                signal.signal(again, handler)

    return wrapper  # type: ignore[return-value]
