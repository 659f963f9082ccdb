"""Links that fall silent in flight, as the launcher hears of them.

A drone flags an in-link stale once it has heard nothing on it for ``--stale-after`` s (it
holds the link's last value) and tells its launcher at once (``LINK <tick> <sender> 1``,
then ``... 0`` when it hears the link again: :func:`~.child._say_links`). The first silence
of each link is an event at the tick it was seen, so a lost link is named within
``--stale-after`` s plus a period, during the flight; the later ones are counted, and the
end of the flight adds one line per link that fell silent more than once or stayed silent.
Whether a link's losses fail the run is decided from the logs after the flight
(:func:`~.linkstats.degraded`), which know what the ``[network]`` model dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

from .events import Event


def link_label(sender: int, receiver: int) -> str:
    """The links table's name of ``sender -> receiver`` (0: the leader)."""
    return f"{'leader' if sender == 0 else sender}->{receiver}"


@dataclass
class _Link:
    since: float | None  # s of flight time the current silence was seen; None: heard
    episodes: int = 0
    silent_s: float = 0.0


class Silences:
    """The silent links of one launcher's drones (``dt`` s a tick, ``stale_after`` ticks)."""

    def __init__(self, dt: float, stale_after: int) -> None:
        self.dt = dt
        self.stale_after = stale_after
        self.links: dict[tuple[int, int], _Link] = {}

    def heard(self, receiver: int, line: str) -> Event | None:
        """A drone's ``LINK`` line; the event of a link's first silence, else None."""
        try:
            _, k_text, src_text, flag = line.split()
            k, src, silent = int(k_text), int(src_text), flag == "1"
        except ValueError:
            return None
        t = k * self.dt
        link = self.links.setdefault((src, receiver), _Link(None))
        if not silent:
            if link.since is not None:
                link.silent_s += t - link.since
                link.since = None
            return None
        if link.since is not None:
            return None
        link.since = t
        link.episodes += 1
        if link.episodes > 1:
            return None
        quiet = self.stale_after * self.dt
        return Event(
            t,
            f"link {link_label(src, receiver)} silent: nothing heard for {quiet:g} s "
            f"(since t = {max(t - quiet, 0.0):.2f} s); drone-{receiver} holds its last value",
        )

    def close(self, end: float) -> list[Event]:
        """At the end of the flight (``end`` s): a line per link that fell silent more than
        once or was silent at the end."""
        out = []
        for (src, receiver), link in sorted(self.links.items()):
            still = link.since is not None
            total = link.silent_s + (end - link.since if link.since is not None else 0.0)
            if link.episodes > 1 or still:
                out.append(
                    Event(
                        end,
                        f"link {link_label(src, receiver)} fell silent {link.episodes} "
                        f"time(s), {total:.2f} s in all"
                        + (" (still silent at the end)" if still else ""),
                    )
                )
        return out
