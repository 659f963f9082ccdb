"""Exit statuses of the command line: formflight errors as one line, never a traceback.

- 0: done.
- 1: a simulation failed, an output folder could not be written (read-only, no permission,
  full disk: :class:`~formflight.errors.OutputError`, "error: cannot write DIR: <cause>;
  nothing was written") or another formflight or operating-system error.
- 2: the input is invalid (a scenario file, an option, an option that does not apply to
  the run's mode) or the output folder already holds files the run would replace (pass
  ``--force``, or another ``--out``).
- 3 (:data:`SAFETY_VIOLATED`): ``paper``, ``run`` or ``swarm`` finished and wrote every
  file, but two drones came closer than the safety radius (``[safety] radius`` or
  ``--safety-radius``); one warning line per run names the pair, the time and the
  distance. A swarm fault (exit 1) takes precedence.
- 4 (:data:`NOT_CONVERGED`): ``paper`` or ``run`` finished and wrote every file, but a
  run's tracking error did not converge (:func:`formflight.results.metrics.convergence_warning`:
  over the last fifth of the run ``max_i |e_i|`` ended above both ten times its value at
  the start and the settling band, or above the formation's own size and still growing;
  or the safety filter held drones short of their slots at
  the end, a deadlock: :func:`formflight.results.metrics.held_apart`, the drones named); one
  warning line per run. It takes precedence over 3 (both
  warnings are printed).
- 130 / 143 / 129: a command stopped by SIGINT (ctrl-c) / SIGTERM / SIGHUP, i.e. 128 +
  the signal's number as a shell reports a process killed by it; one line names the
  command and what was kept ("formflight paper stopped by SIGTERM; nothing was written:
  results/paper is as it was (interrupted while simulating paper, gain set 2)").

``formflight check`` exits with its report's status; ``formflight sweep`` exits 1 when a
point crashed (every file written; the points that only failed numerically are results).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from functools import wraps
from types import FrameType
from typing import Any, TypeVar

import click

from ..blas import single_threaded
from ..errors import (
    MAX_MESSAGE,
    FormflightError,
    OutputExistsError,
    ScenarioError,
    SimulationError,
    printable,
    shorten,
)

F = TypeVar("F", bound=Callable[..., Any])

#: Exit status of a run whose drones came closer than the safety radius (files written).
SAFETY_VIOLATED = 3
#: Exit status of a run whose tracking error did not converge (files written).
NOT_CONVERGED = 4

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
        # never a megabyte of error, never a terminal control sequence from the input
        click.echo(printable(shorten(line, 2 * MAX_MESSAGE)), err=True)
    except OSError:  # the terminal is gone (SIGHUP): nothing to tell
        pass


def _exit(status: int) -> None:
    """``sys.exit``; but ``os._exit`` once HDF5 failed a write (its clean-up at interpreter
    exit could crash: :func:`formflight.results.hdf5_io.hdf5_failed`)."""
    hdf5_io = sys.modules.get("formflight.results.hdf5_io")
    if hdf5_io is not None and hdf5_io.hdf5_failed():
        flush_streams()
        os._exit(status)
    sys.exit(status)


def flush_streams() -> None:
    """Standard output and error flushed, each as far as it can be, before the process
    ends at once (``os._exit``)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):  # a closed pipe, or no stream at all
            pass


def exit_if_unsafe(warnings: list[str], diverged: Sequence[str] = ()) -> None:
    """Print each safety and convergence warning (one line each), then exit with
    :data:`NOT_CONVERGED` when a run did not converge, else :data:`SAFETY_VIOLATED` when
    drones came too close; nothing when there are no warnings."""
    for line in [*warnings, *diverged]:
        _say(line)
    if diverged:
        sys.exit(NOT_CONVERGED)
    if warnings:
        sys.exit(SAFETY_VIOLATED)


#: What the command is doing now, for the line printed when a signal stops it.
_doing: list[str] = []


def doing(what: str) -> None:
    """Say what the command does now (``"simulating paper, gain set 2"``); a signal's
    line names it."""
    _doing[:] = [what]


@contextmanager
def doing_meanwhile(what: str) -> Iterator[None]:
    """Say ``what`` (:func:`doing`) within the block, then again what was said before it."""
    before = list(_doing)
    doing(what)
    try:
        yield
    finally:
        if before:
            doing(before[0])


def friendly(func: F) -> F:
    """Turn formflight errors into one clear line and an exit status, never a traceback;
    the command runs with one BLAS thread (:func:`formflight.blas.single_threaded`)."""

    @wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            with single_threaded():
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


def _raise_stopped(signum: int, frame: FrameType | None) -> None:
    raise Stopped(signum)


def _catch_stops() -> dict[signal.Signals, Any]:
    """In the main thread, SIGTERM and SIGHUP raise :class:`Stopped` from now on (not one
    the caller set to be ignored, ``nohup``); returns the handlers they had."""
    old: dict[signal.Signals, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in STOP_SIGNALS:
            if signal.getsignal(sig) != signal.SIG_IGN:
                old[sig] = signal.signal(sig, _raise_stopped)
    return old


def starting(command: str, load: Callable[[], Any]) -> Any:
    """``load()`` (a command's module import: numpy, scipy, xarray, a second or two) with
    SIGTERM and SIGHUP raising as ctrl-c does, and any of them answered with one line and
    128 + N: before :func:`stoppable`'s handler is in place a signal would otherwise kill
    the process silently, or ctrl-c print a traceback from deep inside an import."""
    main = threading.current_thread() is threading.main_thread()
    old: dict[signal.Signals, Any] = (
        {signal.SIGINT: signal.getsignal(signal.SIGINT)} if main else {}
    )
    old.update(_catch_stops())
    try:
        return load()
    except KeyboardInterrupt as exc:
        signum = int(getattr(exc, "signum", signal.SIGINT))
        if main:  # one message, however many signals follow (restored below)
            for held in old:
                signal.signal(held, signal.SIG_IGN)
        _say(f"formflight {command} stopped by {signal.Signals(signum).name} while starting; "
             "nothing was done")  # fmt: skip
        sys.exit(128 + signum)
    finally:
        for again, handler in old.items():
            signal.signal(again, handler)


def stoppable(func: F) -> F:
    """Make SIGTERM and SIGHUP stop the command as ctrl-c does, with one line and 128 + N.

    The command cleans up on the way out (``KeyboardInterrupt`` unwinds through its
    ``finally`` blocks and output transaction); then one line names the command, the
    signal, what it was doing (:func:`doing`) and what was kept: the exception's
    ``written`` (the results in place), ``kept`` (what an interrupted command keeps, e.g. a
    campaign's completed points) or nothing, and ``folder`` (the output folder, as it was).
    Installed only for the command it wraps (``formflight swarm`` has its own handling)
    and only in the main thread; a signal the caller set to be ignored (``nohup``) stays
    ignored.
    """

    @wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        _doing.clear()
        main = threading.current_thread() is threading.main_thread()
        old = _catch_stops()
        try:
            return func(*args, **kwargs)
        except KeyboardInterrupt as exc:
            if main:  # one message, however many signals follow
                for held in (signal.SIGINT, *old):
                    signal.signal(held, signal.SIG_IGN)
                old.clear()
            signum = int(getattr(exc, "signum", signal.SIGINT))  # a Stopped, or the swarm's
            _say(_stopped_line(exc, signum))
            sys.exit(128 + signum)
        finally:
            for again, handler in old.items():
                signal.signal(again, handler)

    return wrapper  # type: ignore[return-value]


def _stopped_line(exc: BaseException, signum: int) -> str:
    """``formflight paper stopped by SIGINT; nothing was written: DIR is as it was
    (interrupted while simulating ...)``."""
    names: list[str] = []
    ctx = click.get_current_context(silent=True)
    while ctx is not None and ctx.parent is not None:  # the root's name may be "python -m ..."
        names.insert(0, ctx.info_name or "")
        ctx = ctx.parent
    command = " ".join(["formflight", *names])
    written, kept = getattr(exc, "written", None), getattr(exc, "kept", None)
    folder = getattr(exc, "folder", None)
    if written:
        outcome = f"the results were written to {written}"
    elif kept:
        outcome = f"kept {kept}"
    else:
        outcome = "nothing was written" + (f": {folder} is as it was" if folder else "")
    line = f"{command} stopped by {signal.Signals(signum).name}; {outcome}"
    return line + (f" (interrupted while {_doing[0]})" if _doing else "")
