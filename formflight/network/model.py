"""What a ``[network]`` table says, as plain immutable data (validated by ``scenario``).

Drones are named by stable identities (``ids``, default ``1..N``; ``0`` is the leader), not
by their position in the arrays: per-link overrides, dropouts, switching graphs and the
random streams follow a drone when the drones are relabelled
(:meth:`NetworkModel.permuted`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

#: What a receiver does with a neighbour's value between messages (``network.hold``).
HOLDS: tuple[str, ...] = ("hold", "extrapolate")
Hold = Literal["hold", "extrapolate"]
DelayDistribution = Literal["constant", "uniform", "exponential"]
#: Exponential jitter is truncated at ``base + EXP_TRUNCATION * jitter`` unless ``max`` is
#: given (probability e^-20, about 2e-9, of a longer draw).
EXP_TRUNCATION = 20.0


@dataclass(frozen=True)
class Loss:
    """Message loss on a link: Bernoulli (``good`` only) or Gilbert-Elliott.

    Gilbert-Elliott: a two-state Markov chain on the sender's send slots, starting good;
    each slot first moves (good -> bad with probability ``1 - exp(-to_bad T)``, bad -> good
    with ``1 - exp(-to_good T)``, ``T`` the send period in s), then the message is lost
    with probability ``good`` or ``bad`` of the state. Rates in 1/s.
    """

    good: float = 0.0  # loss probability (Bernoulli: the only one)
    bad: float = 0.0
    to_bad: float = 0.0  # 1/s; 0: never leaves the good state (Bernoulli)
    to_good: float = 1.0  # 1/s

    @property
    def bursty(self) -> bool:
        return self.to_bad > 0.0

    def transition(self, period: float) -> tuple[float, float]:
        """Per-slot probabilities (good -> bad, bad -> good) for a send period in s."""
        return -float(np.expm1(-self.to_bad * period)), -float(np.expm1(-self.to_good * period))

    def mean(self, period: float) -> float:
        """Stationary loss probability for a send period in s."""
        if not self.bursty:
            return self.good
        gb, bg = self.transition(period)
        pb = gb / (gb + bg)
        return (1.0 - pb) * self.good + pb * self.bad

    def to_dict(self) -> dict[str, Any]:
        if not self.bursty:
            return {"model": "bernoulli", "p": self.good}
        return {"model": "gilbert-elliott", **self.__dict__}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Loss:
        """The loss :meth:`to_dict` describes."""
        if d["model"] == "bernoulli":
            return cls(good=d["p"])
        return cls(**{k: v for k, v in d.items() if k != "model"})


@dataclass(frozen=True)
class Delay:
    """Per-message delay in s: ``base`` plus jitter ``uniform`` on ``[0, jitter]`` or
    ``exponential`` of mean ``jitter``, at most ``max`` (a later message is lost)."""

    base: float = 0.0
    jitter: float = 0.0
    distribution: DelayDistribution = "constant"
    max: float | None = None

    @property
    def bound(self) -> float:
        """The longest delay a message can have, s."""
        if self.jitter == 0.0 or self.distribution == "constant":
            return self.base
        if self.distribution == "uniform":
            return self.base + self.jitter
        return self.max if self.max is not None else self.base + EXP_TRUNCATION * self.jitter

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Delay:
        return cls(**d)


@dataclass(frozen=True)
class Dropout:
    """Node ``node`` (an id; 0 = the leader's broadcast) sends nothing for ``start <= t < end``
    (s; from the first controller tick at or after ``start``); with ``to`` (a drone id), only
    the link ``node -> to`` is silent then and the sender's other links work."""

    node: int
    start: float
    end: float
    to: int | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain data; a dropout of a whole node has no ``to`` (as before links could be named)."""
        d: dict[str, Any] = {"node": self.node, "start": self.start, "end": self.end}
        if self.to is not None:
            d["to"] = self.to
        return d


@dataclass(frozen=True)
class Trigger:
    """Event-triggered sending: a drone sends at a send slot only when its ``alpha_i`` moved
    more than ``alpha`` (max-norm) or its ``p_hat_i`` more than ``p_hat`` (m) since its last
    message, or ``heartbeat`` s have passed since it. The leader always sends."""

    alpha: float
    p_hat: float
    heartbeat: float


@dataclass(frozen=True)
class Switching:
    """The graph over time. ``graphs``: edge sets ``(from, to, weight)`` over ids (0 the
    leader). ``kind = "schedule"``: graph ``order[k]`` from ``times[k]`` on (the scenario's
    own graph before ``times[0]``); ``kind = "random"``: every ``dwell`` s a graph drawn
    uniformly (seeded). ``window`` (s): ``check`` tests the union of the graphs active in
    each window for a spanning tree from the leader (default: ``dwell``, or the shortest gap
    of the schedule)."""

    kind: Literal["schedule", "random"]
    graphs: tuple[tuple[tuple[int, int, float], ...], ...]
    times: tuple[float, ...] = ()
    order: tuple[int, ...] = ()
    dwell: float = 0.0
    seed: int = 0
    window: float | None = None


@dataclass(frozen=True)
class NetworkModel:
    """A ``[network]`` table: defaults for every link, overrides, and the rest.

    ``links``: ``(from_id, to_id) -> (Loss, Delay)`` overrides; ``rate_hz``: the send rate
    (None: the controller's); ``ids`` (N,): each position's stable drone id (None: 1..N).
    """

    seed: int = 0
    loss: Loss = field(default_factory=Loss)
    delay: Delay = field(default_factory=Delay)
    rate_hz: float | None = None
    hold: Hold = "hold"
    links: tuple[tuple[int, int, Loss, Delay], ...] = ()
    dropouts: tuple[Dropout, ...] = ()
    trigger: Trigger | None = None
    switching: Switching | None = None
    ids: tuple[int, ...] | None = None

    def drone_ids(self, n: int) -> np.ndarray:
        """(n,) the id of the drone at each position."""
        return np.arange(1, n + 1) if self.ids is None else np.asarray(self.ids)

    def permuted(self, perm: np.ndarray, n: int) -> NetworkModel:
        """The same network after drone ``perm[k]`` (0-based) became drone ``k``."""
        ids = self.drone_ids(n)[np.asarray(perm)]
        return replace(self, ids=tuple(int(i) for i in ids))

    def link(self, sender: int, receiver: int) -> tuple[Loss, Delay]:
        """Loss and delay of the link ``sender -> receiver`` (ids)."""
        for j, i, loss, delay in self.links:
            if (j, i) == (sender, receiver):
                return loss, delay
        return self.loss, self.delay

    def link_dropout_error(
        self, src: np.ndarray, dst: np.ndarray, n: int
    ) -> tuple[int, str] | None:
        """The first dropout of one link (``to`` set) this run cannot honour, as ``(its index,
        why and the fix)``; None when every one names a link the run may use: an edge of the
        scenario's own graph (``src, dst`` (E,), by position, 0 the leader) or of a switching
        graph (a link of no graph carries nothing, so silencing it would mean nothing)."""
        named = [(k, d.node, d.to) for k, d in enumerate(self.dropouts) if d.to is not None]
        if not named:
            return None
        ids = np.concatenate([[0], self.drone_ids(n)]).astype(np.int64)
        edges = set(zip(ids[np.asarray(src)].tolist(), ids[np.asarray(dst)].tolist()))
        if self.switching is not None:
            edges.update((int(j), int(i)) for g in self.switching.graphs for j, i, _ in g)
        where = "the graph" + (" or any network.switching graph" if self.switching else "")
        for k, node, to in named:
            if not 1 <= to <= n:
                return k, f"must be a drone 1..{n}, got {to}"
            whole = "the leader's broadcast" if node == 0 else f"every link of drone {node}"
            if to == node:
                return k, (
                    f"is the sender itself (node = {node}): name a drone that hears it, or "
                    f"leave out 'to' to silence {whole}"
                )
            if (node, to) not in edges:
                heard = sorted(i for j, i in edges if j == node)
                shown = ", ".join(map(str, heard[:10])) + (", ..." if len(heard) > 10 else "")
                them = f"drone(s) {shown}" if heard else "no drone"
                what = (
                    f"drone {to} does not hear the leader in {where} (the broadcast reaches "
                    if node == 0
                    else f"{node} -> {to} is not a link of {where} (drone {node} sends to "
                )
                fix = "name one of those, or leave out" if heard else "leave out"
                return k, f"{what}{them}): {fix} 'to' to silence {whole}"
        return None

    @property
    def ideal(self) -> bool:
        """No loss, no delay, no trigger, no dropouts, no switching."""
        perfect = all(
            lo.good == 0.0 and (not lo.bursty or lo.bad == 0.0) and de.bound == 0.0
            for lo, de in [(self.loss, self.delay)] + [(x[2], x[3]) for x in self.links]
        )
        return perfect and not self.dropouts and self.trigger is None and self.switching is None

    def to_dict(self) -> dict[str, Any]:
        """Plain data (stored with every result)."""
        return {
            "seed": self.seed,
            "loss": self.loss.to_dict(),
            "delay": self.delay.to_dict(),
            "rate_hz": self.rate_hz,
            "hold": self.hold,
            "links": [
                {"from": j, "to": i, "loss": lo.to_dict(), "delay": de.to_dict()}
                for j, i, lo, de in self.links
            ],
            "dropouts": [d.to_dict() for d in self.dropouts],
            "trigger": None if self.trigger is None else self.trigger.__dict__,
            "switching": None
            if self.switching is None
            else {**self.switching.__dict__, "graphs": [list(g) for g in self.switching.graphs]},
            "ids": None if self.ids is None else list(self.ids),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NetworkModel:
        """The network :meth:`to_dict` describes (lists back to tuples)."""
        sw, trig, ids = d.get("switching"), d.get("trigger"), d.get("ids")
        return cls(
            seed=d["seed"],
            loss=Loss.from_dict(d["loss"]),
            delay=Delay.from_dict(d["delay"]),
            rate_hz=d["rate_hz"],
            hold=d["hold"],
            links=tuple(
                (k["from"], k["to"], Loss.from_dict(k["loss"]), Delay.from_dict(k["delay"]))
                for k in d["links"]
            ),
            dropouts=tuple(Dropout(**x) for x in d["dropouts"]),
            trigger=None if trig is None else Trigger(**trig),
            switching=None
            if sw is None
            else Switching(
                **{
                    **sw,
                    "graphs": tuple(tuple(tuple(e) for e in g) for g in sw["graphs"]),
                    "times": tuple(sw["times"]),
                    "order": tuple(sw["order"]),
                }
            ),
            ids=None if ids is None else tuple(ids),
        )
