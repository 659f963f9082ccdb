"""Fixed-width plain-text tables: the one formatter behind every table formflight prints."""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

_SPEC = re.compile(r"^(?P<align>[<>^])?(?P<width>\d+)")


def _head_spec(spec: str) -> str:
    """The alignment and width of a cell format spec (``'>11.4g'`` -> ``'>11'``)."""
    m = _SPEC.match(spec)
    if m is None:
        raise ValueError(f"column format {spec!r} must start with an alignment and a width")
    return f"{m['align'] or '<'}{m['width']}"


def format_table(
    columns: Sequence[tuple[str, str]],
    rows: Iterable[Sequence[object]],
    indent: str = "",
) -> str:
    """A header, a rule of dashes and one line per row.

    ``columns`` are ``(title, spec)`` pairs; ``spec`` is a format spec that starts with an
    alignment and width (``'<22'``, ``'>11.4g'``): the cells of that column are formatted
    with it and the title with its alignment and width; a ``None`` cell shows ``-``.
    ``indent`` prefixes every line.
    """
    head = indent + " ".join(f"{title:{_head_spec(spec)}}" for title, spec in columns)
    lines = [head, indent + "-" * (len(head) - len(indent))]
    for row in rows:
        if len(row) != len(columns):
            raise ValueError(f"a row has {len(row)} cells for {len(columns)} columns")
        lines.append(indent + " ".join(_cell(v, spec) for v, (_, spec) in zip(row, columns)))
    return "\n".join(lines)


def _cell(value: object, spec: str) -> str:
    return f"{'-':{_head_spec(spec)}}" if value is None else f"{value:{spec}}"
