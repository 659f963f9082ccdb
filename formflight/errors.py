"""Exceptions raised by formflight.

Every user mistake is reported as a :class:`ScenarioError` naming the field and the fix;
every numerical failure during a run as a :class:`SimulationError` naming time and drone.
Messages quote their input only in part (:func:`shorten`, :func:`quoted`): a megabyte of
input gives a short line, not a megabyte of error.
"""

from __future__ import annotations

from typing import Any

#: The most characters an error message quotes from its input (a value, a key, a path).
MAX_QUOTE = 200
#: The most characters of one error message (several problems, each quoting input).
MAX_MESSAGE = 2000


def shorten(text: str, limit: int = MAX_QUOTE) -> str:
    """``text`` cut to ``limit`` characters, saying how many were left out."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text) - limit} more characters)"


def quoted(value: object, limit: int = MAX_QUOTE) -> str:
    """``repr(value)`` cut to ``limit`` characters; an integer too long to print in full
    (Python refuses beyond 4300 digits) is described by its number of digits."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"an integer of about {int(value.bit_length() * 0.30103) + 1} digits"
    return shorten(repr(value), limit)


def control_character(text: str) -> str | None:
    """The first control character of ``text`` as ``U+XXXX`` (C0, DEL, C1: NUL, escape
    sequences, carriage returns that would forge or hide terminal lines), or None."""
    for ch in text:
        o = ord(ch)
        if o < 0x20 or 0x7F <= o < 0xA0:
            return f"U+{o:04X}"
    return None


def printable(text: str) -> str:
    """``text`` with its control characters (:func:`control_character`'s; tabs and line
    ends kept) written as escapes (``\\x1b``, ``\\r``), so that a path or a value given to
    formflight cannot move the cursor, retitle the terminal or forge a line."""
    if not any(ch not in "\t\n" and control_character(ch) for ch in text):
        return text
    return "".join(
        ch if ch in "\t\n" or control_character(ch) is None else repr(ch)[1:-1] for ch in text
    )


class FormflightError(Exception):
    """Base class of all formflight errors."""


class ScenarioError(FormflightError, ValueError):
    """An invalid scenario: ``field`` is the dotted path of the offending entry."""

    def __init__(self, field: str, message: str, source: str | None = None) -> None:
        self.field = field = shorten(field)
        self.message = message = shorten(message, MAX_MESSAGE)
        self.source = source = None if source is None else shorten(source)
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: {message}")

    def __reduce__(self) -> tuple[Any, ...]:  # picklable: errors cross process pools
        return (type(self), (self.field, self.message, self.source))


class RiccatiError(FormflightError, ArithmeticError):
    """A Riccati equation could not be solved to the required accuracy.

    ``index`` is the position in the batch (the drone when called per drone).
    """

    def __init__(self, message: str, index: tuple[int, ...] = ()) -> None:
        self.index = index
        self.message = message
        super().__init__(message)

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.message, self.index))


class SimulationError(FormflightError, RuntimeError):
    """The simulation failed numerically; nothing is written out for it."""

    def __init__(self, message: str, time: float | None = None, drone: int | None = None) -> None:
        self.time = time
        self.drone = drone
        self.message = message
        parts = []
        if time is not None:
            parts.append(f"t = {time:.6g} s")
        if drone is not None:
            parts.append(f"drone {drone}")
        where = f" ({', '.join(parts)})" if parts else ""
        super().__init__(f"{message}{where}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.message, self.time, self.drone))


class OutputExistsError(FormflightError, FileExistsError):
    """Refusing to overwrite a file formflight did not write."""


class OutputError(FormflightError, OSError):
    """An output folder could not be written (read-only, no permission, full disk).

    ``path`` is the folder or file, ``reason`` the cause (``strerror``); the run's files
    were all removed, so the folder is as it was.
    """

    def __init__(self, path: object, reason: str, detail: str = "") -> None:
        self.path = path
        self.reason = reason
        self.detail = detail
        extra = f" ({detail})" if detail else ""
        super().__init__(f"cannot write {path}: {reason}{extra}; nothing was written")

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.path, self.reason, self.detail))
