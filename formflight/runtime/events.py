"""What a swarm run reports as it flies: an :class:`Event` (a fault or not) at a flight
time, and :class:`SwarmError`, a run that could not be carried out. Standard library only:
the launcher's janitor (:mod:`.janitor`) reads and writes them after the launcher died."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import FormflightError


class SwarmError(FormflightError):
    """The distributed run could not be carried out (a node failed to start, the plant died)."""


@dataclass
class Event:
    """Something the launcher did or saw, at ``t`` s of flight time; ``fault``: something
    that was not asked for (a node that stopped early or stalled): the run fails."""

    t: float  # s of flight time
    what: str
    fault: bool = False
