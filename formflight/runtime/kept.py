"""A launcher's kept logs: its nodes' log files, and what the launcher knew, in a folder a
later ``formflight swarm-merge`` reads.

Across machines the recorder (the launcher that runs the plant) writes the results from
every launcher's logs. A launcher whose logs cannot reach it (its router or the recorder
was lost, the recorder gave up, the launcher itself was killed: then its janitor,
:mod:`.janitor`, keeps them) keeps them in ``formflight-swarm-logs-HOST-SESSION`` in its
working folder; a recorder that misses some launcher's logs keeps its own in the results'
``logs`` folder. Each kept folder holds the node files (:data:`LOG_FILE` names) and
:data:`META`: the session, the host, the nodes, the launcher's events and failures, and
(the recorder's) the run spec, the scenario and the launchers whose logs it lacked.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .events import Event, SwarmError

#: A node's log files (the only names a log bundle or a kept folder may carry).
LOG_FILE = re.compile(r"(leader|plant|drone-[0-9]{1,6})\.[0-9]{1,6}\.(ticks|recv|json|log)")

#: The file of a kept folder that says whose logs they are.
META = "launcher.json"
#: The recorder's kept folder: the scenario (:meth:`Scenario.to_json`) and the run spec.
SCENARIO_JSON = "scenario.json"
SPEC_JSON = "spec.json"
#: The kept folder's format (a reader refuses another).
FORMAT = 1
#: Largest ``launcher.json`` read back (bytes): its events are a few lines each.
META_MAX = 64 << 20


@dataclass
class Missing:
    """A launcher whose logs the recorder never received."""

    host: str
    nodes: str  # NodeSet text, e.g. "3-5"
    lost_at: float | None  # s of flight time at which it was lost, if it was

    def fault(self) -> str:
        """The fault line of the results while these logs are missing."""
        head = f"the logs of the launcher on {self.host} ({self.nodes}) never arrived"
        if self.lost_at is None:
            return head
        return (
            f"{head}: it was lost at t = {self.lost_at:.2f} s; its nodes' records are not in "
            "the results"
        )


@dataclass
class KeptMeta:
    """What :data:`META` says: whose logs, of which run, and what the launcher saw."""

    session: int
    host: str
    nodes: str
    recorder: bool = False
    events: list[tuple[float, str, bool]] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    #: the recorder's: the key's source, the flight's wall time (s), the routers' view
    key_source: str = ""
    wall: float = 0.0
    routing: str | None = None
    missing: list[Missing] = field(default_factory=list)
    #: how the folder came to be kept (the janitor of a killed launcher says so)
    why: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Plain data, with the format's number (:meth:`from_dict` reads it back)."""
        return {**asdict(self), "format": FORMAT}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    @classmethod
    def from_json(cls, text: str, where: Path) -> KeptMeta:
        try:
            d = json.loads(text)
        except (ValueError, RecursionError) as exc:
            raise SwarmError(f"{where} is not a formflight kept-logs file ({exc})") from None
        return cls.from_dict(d, where)

    @classmethod
    def from_dict(cls, data: Any, where: Path) -> KeptMeta:
        """The meta :meth:`to_dict` gave, checked (``where`` names it in an error)."""
        try:
            d = dict(data)
            if d.pop("format", None) != FORMAT:
                raise ValueError(f"not format {FORMAT}")
            d["missing"] = [Missing(**m) for m in d.get("missing", [])]
            d["events"] = [(float(t), str(w), bool(f)) for t, w, f in d.get("events", [])]
            meta = cls(**d)
        except (ValueError, TypeError, KeyError, RecursionError) as exc:
            raise SwarmError(f"{where} is not a formflight kept-logs file ({exc})") from None
        if not isinstance(meta.session, int) or not isinstance(meta.host, str):
            raise SwarmError(f"{where} is not a formflight kept-logs file (session, host)")
        return meta

    def event_list(self) -> list[Event]:
        return [Event(t, what, fault) for t, what, fault in self.events]


def kept_folder(cwd: Path, host: str, session: int) -> Path:
    """Where a launcher on ``host`` keeps its logs of run ``session``."""
    return cwd / f"formflight-swarm-logs-{host}-{session:016x}"


def keep(run_dir: Path, dest: Path, meta: KeptMeta, extra: tuple[str, ...] = ()) -> Path:
    """Copy ``run_dir``'s node log files (and the ``extra`` files) into ``dest`` with
    :data:`META` written last (a folder without it is an interrupted copy); ``dest`` must
    be new or an earlier kept folder of the same run and host."""
    if dest.exists():
        if not (dest / META).is_file() or read_meta(dest).session != meta.session:
            raise SwarmError(f"{dest} exists and is not this run's kept logs; move it away")
        (dest / META).unlink()
    dest.mkdir(parents=True, exist_ok=True)
    for p in sorted(run_dir.iterdir()):
        if (LOG_FILE.fullmatch(p.name) or p.name in extra) and p.is_file():
            shutil.copy2(p, dest / p.name)
    keep_meta(dest, meta)
    return dest


def keep_meta(folder: Path, meta: KeptMeta) -> None:
    """Write ``folder``'s :data:`META` (atomically: a reader sees the old or the new)."""
    tmp = folder / f".{META}.tmp"
    tmp.write_text(meta.to_json())
    os.replace(tmp, folder / META)


def read_meta(folder: Path) -> KeptMeta:
    """The :class:`KeptMeta` of a kept folder, or a :class:`SwarmError` saying why not."""
    path = folder / META
    if not folder.is_dir():
        raise SwarmError(f"{folder} is not a folder of kept swarm logs")
    if not path.is_file():
        raise SwarmError(
            f"{folder} has no {META}: it is not a folder of kept swarm logs (or its copy was "
            "interrupted)"
        )
    return KeptMeta.from_json(bounded_text(path, META_MAX), path)


def bounded_text(path: Path, limit: int) -> str:
    """The text of the regular file ``path`` of at most ``limit`` bytes (a kept folder's
    files are read back by a later command: never more than they can hold)."""
    if not path.is_file():
        raise SwarmError(f"{path} is missing or not a regular file")
    with path.open("rb") as fh:
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise SwarmError(f"{path} is larger than {limit >> 20} MiB: not formflight's own")
    return data.decode(errors="replace")


def log_files(folder: Path) -> dict[str, Path]:
    """The node log files of ``folder`` by name (regular files only)."""
    files = sorted(folder.iterdir())
    return {p.name: p for p in files if LOG_FILE.fullmatch(p.name) and p.is_file()}
