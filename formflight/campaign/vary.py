"""``--vary KEY=VALUES``: a dotted path into a scenario document and the values it takes.

``KEY`` is a dotted path (``gains.kappa``, ``graph.generator.p``) with optional list
indices (``formation.offsets[2][0]``); ``VALUES`` is a comma list (``0.5,1,2``), a linear
range ``a:b:n`` (``n`` values from ``a`` to ``b`` inclusive), ``log:a:b:n`` (``n``
values spaced evenly in log scale, ``a, b > 0``) or a JSON array whose items may be lists
or tables (``drones.u_max=[[5,5,5,8,8],[10,10,10,20,20]]``). Comma-list items are read as
integers, then numbers, then ``true``/``false``, otherwise kept as text
(``simulation.mode=continuous,sampled``).

Linked keys: ``KEY=VALUES & KEY2=VALUES2`` (one ``--vary``) moves ``KEY2`` with ``KEY``,
value by value (both lists have the same length): one dimension, named by ``KEY``, with
``KEY2`` as a second coordinate along it (``drones.dE.std=0.1:1:5 & drones.dGamma.std=
0.05:0.5:5`` scales both uncertainties together).
"""

from __future__ import annotations

import copy
import json
import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ScenarioError

Scalar = int | float | bool | str
#: a value a key takes: a scalar, or (JSON-array VALUES, the Python API) a list or table
Value = Any

_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")
_INDEX = re.compile(r"\[(\d+)\]")
_FIX = (
    "write --vary KEY=VALUES with KEY a dotted scenario path (gains.kappa, "
    "formation.offsets[2][0]) and VALUES a list 0.5,1,2, a range a:b:n, log:a:b:n or a "
    "JSON array [[1,2],[3,4]]; link keys that move together with ' & '"
)
#: joins linked ``KEY=VALUES`` specs in one ``--vary``
LINK = "&"

Step = str | int  # a table key or a list index


@dataclass(frozen=True)
class Vary:
    """One varied key: its text, its path (keys and indices) and its values; ``linked``:
    keys that take their k-th value whenever this one takes its k-th (one dimension)."""

    key: str
    path: tuple[Step, ...]
    values: tuple[Value, ...]
    linked: tuple[Vary, ...] = ()

    @property
    def keys(self) -> tuple[str, ...]:
        """This key and its linked keys."""
        return (self.key, *(v.key for v in self.linked))

    def members(self) -> tuple[Vary, ...]:
        """This key and its linked keys, each without links."""
        return (Vary(self.key, self.path, self.values), *self.linked)

    def coordinate(self) -> tuple[Scalar, ...]:
        """The values as a coordinate: themselves when scalars, else their JSON text."""
        return coordinate(self.values)


def coordinate(values: tuple[Value, ...]) -> tuple[Scalar, ...]:
    """Scalars as they are; lists and tables as compact JSON text (one coordinate dtype)."""
    if all(isinstance(v, int | float | bool | str) for v in values):
        return values
    return tuple(json.dumps(v, separators=(",", ":")) for v in values)


def text_of(value: Value) -> str:
    """A value as the point labels show it."""
    if isinstance(value, int | float | bool | str):
        return f"{value:.6g}" if isinstance(value, float) else str(value)
    return json.dumps(value, separators=(",", ":"))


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


def _json_values(text: str, spec: str) -> tuple[Value, ...]:
    try:
        values = json.loads(spec)
    except json.JSONDecodeError as exc:
        raise _error(text, f"the JSON array does not parse ({exc.msg} at {exc.pos})") from None
    if not isinstance(values, list):
        raise _error(text, "a JSON VALUES must be an array [v1, v2, ...]")
    return _checked(text, values)


def _finite(value: Value) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    return True


def _checked(text: str, values: list[Value]) -> tuple[Value, ...]:
    if not values:
        raise _error(text, "there are no values")
    for v in values:
        if v is None or not isinstance(v, int | float | bool | str | list | dict):
            raise _error(text, f"{v!r} is not a number, true/false, a text, a list or a table")
        if not _finite(v):
            raise _error(text, f"{v!r} holds a number that is not finite")
    seen = [json.dumps(v, sort_keys=True) for v in values]
    if len(set(seen)) != len(seen):
        raise _error(text, "a value is repeated")
    return tuple(values)


def _one(text: str, part: str) -> Vary:
    key, sep, spec = part.partition("=")
    key, spec = key.strip(), spec.strip()
    if not sep or not key:
        raise _error(text, "there is no KEY=")
    if not spec:
        raise _error(text, "there are no VALUES after '='")
    path = parse_key(key, text)
    if spec.startswith("["):
        return Vary(key, path, _json_values(text, spec))
    if ":" in spec:
        values = _range(text, spec)
    else:
        items = [s.strip() for s in spec.split(",")]
        if any(not s for s in items):
            raise _error(text, "an empty value in the list")
        values = tuple(_scalar(s) for s in items)
    return Vary(key, path, _checked(text, list(values)))


def link(text: str, parts: list[Vary]) -> Vary:
    """The first of ``parts`` with the others linked to it (same number of values)."""
    head, rest = parts[0], parts[1:]
    keys = [p.key for p in parts]
    if len(set(keys)) != len(keys):
        raise _error(text, "a key is linked to itself")
    for p in rest:
        if len(p.values) != len(head.values):
            raise _error(
                text,
                f"linked keys need as many values each: {head.key} has {len(head.values)}, "
                f"{p.key} has {len(p.values)}",
            )
    return Vary(head.key, head.path, head.values, tuple(rest))


def parse_vary(text: str) -> Vary:
    """``"gains.kappa=0.5,1,2"`` -> :class:`Vary` (``"A=... & B=..."``: B linked to A); bad
    syntax is a :class:`ScenarioError`."""
    parts = [_one(text, p) for p in _split_links(text)]
    return link(text, parts)


def _split_links(text: str) -> list[str]:
    """``text`` cut at the ``&`` outside JSON arrays and texts."""
    parts, depth, start, quoted = [], 0, 0, False
    for i, ch in enumerate(text):
        if ch == '"':
            quoted = not quoted
        elif not quoted and ch in "[{":
            depth += 1
        elif not quoted and ch in "]}":
            depth -= 1
        elif ch == LINK and depth == 0 and not quoted:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return parts


def as_vary(key: str | tuple[str, ...], values: Any) -> Vary:
    """A ``vary={key: values}`` entry of the Python API: a list of values (scalars, lists,
    tables) or a VALUES text; a tuple of keys with a tuple of value lists links them."""
    if isinstance(key, tuple):
        if not key:
            raise _error(str(key), "an empty tuple of keys")
        lists = isinstance(values, tuple | list) and all(
            isinstance(v, str | list | tuple | np.ndarray) for v in values
        )
        if not lists or len(values) != len(key):
            raise _error(
                f"{key}={values!r}", f"linked keys {key} need a tuple of {len(key)} value lists"
            )
        text = " & ".join(f"{k}={v!r}" for k, v in zip(key, values))
        return link(text, [as_vary(k, v) for k, v in zip(key, values)])
    if isinstance(values, str):
        return parse_vary(f"{key}={values}")
    if not isinstance(values, list | tuple | np.ndarray):
        raise _error(f"{key}={values!r}", "give a list of values (or a VALUES text)")
    items = list(values.tolist() if isinstance(values, np.ndarray) else values)
    text = f"{key}={items}"
    items = [x.tolist() if isinstance(x, np.ndarray | np.generic) else x for x in items]
    return Vary(key, parse_key(key, text), _checked(text, items))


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


def with_values(doc: dict[str, Any], varies: list[Vary], index: tuple[int, ...]) -> dict:
    """A deep copy of ``doc`` with each varied key (and its linked keys) set to its
    ``index``-th value."""
    out = copy.deepcopy(doc)
    for v, i in zip(varies, index):
        for m in v.members():
            set_path(out, m.key, m.path, copy.deepcopy(m.values[i]))
    return out
