"""Files a scenario refers to: read beside the scenario file, or from a shipped bundle.

A scenario may name another file (``[plant] vehicle = "my_quad.toml"``, a parameter file
relative to the scenario file). ``formflight run`` reads it from the disk; a campaign's
workers may run on other machines, so the campaign's client reads every such file once
(:func:`read_bundle`), puts the contents' hashes in the point's hash, and ships the bytes
with the point; the worker builds the scenario inside :func:`bundled`, where
:func:`referenced_document` reads from the bundle and never from the disk.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Any

from ..errors import ScenarioError
from ..plants import VEHICLES
from .read import file_format, parse_text, read_bytes, read_document
from .values import Ctx

#: the bundle the scenario being built reads its files from (None: the disk)
_BUNDLE: ContextVar[Mapping[str, bytes] | None] = ContextVar("formflight_bundle", default=None)


def references(doc: Mapping[str, Any]) -> list[tuple[str, str]]:
    """The files ``doc`` names, as ``(field, name as written)``: a RotorPy plant's vehicle
    when it is not one of :data:`~formflight.plants.VEHICLES`, and the points files of a
    show's ``[[formation.schedule]]`` entries."""
    out: list[tuple[str, str]] = []
    plant = doc.get("plant")
    if isinstance(plant, Mapping) and plant.get("model") == "rotorpy":
        vehicle = plant.get("vehicle")
        if isinstance(vehicle, str) and vehicle and vehicle not in VEHICLES:
            out.append(("plant.vehicle", vehicle))
    formation = doc.get("formation")
    schedule = formation.get("schedule") if isinstance(formation, Mapping) else None
    for k, entry in enumerate(schedule if isinstance(schedule, list) else []):
        name = entry.get("file") if isinstance(entry, Mapping) else None
        if isinstance(name, str) and name:
            out.append((f"formation.schedule[{k}].file", name))
    return out


def beside(source: str | None, name: str) -> Path:
    """Where ``name`` is when the scenario file is ``source`` (the working folder for a
    document that has no file)."""
    base = Path(source).parent if source else Path.cwd()
    return base / name


def _read_bytes(field: str, path: Path, source: str | None) -> bytes:
    """:func:`~formflight.scenario.read.read_bytes`, its error naming ``field``."""
    try:
        return read_bytes(path)
    except ScenarioError as exc:
        raise ScenarioError(field, f"{path}: {exc.message}", source) from None


def read_bundle(
    doc: Mapping[str, Any], source: str | None, cache: dict[Path, bytes] | None = None
) -> dict[str, bytes]:
    """Every file ``doc`` names, read relative to ``source``: name as written -> bytes.
    ``cache`` (resolved path -> bytes) lets many points share one read."""
    out: dict[str, bytes] = {}
    for field, name in references(doc):
        path = beside(source, name)
        if not path.is_file():
            continue  # the scenario's own check names the field and what was looked for
        key = Path(os.path.realpath(path))
        if cache is not None and key in cache:
            out[name] = cache[key]
            continue
        data = _read_bytes(field, path, source)
        if cache is not None:
            cache[key] = data
        out[name] = data
    return out


def hashes(bundle: Mapping[str, bytes]) -> dict[str, str]:
    """SHA-256 of each file of a bundle: what a campaign's point hash includes."""
    return {name: hashlib.sha256(data).hexdigest() for name, data in sorted(bundle.items())}


def bundle_active() -> bool:
    """Whether the scenario being built reads its files from a bundle."""
    return _BUNDLE.get() is not None


@contextmanager
def bundled(bundle: Mapping[str, bytes]) -> Iterator[None]:
    """Within: the scenario's files come from ``bundle`` (name as written -> bytes)."""
    token = _BUNDLE.set(dict(bundle))
    try:
        yield
    finally:
        _BUNDLE.reset(token)


def referenced_document(ctx: Ctx, field: str, name: str) -> dict[str, Any]:
    """The document in the file ``name`` that the scenario's ``field`` names: from the
    bundle inside :func:`bundled`, else from the disk beside the scenario file."""
    bundle = _BUNDLE.get()
    if bundle is None:
        path = beside(ctx.source, name)
        if not path.is_file():
            raise ctx.error(field, f"{name!r} is not a file (looked for {path})")
        try:
            return read_document(path)
        except ScenarioError as exc:
            raise ctx.error(field, f"{path}: {exc.message}") from None
    if name not in bundle:
        raise ctx.error(field, f"{name!r} is not a file the campaign's client could read")
    try:
        fmt = file_format(Path(name), field, name)
        return parse_text(bundle[name].decode("utf-8"), fmt, name)
    except UnicodeDecodeError as exc:
        raise ctx.error(field, f"{name}: is not UTF-8 text ({exc.reason})") from None
    except ScenarioError as exc:
        raise ctx.error(field, f"{name}: {exc.message}") from None


def referenced_bytes(ctx: Ctx, field: str, name: str) -> bytes:
    """The bytes of the file ``name`` that the scenario's ``field`` names (a show's points):
    from the bundle inside :func:`bundled`, else from the disk beside the scenario file
    (an absolute ``name`` as it is)."""
    bundle = _BUNDLE.get()
    if bundle is None:
        return _read_bytes(field, beside(ctx.source, name), ctx.source)
    if name not in bundle:
        raise ctx.error(field, f"{name!r} is not a file the campaign's client could read")
    return bundle[name]
