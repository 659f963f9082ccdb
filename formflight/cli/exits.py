"""Exit statuses of the command line: formflight errors as one line, never a traceback.

2: the input is invalid (a scenario file, an option) or an output exists; 1: a simulation
failed or another formflight error; ``formflight check`` exits with its report's status.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from functools import wraps
from typing import Any, TypeVar

import click

from ..errors import FormflightError, OutputExistsError, ScenarioError, SimulationError

F = TypeVar("F", bound=Callable[..., Any])


def friendly(func: F) -> F:
    """Turn formflight errors into one clear line and an exit status, never a traceback."""

    @wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except (ScenarioError, OutputExistsError) as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)
        except SimulationError as exc:
            click.echo(f"simulation failed: {exc}; nothing was written for this run", err=True)
            sys.exit(1)
        except FormflightError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(1)

    return wrapper  # type: ignore[return-value]
