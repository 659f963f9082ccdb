"""The campaign's points: the Cartesian product of the varied values, times the samples.

Monte Carlo (``samples > 1``): every seeded random draw of the document, i.e. every table
with a ``seed`` key (``drones.dE = {distribution = ..., seed = ...}``, ``plant.wind``,
``graph.generator``, ``formation`` jitter) and the ``[network]`` table (whose ``seed``
defaults to 0), gets a new seed per sample, drawn from ``numpy.random.SeedSequence``
of ``(seed, sample, the table's path)``: deterministic, and the same for every grid point
so that the points of one sample differ only in the varied keys.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..scenario.files import hashes, read_bundle
from .vary import Value, Vary, text_of, with_values

#: the largest seed given to a table (the smallest limit of any ``seed`` field, Dryden's)
_SEED_LIMIT = 2**31


@dataclass(frozen=True)
class Point:
    """One run of the campaign: its position in the grid, its values and its document."""

    index: tuple[int, ...]  # one per varied key, then the sample (when samples > 1)
    values: tuple[Value, ...]  # one per varied key (its linked keys are in ``doc``)
    sample: int
    doc: dict[str, Any]
    digest: str  # content hash of the resolved document (and of the files it names)
    #: the files the document names (name as written -> contents), shipped with the point
    files: dict[str, bytes] = field(default_factory=dict, repr=False, compare=False)

    def label(self, varies: list[Vary]) -> str:
        """``gains.kappa=0.5, sample=3``; linked keys follow their key in parentheses."""
        parts = []
        for v, i in zip(varies, self.index):
            text = f"{v.key}={text_of(v.values[i])}"
            if v.linked:
                text += " (" + ", ".join(f"{m.key}={text_of(m.values[i])}" for m in v.linked)
                text += ")"
            parts.append(text)
        return ", ".join([*parts, f"sample={self.sample}"] if self.sample >= 0 else parts)


def digest(doc: dict[str, Any], files: dict[str, str] | None = None) -> str:
    """SHA-256 (first 32 hex digits) of ``json.dumps(doc, sort_keys=True)``; with
    ``files`` (name -> SHA-256 of its contents, :func:`~formflight.scenario.files.hashes`)
    of the document and those hashes, so that a changed parameter file is a new point."""
    data: Any = doc if not files else {"document": doc, "files": files}
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _seed_for(seed: int, sample: int, path: str) -> int:
    words = [int(b) for b in hashlib.sha256(path.encode()).digest()[:8]]
    ss = np.random.SeedSequence([seed, sample, *words])
    return int(ss.generate_state(1, np.uint64)[0] % _SEED_LIMIT)


def seeded_tables(doc: Any, path: str = "") -> list[tuple[str, dict[str, Any]]]:
    """Every table of ``doc`` that holds a random draw's ``seed`` (and ``network``)."""
    out: list[tuple[str, dict[str, Any]]] = []
    if isinstance(doc, dict):
        if "seed" in doc or path == "network":
            out.append((path, doc))
        for k, v in doc.items():
            out += seeded_tables(v, f"{path}.{k}" if path else str(k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += seeded_tables(v, f"{path}[{i}]")
    return out


def reseed(doc: dict[str, Any], seed: int, sample: int) -> None:
    """Give every seeded table of ``doc`` (in place) the seed of ``sample``."""
    for path, table in seeded_tables(doc):
        table["seed"] = _seed_for(seed, sample, path)


def points(
    base: dict[str, Any],
    varies: list[Vary],
    samples: int,
    seed: int,
    source: str | None = None,
) -> list[Point]:
    """Every point, in C order of (varied keys..., sample); the files a point's document
    names are read here, relative to ``source`` (each file once)."""
    cache: dict[Path, bytes] = {}
    grids = [range(len(v.values)) for v in varies]
    sample_range = range(samples) if samples > 1 else [-1]
    out = []
    for idx in itertools.product(*grids):
        values = tuple(v.values[i] for v, i in zip(varies, idx))
        doc0 = with_values(base, varies, idx)
        for s in sample_range:
            doc = copy.deepcopy(doc0)
            if s >= 0:
                reseed(doc, seed, s)
            full = (*idx, s) if s >= 0 else idx
            files = read_bundle(doc, source, cache)
            out.append(Point(tuple(full), values, s, doc, digest(doc, hashes(files)), files))
    return out
