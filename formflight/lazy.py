"""Public names imported on first use (a module ``__getattr__``, PEP 562).

The packages whose public names would load heavy libraries at import time (scipy,
xarray, numba, dask, RotorPy) list them with the module that defines each; importing the
package, or the command line's ``--help``, then loads none of them.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_attributes(
    package: str, table: dict[str, str], namespace: dict[str, Any]
) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``package``: ``table`` maps a public name to the
    (relative) module defining it, imported when the name is first used and then kept in
    the package's ``namespace`` (its ``globals()``), so that each is imported once."""

    def __getattr__(name: str) -> Any:
        if name not in table:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(table[name], package), name)
        namespace[name] = value
        return value

    return __getattr__
