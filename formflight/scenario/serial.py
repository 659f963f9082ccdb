"""A scenario as stored plain data: the swarm's entries serialised once for the scenarios
that share them, the stored graph read as arrays, and the stored JSON parsed, all with the
garbage collector paused (plain numbers in lists make no cycles)."""

from __future__ import annotations

import contextlib
import gc
import json
import math
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

import numpy as np
import orjson

from ..core.graph import Graph
from ..errors import ScenarioError

#: the swarm's entries of :meth:`Scenario.to_json` as JSON, for the last few scenarios' parts
_SWARM_JSON: list[tuple[tuple[object, ...], dict[str, str]]] = []


def swarm_json(
    parts: tuple[object, ...], swarm_dict: Callable[[], dict[str, Any]]
) -> dict[str, str]:
    """A scenario's swarm entries (``swarm_dict()``: :meth:`~.model.Scenario._swarm_dict`)
    as JSON, entry by entry, made once for scenarios of the same ``parts`` (the same
    objects; arrays of the same bytes: a scenario keeps its own copies of the offsets and
    initial states)."""
    for known, texts in _SWARM_JSON:
        if all(map(same_part, known, parts)):
            return texts
    with gc_paused():
        texts = {k: dumps(v) for k, v in swarm_dict().items()}
    _SWARM_JSON[:] = [*_SWARM_JSON[-3:], (parts, texts)]
    return texts


def dumps(value: Any) -> str:
    """``json.dumps(value)`` for plain data holding float arrays (dicts, lists, strings,
    numbers, C-contiguous or not ``numpy`` arrays), the arrays read back to the same bits:
    by orjson, which writes each double as the shortest text that reads back as it (its
    exponents as ``1e-7`` where Python's ``repr`` writes ``1e-07``), 10-15 times faster
    than ``json`` for the swarm's arrays (3 s for 100,000 drones); an entry holding a NaN
    or an infinity (which JSON has no number for: orjson would write null) by the standard
    library (``NaN``, ``Infinity``, as ``json`` reads them)."""
    if not _finite(value):
        return json.dumps(_plain(value))
    return orjson.dumps(_contiguous(value), option=orjson.OPT_SERIALIZE_NUMPY).decode()


class Finite(NamedTuple):
    """Plain data known to hold finite numbers only (a graph's edges: their weights are
    validated), which :func:`dumps` writes without looking through it."""

    value: Any


def _finite(value: Any) -> bool:
    if isinstance(value, Finite):
        return True
    if isinstance(value, np.ndarray):
        return value.dtype.kind != "f" or bool(np.isfinite(value).all())
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(map(_finite, value.values()))
    if isinstance(value, list | tuple):
        return all(map(_finite, value))
    return True


def _contiguous(value: Any) -> Any:
    """For orjson: arrays C-contiguous; :class:`Finite` data given as it is."""
    return _arrays_mapped(value, np.ascontiguousarray, lambda v: v)


def _plain(value: Any) -> Any:
    """For ``json``: arrays as lists, :class:`Finite` data's too."""
    return _arrays_mapped(value, np.ndarray.tolist, _plain)


def _arrays_mapped(
    value: Any, array: Callable[[np.ndarray], Any], finite: Callable[[Any], Any]
) -> Any:
    """``value`` (plain data holding arrays) with ``array`` applied to each of its arrays
    and ``finite`` to the data of each :class:`Finite` in it."""
    if isinstance(value, Finite):
        return finite(value.value)
    if isinstance(value, np.ndarray):
        return array(value)
    if isinstance(value, dict):
        return {k: _arrays_mapped(v, array, finite) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_arrays_mapped(v, array, finite) for v in value]
    return value


def loads(text: str) -> Any:
    """The JSON ``text`` parsed: by orjson (3 times faster than ``json``), or, for a text
    with ``NaN`` or ``Infinity`` (which orjson refuses), by the standard library."""
    try:
        return orjson.loads(text)
    except orjson.JSONDecodeError:
        return json.loads(text)


def stored_graph(n: int, edges: list[Any]) -> Graph:
    """The graph of :meth:`Scenario.to_dict`'s ``(from, to, weight)`` edges: as arrays
    (0.7 s for the 400,000 edges of 100,000 drones, tuple by tuple); other forms edge by
    edge as :meth:`Graph.from_edges` takes them."""
    arr = np.array(edges, dtype=float) if edges and len(edges[0]) == 3 else None
    if arr is None or arr.ndim != 2 or arr.shape[1] != 3:
        return Graph.from_edges(n, [tuple(e) for e in edges])
    return Graph.from_arrays(n, arr[:, 0], arr[:, 1], arr[:, 2])


@contextlib.contextmanager
def gc_paused() -> Iterator[None]:
    """The cyclic garbage collector paused while plain data (numbers in lists: no cycles)
    is built, serialised or parsed: its collections, one per 700 new lists, took most of
    the time at 100,000 drones (``json.loads`` of the stored scenario 1.5 s, 0.6 s paused;
    ``to_dict``'s lists 1.3 s, 0.3 s paused)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def same_part(a: object, b: object) -> bool:
    """One part of two scenarios alike: the same object, or arrays of the same shape, dtype
    and bytes (a scenario keeps its own copies of the offsets and initial states; equal
    bytes give equal JSON, where ``-0.0 == 0.0`` would not)."""
    if a is b:
        return True
    if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
        return False
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def stored_dict(attrs: Any, source: str | None = None) -> dict[str, Any]:
    """The scenario (:meth:`Scenario.to_dict`) stored in a result's global attributes
    ``attrs`` (its ``scenario`` attribute, JSON); ``source`` names the file in errors."""
    text = attrs.get("scenario")
    if isinstance(text, bytes):
        text = text.decode("utf-8")
    if not isinstance(text, str):
        raise ScenarioError(
            "scenario", "the dataset has no 'scenario' attribute: not a formflight result", source
        )
    try:
        with gc_paused():
            out = loads(text)
    except ValueError as exc:
        raise ScenarioError("scenario", f"the attribute is not JSON ({exc})", source) from None
    if not isinstance(out, dict):
        raise ScenarioError("scenario", "the attribute is not a JSON object", source)
    return out
