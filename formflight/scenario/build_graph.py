"""The ``[graph]`` table: explicit edges and named generators into an adjacency matrix."""

from __future__ import annotations

import typing
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..core.graph import Graph, edge_error, node_error
from ..errors import quoted
from . import generators as gen
from .messages import join, shown, suggest, validate_model
from .schema import MAX_EDGES, GeneratorKind, GeneratorModel, GraphModel
from .values import Ctx, number


def _node_list(ctx: Ctx, v: Any, path: str, n: int) -> list[int]:
    """Distinct drone numbers 1..n."""
    if not isinstance(v, list) or not v:
        raise ctx.error(path, f"must be a non-empty list of drone numbers 1..{n}, got {shown(v)}")
    out = []
    for i, x in enumerate(v):
        if not isinstance(x, int) or isinstance(x, bool):
            raise ctx.error(
                join(path, i), f"must be a drone number (an integer 1..{n}), got {shown(x)}"
            )
        if not 1 <= x <= n:
            raise ctx.error(join(path, i), f"drone {x} is out of range 1..{n}")
        if x in out:
            raise ctx.error(join(path, i), f"drone {x} is listed twice")
        out.append(x)
    return out


def _edge(ctx: Ctx, e: Any, path: str, n: int) -> tuple[int, int, float]:
    if not isinstance(e, list) or len(e) not in (2, 3):
        raise ctx.error(path, f"must be [from, to] or [from, to, weight], got {shown(e)}")
    nodes = []
    for j, x in enumerate(e[:2]):
        if not isinstance(x, int) or isinstance(x, bool):
            raise ctx.error(
                path,
                f"entry {j} ({('from', 'to')[j]}) must be a node number "
                f"(an integer 0..{n}; 0 is the leader), got {shown(x)}",
            )
        problem = node_error(x, n)
        if problem is not None:
            raise ctx.error(path, problem)
        nodes.append(int(x))
    src, dst = nodes
    w = number(ctx, e[2], path, "a weight (a number > 0)") if len(e) == 3 else 1.0
    problem = edge_error(src, dst, w)
    if problem is not None:
        raise ctx.error(path, problem)
    return src, dst, w


_GEN_ONLY = {
    "hub": ("star",),
    "k": ("knn",),
    "p": ("random",),
    "seed": ("random",),
    "tree": ("random",),
}


def _bounded(ctx: Ctx, m: GeneratorModel, path: str, size: int, made: int) -> None:
    """Refuse a generator over ``size`` drones that could take the graph past
    :data:`~.schema.MAX_EDGES` edges (``made`` already), from its parameters alone."""
    per = {"chain": 1.0, "ring": 1.0, "star": 1.0, "knn": float(m.k or 0)}
    if m.kind == "random":  # its expected count, and the spanning tree laid first
        most = (m.p or 0.0) * size * (size - 1) + size
    else:
        most = per[m.kind] * size
    most *= 2.0 if m.bidirectional else 1.0
    if made + most > MAX_EDGES:
        what = {"random": "p", "knn": "k"}.get(m.kind)
        fix = f"lower {what} or " if what else ""
        raise ctx.error(
            join(path, what) if what else path,
            f"would make about {most:,.0f} edges; a graph may have at most {MAX_EDGES:,} "
            f"({fix}use fewer drones)",
        )


def _generated(
    ctx: Ctx,
    m: GeneratorModel,
    path: str,
    n: int,
    points: np.ndarray,
    roots: Sequence[int],
    made: int = 0,
) -> list[tuple[int, int, float]] | tuple[np.ndarray, np.ndarray]:
    """The edges the generator table ``m`` makes: a list, or (knn) arrays ``(from, to)``
    of weight ``m.weight``."""
    given = m.model_fields_set
    for key, kinds in _GEN_ONLY.items():
        if key in given and m.kind not in kinds:
            raise ctx.error(
                join(path, key), f"applies to kind {' or '.join(kinds)} only, not {m.kind!r}"
            )
    nodes = (
        _node_list(ctx, m.nodes, join(path, "nodes"), n)
        if m.nodes is not None
        else list(range(1, n + 1))
    )
    w, both = m.weight, m.bidirectional
    _bounded(ctx, m, path, len(nodes), made)
    if m.kind == "chain":
        return gen.chain(nodes, w, both)
    if m.kind == "ring":
        return gen.ring(nodes, w, both)
    if m.kind == "star":
        hub = nodes[0] if m.hub is None else m.hub
        if hub not in nodes:
            raise ctx.error(
                join(path, "hub"),
                f"drone {hub} is not among the nodes {nodes if m.nodes is not None else f'1..{n}'}",
            )
        return gen.star(nodes, hub, w, both)
    if m.kind == "knn":
        if m.k is None:
            raise ctx.error(join(path, "k"), "is required for kind 'knn' (neighbours per drone)")
        if m.k > len(nodes) - 1:
            raise ctx.error(
                join(path, "k"),
                f"must be <= {len(nodes) - 1} (the other drones of the generator), got {m.k}",
            )
        return gen.knn_arrays(nodes, points, m.k, both)
    for key in ("p", "seed"):
        if key not in given:
            raise ctx.error(join(path, key), "is required for kind 'random'")
    assert m.p is not None and m.seed is not None
    return gen.random_graph(
        nodes,
        m.p,
        m.seed,
        w,
        tree=True if m.tree is None else m.tree,
        roots=[r for r in roots if r in nodes],
        bidirectional=both,
    )


class _Edges:
    """The edges being gathered in order, with the field that made each edge: one at a
    time (:meth:`add`) or a generator's all at once (:meth:`add_block`)."""

    def __init__(self, ctx: Ctx, n: int) -> None:
        self.ctx = ctx
        self.n = n
        #: (from, to, weight, field) in order: single edges, or a generator's arrays
        self._parts: list[tuple[Any, Any, Any, str]] = []
        self._keys: set[int] = set()  # from * (n + 1) + to of every edge so far
        self.from_leader = False

    def __len__(self) -> int:
        return len(self._keys)

    def add(self, src: int, dst: int, w: float, path: str) -> None:
        key = src * (self.n + 1) + dst
        if key in self._keys:
            self._duplicate([(src, dst)], path)
        self._keys.add(key)
        self._parts.append((src, dst, w, path))
        self.from_leader |= src == 0

    def add_block(self, src: np.ndarray, dst: np.ndarray, w: float, path: str) -> None:
        """The edges ``src[k] -> dst[k]`` (E,) of weight ``w``, made by the field ``path``."""
        keys = (src * (self.n + 1) + dst).tolist()
        fresh = set(keys)
        if len(fresh) != len(keys) or not self._keys.isdisjoint(fresh):
            self._duplicate(list(zip(src.tolist(), dst.tolist())), path)
        self._keys |= fresh
        self._parts.append((src, dst, np.full(src.size, float(w)), path))
        self.from_leader |= bool((src == 0).any())

    def _duplicate(self, pairs: list[tuple[int, int]], path: str) -> None:
        """Raise for the first of ``pairs`` (made by ``path``) that is an edge already,
        naming the field that made it first."""
        made: dict[tuple[int, int], str] = {}
        for src, dst, _, field in self._parts:
            for pair in zip(np.atleast_1d(src).tolist(), np.atleast_1d(dst).tolist()):
                made.setdefault(pair, field)
        for pair in pairs:
            if pair in made:
                first = made[pair]
                also = "" if first == path else f" (already made by {first})"
                edge = f"{pair[0]} -> {pair[1]}"
                raise self.ctx.error(path, f"duplicate edge {edge}{also}; give each edge once")
            made[pair] = path
        raise AssertionError("no duplicate edge found")  # pragma: no cover

    def graph(self) -> Graph:
        """The edges as a :class:`Graph` (Assumption 1 is checked by the caller)."""
        src, dst, w = (
            np.concatenate([np.atleast_1d(np.asarray(p[k])) for p in self._parts])
            if self._parts
            else np.empty(0)
            for k in range(3)
        )
        return Graph.from_arrays(
            self.n, src.astype(np.int64), dst.astype(np.int64), w.astype(float),
            require_reachable=False,
        )  # fmt: skip


def _generator_tables(ctx: Ctx, g: Any) -> list[tuple[Any, str]]:
    """``graph.generator`` as ``(table, field)`` pairs."""
    if isinstance(g, str):
        kinds = list(typing.get_args(GeneratorKind))
        if g not in kinds:
            raise ctx.error(
                "graph.generator",
                f"unknown generator {quoted(g)}{suggest(g, kinds)} (valid: {', '.join(kinds)})",
            )
        return [({"kind": g}, "graph.generator")]
    if isinstance(g, dict):
        return [(g, "graph.generator")]
    if isinstance(g, list):
        return [(x, f"graph.generator[{i}]") for i, x in enumerate(g)]
    raise ctx.error(
        "graph.generator",
        "must be a name (chain, ring, star, knn, "
        f"random), a table with 'kind', or a list of tables; got {shown(g)}",
    )


def build_graph(ctx: Ctx, m: GraphModel, n: int, points: np.ndarray) -> tuple[Graph, str]:
    """The :class:`Graph` of the ``[graph]`` table (not yet checked for Assumption 1) and
    the field to blame if Assumption 1 fails; ``points`` (N, 3) place the drones for the
    ``knn`` generator."""
    if m.edges is None and m.generator is None:
        raise ctx.error(
            "graph",
            "needs 'edges' ([from, to] or [from, to, weight]; node 0 is "
            "the leader) and/or a 'generator' (chain, ring, star, knn, random)",
        )
    edges = _Edges(ctx, n)
    leader_to = (
        _node_list(ctx, m.leader_to, "graph.leader_to", n) if m.leader_to is not None else []
    )
    if m.edges is not None:
        if not isinstance(m.edges, list):
            raise ctx.error(
                "graph.edges",
                f"must be a list of [from, to] or [from, to, weight] edges, got {shown(m.edges)}",
            )
        for k, e in enumerate(m.edges):
            path = f"graph.edges[{k}]"
            edges.add(*_edge(ctx, e, path, n), path)
    if m.generator is not None:
        for data, path in _generator_tables(ctx, m.generator):
            gm = validate_model(GeneratorModel, data, path, ctx.source)
            made = _generated(ctx, gm, path, n, points, leader_to, len(edges))
            if isinstance(made, tuple):  # knn: arrays
                edges.add_block(*made, gm.weight, path)
            else:
                for src, dst, w in made:
                    edges.add(src, dst, w, path)
        if not leader_to and not edges.from_leader:
            raise ctx.error(
                "graph.leader_to",
                "is required with a generator: list the drones "
                "that hear the leader, e.g. leader_to = [1]",
            )
    for i, d in enumerate(leader_to):
        edges.add(0, d, m.leader_weight, f"graph.leader_to[{i}]")
    blame = "graph.edges" if m.generator is None and m.leader_to is None else "graph"
    return edges.graph(), blame
