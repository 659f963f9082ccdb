"""Reading a scenario file: its syntax (TOML or YAML) into plain data.

TOML is read by ``tomllib``; YAML by a safe loader that rejects duplicate keys and reads
``1e-8`` as a number. Nulls, keys that are not names and numbers beyond ``MAX_ABS`` are
rejected here, each as a :class:`ScenarioError` naming the file and the dotted field path.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any

import yaml

from ..errors import ScenarioError
from .messages import join
from .schema import MAX_ABS


class _StrictYamlLoader(yaml.SafeLoader):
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


def file_format(path: Path, field: str = "file", source: str | None = None) -> str:
    """``"toml"`` or ``"yaml"`` by the suffix of ``path``; else an error naming ``field``."""
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ScenarioError(
            field, f"unknown file type {path.suffix!r}; use .toml, .yaml or .yml", source
        )
    return fmt


def read_document(path: str | Path) -> dict[str, Any]:
    """The file's contents as plain data (dicts, lists, numbers, strings, booleans)."""
    p = Path(path)
    src = str(path)
    fmt = file_format(p, "file", src)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError("file", "no such file", src) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError("file", f"cannot be read ({exc})", src) from None
    return parse_text(text, fmt, src)


def parse_text(text: str, fmt: str, source: str | None = None) -> dict[str, Any]:
    """Parse TOML (``fmt="toml"``) or YAML text into plain data."""
    if fmt == "toml":
        try:
            doc: Any = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError("TOML syntax", str(exc), source) from None
    else:
        try:
            doc = yaml.load(text, Loader=_StrictYamlLoader)  # a SafeLoader
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
            problem = getattr(exc, "problem", None) or str(exc)
            raise ScenarioError("YAML syntax", f"{problem}{where}", source) from None
    check_plain_data(doc, source)
    return doc


def check_plain_data(doc: Any, source: str | None = None) -> None:
    """Raise unless ``doc`` is a table with no null, no key that is not a name and no
    number beyond ``MAX_ABS`` anywhere in it."""
    if not isinstance(doc, dict):
        raise ScenarioError(
            "file", "must hold a table of sections (simulation, leader, graph, ...)", source
        )
    _reject_nulls_and_odd_keys(doc, "", source)


def _reject_nulls_and_odd_keys(obj: Any, path: str, source: str | None) -> None:
    if obj is None:
        raise ScenarioError(
            path or "file", "is empty (null); give a value or remove the key", source
        )
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not isinstance(k, str):
                raise ScenarioError(join(path, str(k)), f"keys must be names, got {k!r}", source)
            _reject_nulls_and_odd_keys(v, join(path, k), source)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _reject_nulls_and_odd_keys(v, join(path, i), source)
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        if math.isfinite(obj) and abs(obj) > MAX_ABS:
            raise ScenarioError(
                path or "file",
                f"{obj:g} is too large: every number must be within +/-{MAX_ABS:g}",
                source,
            )
