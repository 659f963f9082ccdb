"""Reading a scenario file: its syntax (TOML or YAML) into plain data, with bounded work.

TOML is read by ``tomllib``; YAML by a safe loader (libyaml's when installed) that rejects
duplicate keys and reads ``1e-8`` as a number. Before anything is parsed, a file must be
at most :data:`MAX_FILE_BYTES`; a YAML file's events are counted first so that nesting
beyond :data:`MAX_DEPTH` and aliases that expand beyond :data:`MAX_VALUES` values (a
"billion laughs") are refused before they are built. Nulls, keys that are not names,
numbers beyond ``MAX_ABS`` and documents deeper or larger than those limits are rejected,
each as a :class:`ScenarioError` naming the file and the dotted field path.
"""

from __future__ import annotations

import logging
import math
import os
import re
import stat
import tomllib
from pathlib import Path
from typing import Any

import h5netcdf
import numpy as np
import yaml

from ..errors import ScenarioError, quoted, shorten
from .messages import join
from .schema import MAX_ABS

log = logging.getLogger(__name__)

#: Largest scenario file read, in bytes (1 MiB); large swarms are described by generators.
MAX_FILE_BYTES = 1 << 20
#: Deepest nesting of tables and lists (the schema itself needs 5 levels).
MAX_DEPTH = 32
#: Most values (tables, lists and scalars) in a document, counted after YAML aliases.
MAX_VALUES = 500_000

_SafeLoader: type[yaml.SafeLoader] = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _StrictYamlLoader(_SafeLoader):  # type: ignore[valid-type,misc]
    """A safe loader that rejects duplicate keys instead of keeping the last one, and reads
    ``1e-8`` as a number (YAML 1.1 wants ``1.0e-8``)."""


_StrictYamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def _construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    out: dict[Any, Any] = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        if not isinstance(key, str | int | float | bool):  # a list or table as a key
            mark = key_node.start_mark
            raise yaml.constructor.ConstructorError(
                None, None, "a key must be a name, not a list or a table", mark
            )
        if key in out:
            mark = key_node.start_mark
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r} (line {mark.line + 1})", mark
            )
        out[key] = loader.construct_object(value_node, deep=True)
    return out


_StrictYamlLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping
)

FORMATS = {".toml": "toml", ".yaml": "yaml", ".yml": "yaml"}
#: The suffix of a result file, whose stored scenario ``formflight run`` re-flies.
RESULT_SUFFIX = ".nc"


#: The largest scenario a result file may store (its JSON ``scenario`` attribute, bytes):
#: a stored scenario lists every drone's matrices, so it outgrows its scenario file (about
#: 12 MB at 10,000 drones); beyond this it is not read.
MAX_STORED_BYTES = 256 << 20


def read_result_attrs(path: str | Path) -> dict[str, Any]:
    """The global attributes of the result file (netCDF) ``path``; a file that is not a
    regular one, is damaged, or stores a scenario beyond the limits (its size, nesting)
    is refused with a :class:`ScenarioError`."""
    src = str(path)
    regular_file(Path(path), src)
    try:
        with h5netcdf.File(path, "r") as f:
            attrs = dict(f.attrs)
    except FileNotFoundError:
        raise ScenarioError("file", "no such file", src) from None
    except OSError as exc:
        raise ScenarioError(
            "file", f"cannot be read as a netCDF result ({exc.strerror or exc})", src
        ) from None
    except (KeyError, AttributeError, RuntimeError, ValueError, TypeError) as exc:
        raise ScenarioError(
            "file", f"is a damaged netCDF result ({type(exc).__name__}: {shorten(str(exc))})", src
        ) from None
    check_stored(attrs.get("scenario"), src)
    return attrs


def check_stored(text: Any, source: str) -> None:
    """Refuse a stored scenario larger than :data:`MAX_STORED_BYTES` or nested deeper than
    :data:`MAX_DEPTH` (bounded from its brackets, before JSON's recursive parser sees it;
    its leader's size is :func:`~.model.stored_scenario`'s to bound, once it is parsed)."""
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    if not isinstance(text, str):
        return  # (stored_dict says what is missing)
    if len(text) > MAX_STORED_BYTES:
        raise ScenarioError(
            "scenario",
            f"the stored scenario is {len(text):,} bytes; at most {MAX_STORED_BYTES:,}",
            source,
        )
    if nesting(text) > MAX_DEPTH:
        raise ScenarioError("scenario", f"the stored scenario is nested more than {MAX_DEPTH} "
                            "levels deep", source)  # fmt: skip


#: each bracket's step in depth: +1 for ``[`` and ``{``, -1 for ``]`` and ``}``
_STEPS = np.zeros(256, dtype=np.int8)
_STEPS[np.frombuffer(b"[{", dtype=np.uint8)] = 1
_STEPS[np.frombuffer(b"]}", dtype=np.uint8)] = -1
#: every byte but the brackets (deleted before the brackets are counted)
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")


def nesting(text: str) -> int:
    """The deepest the brackets of ``text`` nest (0: none), strings' brackets counted too:
    a bound on what a JSON parser recurses into. The brackets alone are kept first
    (``bytes.translate``: a few per cent of the text), then counted (a table look-up per
    byte of the whole text took 0.5 s for the 61 MB stored scenario of 100,000 drones)."""
    brackets = text.encode("utf-8").translate(None, _NOT_BRACKETS)
    step = _STEPS[np.frombuffer(brackets, dtype=np.uint8)].astype(np.int32)
    return int(np.cumsum(step).max()) if step.size else 0


def file_format(path: Path, field: str = "file", source: str | None = None) -> str:
    """``"toml"`` or ``"yaml"`` by the suffix of ``path``; else an error naming ``field``."""
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ScenarioError(
            field, f"unknown file type {path.suffix!r}; use .toml, .yaml or .yml", source
        )
    return fmt


def _too_large(size: int, source: str | None) -> ScenarioError:
    return ScenarioError(
        "file",
        f"is {size:,} bytes; scenario files are limited to {MAX_FILE_BYTES:,} bytes "
        "(describe large swarms with graph generators and formation shapes)",
        source,
    )


def regular_file(path: Path, source: str | None = None) -> None:
    """Refuse ``path`` unless it is a regular file (a FIFO or a device would block the
    reading or never end; a folder cannot be read), before it is opened."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise ScenarioError("file", "no such file", source) from None
    except OSError as exc:
        raise ScenarioError("file", f"cannot be read ({exc.strerror or exc})", source) from None
    if not stat.S_ISREG(mode):
        kind = "a folder" if stat.S_ISDIR(mode) else "not a regular file (a FIFO, socket or device)"
        raise ScenarioError("file", f"is {kind}; give a scenario or result file", source)


def read_bytes(path: str | Path) -> bytes:
    """The bytes of a regular file, at most :data:`MAX_FILE_BYTES` whatever it claims to
    be; a :class:`ScenarioError` on field ``file`` otherwise."""
    p = Path(path)
    src = str(path)
    regular_file(p, src)
    try:
        with p.open("rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size > MAX_FILE_BYTES:
                raise _too_large(size, src)
            data = fh.read(MAX_FILE_BYTES + 1)  # a device or a growing file lies about its size
    except FileNotFoundError:
        raise ScenarioError("file", "no such file", src) from None
    except OSError as exc:
        raise ScenarioError("file", f"cannot be read ({exc.strerror or exc})", src) from None
    if len(data) > MAX_FILE_BYTES:
        raise _too_large(len(data), src)
    return data


def read_document(path: str | Path) -> dict[str, Any]:
    """The file's contents as plain data (dicts, lists, numbers, strings, booleans).

    Only a regular file is read, and at most :data:`MAX_FILE_BYTES` of it, whatever the
    file claims to be (:func:`read_bytes`).
    """
    src = str(path)
    fmt = file_format(Path(path), "file", src)
    data = read_bytes(path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            "file", f"is not UTF-8 text ({exc.reason} at byte {exc.start})", src
        ) from None
    log.debug("read %s: %s, %d bytes", src, fmt, len(data))
    return parse_text(text, fmt, src)


def parse_text(text: str, fmt: str, source: str | None = None) -> dict[str, Any]:
    """Parse TOML (``fmt="toml"``) or YAML text into plain data, within the limits above."""
    if len(text) > MAX_FILE_BYTES:
        raise _too_large(len(text), source)
    if fmt == "toml":
        doc = _parse_toml(text, source)
    else:
        doc = _parse_yaml(text, source)
    check_plain_data(doc, source)
    return doc


def _too_deep(field: str, source: str | None) -> ScenarioError:
    return ScenarioError(
        field, f"is nested more than {MAX_DEPTH} levels deep (tables or lists)", source
    )


def _unreadable_number(exc: ValueError, source: str | None) -> ScenarioError:
    digits = re.search(r"value has (\d+) digits", str(exc))
    size = f" ({digits.group(1)} digits)" if digits else ""
    return ScenarioError("file", f"holds an integer too long to read{size}", source)


def _parse_toml(text: str, source: str | None) -> Any:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("TOML syntax", str(exc), source) from None
    except RecursionError:  # tomllib is pure Python: the stack unwinds cleanly
        raise _too_deep("file", source) from None
    except ValueError as exc:  # an integer beyond Python's 4300-digit conversion limit
        raise _unreadable_number(exc, source) from None


def _yaml_error(exc: yaml.YAMLError, source: str | None) -> ScenarioError:
    mark = getattr(exc, "problem_mark", None)
    where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
    problem = getattr(exc, "problem", None) or str(exc)
    return ScenarioError("YAML syntax", f"{problem}{where}", source)


def _yaml_budget(text: str, source: str | None) -> None:
    """Refuse YAML nested beyond :data:`MAX_DEPTH`, expanding beyond :data:`MAX_VALUES`
    values through aliases, or with an alias inside the node it names (a cycle), from
    the parser's events alone (the parser keeps its own stack: no recursion)."""
    open_nodes: list[tuple[str | None, int]] = []  # (anchor, value count at its start)
    sizes: dict[str, int] = {}  # anchor -> values it expands to
    count = 0
    for ev in yaml.parse(text, Loader=_SafeLoader):
        if isinstance(ev, yaml.CollectionStartEvent):
            count += 1
            open_nodes.append((ev.anchor, count))
            if len(open_nodes) > MAX_DEPTH:
                raise _too_deep("file", source)
        elif isinstance(ev, yaml.CollectionEndEvent):
            anchor, start = open_nodes.pop()
            if anchor is not None:
                sizes[anchor] = count - start + 1
        elif isinstance(ev, yaml.ScalarEvent):
            count += 1
            if ev.anchor is not None:
                sizes[ev.anchor] = 1
        elif isinstance(ev, yaml.AliasEvent):
            if any(anchor == ev.anchor for anchor, _ in open_nodes):
                raise ScenarioError(
                    "file",
                    f"the YAML alias *{_anchor(ev.anchor)} refers to a node that "
                    "contains it (a cycle)",
                    source,
                )
            count += sizes.get(ev.anchor or "", 1)
        if count > MAX_VALUES:
            raise ScenarioError(
                "file",
                f"expands to more than {MAX_VALUES:,} values (YAML aliases repeat what they "
                "name; write the values out or use fewer aliases)",
                source,
            )


def _anchor(name: str | None) -> str:
    return quoted(name or "")[1:-1]


def _parse_yaml(text: str, source: str | None) -> Any:
    try:
        _yaml_budget(text, source)
        return yaml.load(text, Loader=_StrictYamlLoader)  # a SafeLoader
    except ScenarioError:
        raise
    except yaml.YAMLError as exc:
        raise _yaml_error(exc, source) from None
    except RecursionError:  # pragma: no cover - the budget above keeps nesting shallow
        raise _too_deep("file", source) from None
    except ValueError as exc:  # an integer beyond Python's 4300-digit conversion limit
        raise _unreadable_number(exc, source) from None


def check_plain_data(doc: Any, source: str | None = None) -> None:
    """Raise unless ``doc`` is a table with no null, no key that is not a name, no number
    beyond ``MAX_ABS``, no nesting beyond :data:`MAX_DEPTH` and at most
    :data:`MAX_VALUES` values anywhere in it (walked with an explicit stack, depth first)."""
    if not isinstance(doc, dict):
        raise ScenarioError(
            "file", "must hold a table of sections (simulation, leader, graph, ...)", source
        )
    stack: list[tuple[Any, str, int]] = [(doc, "", 0)]
    count = 0
    while stack:
        obj, path, depth = stack.pop()
        count += 1
        if count > MAX_VALUES:
            raise ScenarioError("file", f"holds more than {MAX_VALUES:,} values", source)
        if depth > MAX_DEPTH:
            raise _too_deep(path, source)
        _check_value(obj, path, source)
        if isinstance(obj, dict):
            items = list(obj.items())
            for k, _ in items:
                if not isinstance(k, str):
                    raise ScenarioError(
                        join(path, quoted(k)), f"keys must be names, got {quoted(k)}", source
                    )
            stack.extend((v, join(path, k), depth + 1) for k, v in reversed(items))
        elif isinstance(obj, list):
            stack.extend((v, join(path, i), depth + 1) for i, v in reversed(list(enumerate(obj))))


def _check_value(obj: Any, path: str, source: str | None) -> None:
    if obj is None:
        raise ScenarioError(
            path or "file", "is empty (null); give a value or remove the key", source
        )
    if isinstance(obj, bool):
        return
    if isinstance(obj, int):  # exact: math.isfinite would overflow on a 400-digit integer
        too_large = abs(obj) > MAX_ABS
    elif isinstance(obj, float):
        too_large = math.isfinite(obj) and abs(obj) > MAX_ABS
    else:
        return
    if too_large:
        raise ScenarioError(
            path or "file",
            f"{quoted(obj) if isinstance(obj, int) else format(obj, 'g')} is too large: "
            f"every number must be within +/-{MAX_ABS:g}",
            source,
        )
