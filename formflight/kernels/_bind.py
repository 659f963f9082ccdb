"""Kernels bound to fixed argument types, for the calls made thousands of times a run."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def bind(kernel: Any, *example: Any) -> Callable[..., Any]:
    """``kernel`` compiled (or loaded from numba's cache) for the types of ``example``, as a
    callable that skips numba's type dispatch on every call.

    The dispatcher types NamedTuple arguments in Python, about 5 us a call for the swarm
    kernels, a tenth of a right-hand-side evaluation of five drones. Call the result only
    with arguments of the example's types: same dtypes, dimensions and C-contiguous layout
    (the compiled code trusts them).
    """
    return kernel.compile(tuple(kernel.typeof_pyval(a) for a in example))
