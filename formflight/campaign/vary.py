"""``--vary KEY=VALUES``: a dotted path into a scenario document and the values it takes.

``KEY`` is a dotted path (``gains.kappa``, ``graph.generator.p``) with optional list
indices (``formation.offsets[2][0]``); ``VALUES`` is a comma list (``0.5,1,2``), a linear
range ``a:b:n`` (``n`` values from ``a`` to ``b`` inclusive) or ``log:a:b:n`` (``n``
values spaced evenly in log scale, ``a, b > 0``). List items are read as integers, then
numbers, then ``true``/``false``, otherwise kept as text (``simulation.mode=continuous,sampled``).
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ScenarioError

Scalar = int | float | bool | str

_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")
_INDEX = re.compile(r"\[(\d+)\]")
_FIX = (
    "write --vary KEY=VALUES with KEY a dotted scenario path (gains.kappa, "
    "formation.offsets[2][0]) and VALUES a list 0.5,1,2, a range a:b:n or log:a:b:n"
)

Step = str | int  # a table key or a list index


@dataclass(frozen=True)
class Vary:
    """One varied key: its text, its path (keys and indices) and its values."""

    key: str
    path: tuple[Step, ...]
    values: tuple[Scalar, ...]


def _error(text: str, why: str) -> ScenarioError:
    return ScenarioError("--vary", f"{text!r}: {why}; {_FIX}")


def parse_key(key: str, text: str | None = None) -> tuple[Step, ...]:
    """``formation.offsets[2]`` -> ``("formation", "offsets", 2)``."""
    text = key if text is None else text
    path: list[Step] = []
    for part in key.split("."):
        m = _PART.match(part)
        if m is None:
            raise _error(text, f"{part!r} is not a key name (letters, digits, _; then [i])")
        path.append(m.group(1))
        path.extend(int(i) for i in _INDEX.findall(m.group(2)))
    return tuple(path)


def _scalar(item: str) -> Scalar:
    for kind in (int, float):
        try:
            return kind(item)
        except ValueError:
            pass
    low = item.lower()
    if low in ("true", "false"):
        return low == "true"
    return item


def _number(text: str, item: str) -> float:
    try:
        x = float(item)
    except ValueError:
        raise _error(text, f"{item!r} is not a number") from None
    if not math.isfinite(x):
        raise _error(text, f"{item!r} is not a finite number")
    return x


def _count(text: str, item: str) -> int:
    try:
        n = int(item)
    except ValueError:
        raise _error(text, f"the count {item!r} is not a whole number") from None
    if n < 1:
        raise _error(text, f"the count {item!r} must be >= 1")
    return n


def _range(text: str, spec: str) -> tuple[Scalar, ...]:
    parts = spec.split(":")
    log = parts[0].lower() == "log"
    if log:
        parts = parts[1:]
    if len(parts) != 3:
        raise _error(text, "a range is a:b:n or log:a:b:n")
    a, b = _number(text, parts[0]), _number(text, parts[1])
    n = _count(text, parts[2])
    if log:
        if a <= 0 or b <= 0:
            raise _error(text, "a log range needs a > 0 and b > 0")
        xs = np.geomspace(a, b, n)
    else:
        xs = np.linspace(a, b, n)
    return tuple(float(x) for x in xs)


def parse_vary(text: str) -> Vary:
    """``"gains.kappa=0.5,1,2"`` -> :class:`Vary`; bad syntax is a :class:`ScenarioError`."""
    key, sep, spec = text.partition("=")
    key, spec = key.strip(), spec.strip()
    if not sep or not key:
        raise _error(text, "there is no KEY=")
    if not spec:
        raise _error(text, "there are no VALUES after '='")
    path = parse_key(key, text)
    if ":" in spec:
        values = _range(text, spec)
    else:
        items = [s.strip() for s in spec.split(",")]
        if any(not s for s in items):
            raise _error(text, "an empty value in the list")
        values = tuple(_scalar(s) for s in items)
    if len(set(values)) != len(values):
        raise _error(text, "a value is repeated")
    return Vary(key, path, values)


def as_vary(key: str, values: Any) -> Vary:
    """A ``vary={key: values}`` entry of the Python API: a list of scalars or a VALUES text."""
    if isinstance(values, str):
        return parse_vary(f"{key}={values}")
    items = list(values.tolist() if isinstance(values, np.ndarray) else values)
    text = f"{key}={items}"
    if not items:
        raise _error(text, "there are no values")
    if not all(isinstance(v, int | float | bool | str) for v in items):
        raise _error(text, "every value must be a number, true/false or a text")
    if len(set(items)) != len(items):
        raise _error(text, "a value is repeated")
    return Vary(key, parse_key(key, text), tuple(items))


def set_path(doc: dict[str, Any], key: str, path: tuple[Step, ...], value: Any) -> None:
    """Set ``value`` at ``path`` in ``doc`` (in place): missing tables are made, list
    indices must exist."""
    node: Any = doc
    for i, step in enumerate(path):
        last = i == len(path) - 1
        if isinstance(step, int):
            if not isinstance(node, list) or step >= len(node):
                size = len(node) if isinstance(node, list) else None
                why = f"has {size} items" if size is not None else "is not a list"
                raise ScenarioError(
                    "--vary", f"{key}: {_show(path[:i]) or 'the document'} {why}, no [{step}]"
                )
            if last:
                node[step] = value
            else:
                node = node[step]
            continue
        if not isinstance(node, dict):
            raise ScenarioError("--vary", f"{key}: {_show(path[:i])} is not a table")
        if last:
            node[step] = value
        else:
            if step not in node:
                node[step] = {}
            node = node[step]


def _show(path: tuple[Step, ...]) -> str:
    out = ""
    for step in path:
        out += f"[{step}]" if isinstance(step, int) else (f".{step}" if out else step)
    return out


def with_values(doc: dict[str, Any], varies: list[Vary], values: tuple[Scalar, ...]) -> dict:
    """A deep copy of ``doc`` with each varied key set to its value."""
    out = copy.deepcopy(doc)
    for v, x in zip(varies, values):
        set_path(out, v.key, v.path, x)
    return out
