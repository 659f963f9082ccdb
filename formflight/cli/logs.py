"""The command line's logging: the ``formflight`` logger's records on stderr, by verbosity.

What goes where: a command's own output (``check``'s report, a summary table, the
``wrote ...`` lines) is ``click.echo``; what the library has to say along the way (notices
at INFO, warnings, diagnostics at DEBUG) goes through :mod:`logging` under the
``formflight`` logger hierarchy (``logging.getLogger(__name__)`` in each module). The
library itself only attaches a :class:`logging.NullHandler`; the command line configures
the output here, for the duration of one command:

- default: INFO and above (notices and warnings),
- ``-q`` / ``--quiet``: WARNING and above,
- ``-v`` / ``--verbose``: DEBUG and above (diagnostics, with the logger's name).
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator

import click

#: the root of the package's logger hierarchy
ROOT = "formflight"


class EchoHandler(logging.Handler):
    """Records to stderr through ``click.echo``, so that they reach whichever stderr is
    current (a terminal, a pipe, click's test runner); a gone terminal is not an error."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            click.echo(self.format(record), err=True)
        except OSError:  # the terminal is gone (SIGHUP): nothing to tell
            pass
        except Exception:
            self.handleError(record)


class LineFormatter(logging.Formatter):
    """One line per record: ``message`` for notices, ``warning: message`` (``error: ``) for
    warnings and errors, ``debug: logger: message`` for diagnostics."""

    def format(self, record: logging.LogRecord) -> str:
        text = record.getMessage()
        if record.exc_info:
            text = f"{text}: {record.exc_info[1]}"
        if record.levelno >= logging.ERROR:
            return f"error: {text}"
        if record.levelno >= logging.WARNING:
            return f"warning: {text}"
        if record.levelno >= logging.INFO:
            return text
        return f"debug: {record.name}: {text}"


def level_for(verbose: int, quiet: bool) -> int:
    """The logging level for ``-v`` given ``verbose`` times and ``-q`` (``-q`` wins)."""
    if quiet:
        return logging.WARNING
    return logging.DEBUG if verbose > 0 else logging.INFO


@contextlib.contextmanager
def command_logging(level: int) -> Iterator[logging.Handler]:
    """Route the ``formflight`` loggers to stderr at ``level`` while the block runs, then
    restore the logger as it was (a command run in-process leaves no handler behind)."""
    logger = logging.getLogger(ROOT)
    handler = EchoHandler(level)
    handler.setFormatter(LineFormatter())
    saved = (logger.level, logger.propagate)
    logger.addHandler(handler)
    logger.setLevel(level)
    logger.propagate = False  # one line per record, whatever the root logger has
    try:
        yield handler
    finally:
        logger.removeHandler(handler)
        logger.setLevel(saved[0])
        logger.propagate = saved[1]
