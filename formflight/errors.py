"""Exceptions raised by formflight.

Every user mistake is reported as a :class:`ScenarioError` naming the field and the fix;
every numerical failure during a run as a :class:`SimulationError` naming time and drone.
"""

from __future__ import annotations


class FormflightError(Exception):
    """Base class of all formflight errors."""


class ScenarioError(FormflightError, ValueError):
    """An invalid scenario: ``field`` is the dotted path of the offending entry."""

    def __init__(self, field: str, message: str, source: str | None = None) -> None:
        self.field = field
        self.message = message
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: {message}")


class RiccatiError(FormflightError, ArithmeticError):
    """A Riccati equation could not be solved to the required accuracy.

    ``index`` is the position in the batch (the drone when called per drone).
    """

    def __init__(self, message: str, index: tuple[int, ...] = ()) -> None:
        self.index = index
        super().__init__(message)


class SimulationError(FormflightError, RuntimeError):
    """The simulation failed numerically; nothing is written out for it."""

    def __init__(self, message: str, time: float | None = None, drone: int | None = None) -> None:
        self.time = time
        self.drone = drone
        parts = []
        if time is not None:
            parts.append(f"t = {time:.6g} s")
        if drone is not None:
            parts.append(f"drone {drone}")
        where = f" ({', '.join(parts)})" if parts else ""
        super().__init__(f"{message}{where}")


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
