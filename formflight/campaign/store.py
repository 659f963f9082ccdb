"""A campaign's folder: one small JSON record per point under ``points/``, named by the
content hash of the point's resolved document, written atomically as each point completes.

``points/<hash>.json`` holds the hash, the document (with the SHA-256 of each file it
names, such as a vehicle's parameter file) and the record (figures, with
``null`` for nan; ``status``; ``reason``); with ``keep_runs`` the run's full dataset is
``points/<hash>.nc`` beside it. A rerun reuses a record whose file names the same hash
and whose document hashes to it: that is the resume.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from ..errors import OutputExistsError
from ..results.output import AtomicFile
from ..scenario.files import hashes
from ..version import __version__
from .grid import Point, digest
from .point import FIGURES

POINTS = "points"


def _clean(record: dict[str, Any]) -> dict[str, Any]:
    return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in record.items()}


def _restore(record: dict[str, Any]) -> dict[str, Any]:
    return {k: math.nan if v is None else v for k, v in record.items()}


class PointStore:
    """The ``points/`` folder of a campaign's output folder ``out``."""

    def __init__(self, out: Path, keep_runs: bool, force: bool) -> None:
        self.folder = Path(out) / POINTS
        self.keep_runs = keep_runs
        self.force = force

    def _json(self, p: Point) -> Path:
        return self.folder / f"{p.digest}.json"

    def _nc(self, p: Point) -> Path:
        return self.folder / f"{p.digest}.nc"

    def load(self, p: Point) -> dict[str, Any] | None:
        """The stored record of ``p``, or None when it must be computed; a file there that
        is not formflight's record of ``p`` is refused (unless ``force``)."""
        path = self._json(p)
        if not path.exists():
            if self.keep_runs and self._nc(p).exists() and not self.force:
                raise OutputExistsError(f"refusing to overwrite {self._nc(p)}; pass --force")
            return None
        try:
            data = json.loads(path.read_text())
            files = data.get("files") or None
            ok = data["hash"] == p.digest and digest(data["document"], files) == p.digest
            record = dict(data["record"])
        except (ValueError, KeyError, TypeError, OSError):
            ok, record = False, {}
        if not ok:
            if self.force:
                return None
            raise OutputExistsError(
                f"refusing to overwrite {path}: it is not formflight's record of that point; "
                "remove it or pass --force"
            )
        if self.keep_runs and not self._nc(p).exists():
            return None  # the record is there but not the run asked for
        if not set(FIGURES) <= record.keys():
            return None  # an older formflight's record, without today's figures
        return _restore(record)

    def save(self, p: Point, record: dict[str, Any], run: bytes | None) -> None:
        """Write ``p``'s run (if kept) and then its record, each atomically."""
        self.folder.mkdir(parents=True, exist_ok=True)
        if run is not None:
            with AtomicFile(self._nc(p)) as tmp:
                tmp.write_bytes(run)
        text = json.dumps(
            {
                "hash": p.digest,
                "formflight": __version__,
                "document": p.doc,
                **({"files": hashes(p.files)} if p.files else {}),
                "record": _clean(record),
            },
            sort_keys=True,
            indent=1,
        )
        with AtomicFile(self._json(p)) as tmp:
            tmp.write_text(text + "\n", encoding="utf-8")
