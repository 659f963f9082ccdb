"""pydantic's validation errors in formflight's words: the dotted field path, what would be
valid, and a "did you mean" for a misspelt key or choice.
"""

from __future__ import annotations

import difflib
import types
import typing
from collections.abc import Sequence
from typing import Any

from pydantic import BaseModel, ValidationError

from ..errors import ScenarioError, quoted


def join(path: str, key: str | int) -> str:
    """``path`` extended by a key (``a.b``) or an index (``a[3]``)."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _unwrap(annotation: Any) -> Any:
    """Strip ``Optional``, ``Annotated`` (SkipValidation) and unions to the model type."""
    while True:
        origin = typing.get_origin(annotation)
        if origin is typing.Annotated:
            annotation = typing.get_args(annotation)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(annotation) if a is not type(None)]
            models = [a for a in args if isinstance(a, type) and issubclass(a, BaseModel)]
            lists = [a for a in args if typing.get_origin(a) is list]
            if len(args) == 1:
                annotation = args[0]
            elif models:
                annotation = models[0]
            elif lists:
                annotation = lists[0]
            else:
                return annotation
        else:
            return annotation


def _walk(model: type[BaseModel], loc: Sequence[str | int]) -> tuple[Any, Any]:
    """``(container type, FieldInfo of the last named field)`` at ``loc``."""
    cur: Any = model
    info = None
    for item in loc:
        cur = _unwrap(cur)
        if isinstance(item, int):
            args = typing.get_args(cur)
            cur = args[0] if typing.get_origin(cur) is list and args else None
        elif isinstance(cur, type) and issubclass(cur, BaseModel) and item in cur.model_fields:
            info = cur.model_fields[item]
            cur = info.annotation
        else:
            return None, info
    return _unwrap(cur), info


def _path(loc: Sequence[str | int]) -> str:
    out = ""
    for item in loc:
        out = join(out, item)
    return out


def shown(value: Any) -> str:
    """``value`` as an error message shows what it got."""
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, str):
        return f"{quoted(value)} (a string)"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, int | float):
        return quoted(value)
    return f"{quoted(value)} (a {type(value).__name__})"


_WANTED = {
    "float_type": "a number",
    "int_type": "an integer",
    "string_type": "a string",
    "bool_type": "true or false",
    "list_type": "a list",
    "model_type": "a table",
    "model_attributes_type": "a table",
    "dict_type": "a table",
}


def suggest(word: str, choices: Sequence[str]) -> str:
    """``"; did you mean 'x'?"`` when a choice is close to ``word``, else ``""``."""
    if len(word) > 100:  # no name is this long, and difflib's time grows with it
        return ""
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    if not close:
        lowered = {c.lower(): c for c in choices}
        if word.lower() in lowered:
            close = [lowered[word.lower()]]
    return f"; did you mean {close[0]!r}?" if close else ""


def _message(err: Any, model: type[BaseModel]) -> tuple[str, str]:
    loc = tuple(err["loc"])
    kind = err["type"]
    path = _path(loc)
    if kind == "extra_forbidden":
        parent, _ = _walk(model, loc[:-1])
        keys = (
            list(parent.model_fields)
            if isinstance(parent, type) and issubclass(parent, BaseModel)
            else []
        )
        key = str(loc[-1])
        hint = suggest(key, keys)
        valid = f" (valid keys here: {', '.join(keys)})" if keys else ""
        return path, f"unknown key {quoted(key)}{hint}{valid}"
    _, info = _walk(model, loc)
    desc = f" -- {info.description}" if info is not None and info.description else ""
    value = err.get("input")
    if kind == "missing":
        return path, f"is required but missing{desc}"
    if kind in _WANTED:
        hint = ""
        if kind in ("float_type", "int_type") and isinstance(value, str):
            try:
                float(value)
                hint = " (write the number without quotes)"
            except ValueError:
                pass
        return path, f"must be {_WANTED[kind]}, got {shown(value)}{hint}{desc}"
    if kind == "finite_number":
        return path, f"must be a finite number, got {quoted(value)}"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {
            "greater_than": ">",
            "greater_than_equal": ">=",
            "less_than": "<",
            "less_than_equal": "<=",
        }[kind]
        bound = next(iter(err.get("ctx", {}).values()), "?")
        return path, f"must be {op} {bound}, got {shown(value)}"
    if kind == "string_too_long" or (kind == "too_long" and isinstance(value, str)):
        most = err.get("ctx", {}).get("max_length", "?")
        return path, f"is too long ({len(value)} characters; at most {most}){desc}"
    if kind == "too_long":
        most = err.get("ctx", {}).get("max_length", "?")
        return path, f"has too many entries (at most {most}){desc}"
    if kind == "literal_error":
        expected = str(err.get("ctx", {}).get("expected", ""))
        choices = [c.strip().strip("'") for c in expected.replace(" or ", ", ").split(",")]
        hint = suggest(str(value), choices) if isinstance(value, str) else ""
        return path, f"must be one of {expected}, got {shown(value)}{hint}"
    if kind == "value_error":  # a validator's own message, without pydantic's prefix
        return path, str(err.get("ctx", {}).get("error", err["msg"]))
    return path, f"{err['msg']}{desc}"


_M = typing.TypeVar("_M", bound=BaseModel)


def _under(prefix: str, path: str) -> str:
    """The field ``path`` of a table found at ``prefix``."""
    if not prefix or not path:
        return path or prefix
    return f"{prefix}{path}" if path.startswith("[") else join(prefix, path)


def validate_model(model: type[_M], data: Any, prefix: str = "", source: str | None = None) -> _M:
    """``model.model_validate(data)`` with every error as one :class:`ScenarioError`."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
        msgs = []
        for e in errors:
            path, msg = _message(e, model)
            msgs.append((_under(prefix, path), msg))
        first_path, first_msg = msgs[0]
        more = [f"{p}: {m}" for p, m in msgs[1:6]]
        if len(msgs) > 6:
            more.append(f"... and {len(msgs) - 6} more")
        text = first_msg + "".join(f"; also {m}" for m in more)  # one line
        raise ScenarioError(first_path, text, source) from None
