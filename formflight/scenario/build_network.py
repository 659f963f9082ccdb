"""The ``[network]`` table into a :class:`~formflight.network.NetworkModel`.

The schema (:class:`~formflight.scenario.network_schema.NetworkFileModel`) checks the keys and the
plain numbers; this module the forms that depend on one another or on ``drones.count``:
loss and delay (a number or a table), node numbers, switching graphs and times, the link a
dropout of one link names. The send
rate against the controller rate is checked by :class:`~formflight.scenario.model.Scenario`
(the command line may change the rate).
"""

from __future__ import annotations

from typing import Any

from ..core.graph import Graph
from ..network import Delay, Dropout, Loss, NetworkModel, Switching, Trigger
from .build_graph import _edge
from .messages import join, shown, validate_model
from .network_schema import (
    MAX_DELAY,
    MAX_GRAPHS,
    DelayTableModel,
    GilbertElliottModel,
    NetworkFileModel,
)
from .values import Ctx, is_number


def _loss(ctx: Ctx, v: Any, path: str) -> Loss:
    if is_number(v):
        if not 0.0 <= float(v) <= 1.0:
            raise ctx.error(path, f"must be a probability 0..1, got {v:g}")
        return Loss(good=float(v))
    if isinstance(v, dict):
        m = validate_model(GilbertElliottModel, v, path, ctx.source)
        return Loss(m.good, m.bad, m.to_bad, m.to_good)
    raise ctx.error(
        path,
        'must be a probability 0..1 (Bernoulli) or a table { model = "gilbert-elliott", '
        f"good, bad, to_bad, to_good }}, got {shown(v)}",
    )


def _delay(ctx: Ctx, v: Any, path: str) -> Delay:
    if is_number(v):
        if not 0.0 <= float(v) <= MAX_DELAY:
            raise ctx.error(path, f"must be a delay in s, 0..{MAX_DELAY:g}, got {v:g}")
        return Delay(base=float(v))
    if isinstance(v, dict):
        m = validate_model(DelayTableModel, v, path, ctx.source)
        if m.max is not None and m.distribution != "exponential":
            raise ctx.error(join(path, "max"), "applies to distribution 'exponential' only")
        if m.max is not None and m.max < m.base:
            raise ctx.error(join(path, "max"), f"{m.max:g} s is less than base {m.base:g} s")
        dist = "constant" if m.jitter == 0.0 else m.distribution
        return Delay(m.base, m.jitter, dist, m.max)
    raise ctx.error(
        path, f"must be a delay in s or a table {{ base, jitter, distribution }}, got {shown(v)}"
    )


def _node(ctx: Ctx, x: int, path: str, n: int, leader: bool = True) -> int:
    low = 0 if leader else 1
    if not low <= x <= n:
        what = "0 (the leader) or a drone 1.." if leader else "a drone 1.."
        raise ctx.error(path, f"must be {what}{n}, got {x}")
    return x


def _switching(ctx: Ctx, m: NetworkFileModel, n: int) -> Switching | None:
    sw = m.switching
    if sw is None:
        return None
    path = "network.switching"
    if not isinstance(sw.graphs, list) or not sw.graphs or len(sw.graphs) > MAX_GRAPHS:
        raise ctx.error(
            join(path, "graphs"),
            f"must be a list of 1..{MAX_GRAPHS} edge lists, got {shown(sw.graphs)}",
        )
    graphs = []
    for g, edges in enumerate(sw.graphs):
        gp = join(join(path, "graphs"), g)
        if not isinstance(edges, list):
            raise ctx.error(gp, f"must be a list of edges [from, to(, weight)], got {shown(edges)}")
        seen: set[tuple[int, int]] = set()
        out = []
        for k, e in enumerate(edges):
            src, dst, w = _edge(ctx, list(e) if isinstance(e, tuple) else e, join(gp, k), n)
            if (src, dst) in seen:
                raise ctx.error(join(gp, k), f"duplicate edge {src} -> {dst}")
            seen.add((src, dst))
            out.append((src, dst, w))
        graphs.append(tuple(out))
    only = {"times": "schedule", "order": "schedule", "dwell": "random", "seed": "random"}
    for key, kind in only.items():
        if getattr(sw, key) is not None and sw.kind != kind:
            raise ctx.error(join(path, key), f"applies to kind {kind!r} only, not {sw.kind!r}")
    if sw.kind == "random":
        if sw.dwell is None:
            raise ctx.error(join(path, "dwell"), "is required for kind 'random' (s on each graph)")
        seed = m.seed if sw.seed is None else sw.seed
        return Switching("random", tuple(graphs), dwell=sw.dwell, seed=seed, window=sw.window)
    if not sw.times:
        raise ctx.error(join(path, "times"), "is required for kind 'schedule' (start times, s)")
    times = [float(t) for t in sw.times]
    for k, t in enumerate(times):
        if t < 0 or (k and t <= times[k - 1]):
            raise ctx.error(join(join(path, "times"), k), "times must be >= 0 and increasing")
    order = list(range(len(times))) if sw.order is None else sw.order
    if len(order) != len(times):
        raise ctx.error(join(path, "order"), f"needs one graph per time ({len(times)})")
    for k, g in enumerate(order):
        if not 0 <= g < len(graphs):
            raise ctx.error(join(join(path, "order"), k), f"graph {g} is not 0..{len(graphs) - 1}")
    if sw.order is None and len(graphs) != len(times):
        raise ctx.error(
            join(path, "times"), f"{len(times)} times for {len(graphs)} graphs; give 'order'"
        )
    return Switching("schedule", tuple(graphs), tuple(times), tuple(order), window=sw.window)


def build_network(
    ctx: Ctx, m: NetworkFileModel | None, n: int, graph: Graph
) -> NetworkModel | None:
    """The ``[network]`` table of a file (None when there is none) over ``graph`` (the
    scenario's own: a dropout of one link names an edge of it or of a switching graph)."""
    if m is None:
        return None
    links = []
    seen: set[tuple[int, int]] = set()
    loss, delay = _loss(ctx, m.loss, "network.loss"), _delay(ctx, m.delay, "network.delay")
    for k, lk in enumerate(m.links or []):
        p = join("network.links", k)
        src = _node(ctx, lk.from_, join(p, "from"), n)
        dst = _node(ctx, lk.to, join(p, "to"), n, leader=False)
        if src == dst:
            raise ctx.error(p, f"a link from drone {src} to itself")
        if (src, dst) in seen:
            raise ctx.error(p, f"link {src} -> {dst} is given twice")
        seen.add((src, dst))
        lo = loss if lk.loss is None else _loss(ctx, lk.loss, join(p, "loss"))
        de = delay if lk.delay is None else _delay(ctx, lk.delay, join(p, "delay"))
        links.append((src, dst, lo, de))
    drops = []
    for k, d in enumerate(m.dropouts or []):
        p = join("network.dropouts", k)
        _node(ctx, d.node, join(p, "node"), n)
        if not d.end > d.start:
            raise ctx.error(join(p, "end"), f"{d.end:g} s is not after start {d.start:g} s")
        drops.append(Dropout(d.node, d.start, d.end, d.to))
    t = m.trigger
    trigger = None if t is None else Trigger(t.alpha, t.p_hat, t.heartbeat)
    net = NetworkModel(
        seed=m.seed,
        loss=loss,
        delay=delay,
        rate_hz=m.rate_hz,
        hold=m.hold,
        links=tuple(links),
        dropouts=tuple(drops),
        trigger=trigger,
        switching=_switching(ctx, m, n),
    )
    bad = net.link_dropout_error(graph.src, graph.dst, n)
    if bad is not None:
        raise ctx.error(join(join("network.dropouts", bad[0]), "to"), bad[1])
    return net
