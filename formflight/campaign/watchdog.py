"""A campaign's point that runs too long: found on its worker, recorded, its worker restarted.

Dask cannot stop a task that is running (a thread of the worker's process), so a point
that hangs (a solver that never returns, a flight far longer than meant) would hold its
worker for ever and the campaign would never end. Every :data:`CHECK` s the client asks
each worker which points it is *executing* (not merely queued there) and notes when it
first saw each; a point executing for longer than the timeout is given up: the client
cancels it, restarts its worker (through the worker's nanny: the process is replaced, the
hung thread with it) and records the point as crashed with the reason.
"""

from __future__ import annotations

import logging
import time
from typing import Any

log = logging.getLogger(__name__)

#: Seconds between two looks at what the workers execute.
CHECK = 2.0
#: The default of ``--point-timeout``: seconds a point may run on its worker.
POINT_TIMEOUT = 3600.0


def _executing(dask_worker: Any) -> list[str]:
    """On a worker: the keys of the tasks its threads run now."""
    return [str(ts.key) for ts in dask_worker.state.executing]


class Watchdog:
    """The client's watch over the points running on ``client``'s workers."""

    def __init__(self, client: Any, timeout: float | None) -> None:
        self.client = client
        self.timeout = timeout
        self.since: dict[str, float] = {}  # key -> when first seen executing (monotonic)
        self._next = time.monotonic() + CHECK

    def overdue(self) -> list[tuple[str, str, float]]:
        """``(key, worker, seconds)`` of each point executing longer than the timeout (at
        most every :data:`CHECK` s; none without a timeout)."""
        now = time.monotonic()
        if self.timeout is None or now < self._next:
            return []
        self._next = now + CHECK
        try:
            running = self.client.run(_executing, on_error="return")
        except Exception as exc:  # a worker coming or going: look again next time
            log.debug("could not ask the workers what they run: %s", exc)
            return []
        seen: dict[str, str] = {}
        for worker, keys in running.items():
            if isinstance(keys, list):
                for key in keys:
                    seen[key] = worker
        for key in list(self.since):
            if key not in seen:
                del self.since[key]
        out = []
        for key, worker in seen.items():
            started = self.since.setdefault(key, now)
            if now - started > self.timeout:
                out.append((key, worker, now - started))
        return out

    def give_up(self, future: Any, worker: str) -> None:
        """Cancel ``future`` and restart the worker that runs it (its thread cannot be
        stopped otherwise); a worker without a nanny stays busy, and the log says so."""
        future.cancel()
        self.since.pop(str(future.key), None)
        try:
            self.client.restart_workers([worker], timeout=60)
        except Exception as exc:
            log.warning(
                "could not restart the worker %s that runs a point past its timeout (%s): "
                "its thread stays busy until the point returns",
                worker,
                exc,
            )
