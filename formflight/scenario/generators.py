"""Named communication graphs and formation shapes.

Graphs are returned as edge lists ``(from, to, weight)`` over nodes ``0..N`` (node 0 is the
leader; drones are 1-based, as in :class:`formflight.core.graph.Graph`). Generators only connect
drones; which drones hear the leader is a separate choice (:func:`leader_edges`).

Formation shapes return ``(N, 3)`` offsets in metres. The swarm's forward direction is +y
(as in the paper's wedge), "right" is +x and "up" is +z; ``heading_deg`` turns a shape
about the z axis (counter-clockwise seen from above).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..errors import ScenarioError

Edge = tuple[int, int, float]


def _both_ways(edges: list[Edge]) -> list[Edge]:
    out = list(edges)
    have = {(a, b) for a, b, _ in edges}
    for a, b, w in edges:
        if (b, a) not in have:
            out.append((b, a, w))
            have.add((b, a))
    return out


def chain(nodes: Sequence[int], weight: float = 1.0, bidirectional: bool = False) -> list[Edge]:
    """``nodes[0] -> nodes[1] -> ... -> nodes[-1]``."""
    edges = [(int(a), int(b), weight) for a, b in zip(nodes[:-1], nodes[1:])]
    return _both_ways(edges) if bidirectional else edges


def ring(nodes: Sequence[int], weight: float = 1.0, bidirectional: bool = False) -> list[Edge]:
    """A chain closed back to its first node (needs at least 3 nodes to differ from a chain)."""
    edges = chain(nodes, weight)
    if len(nodes) >= 3:
        edges.append((int(nodes[-1]), int(nodes[0]), weight))
    return _both_ways(edges) if bidirectional else edges


def star(
    nodes: Sequence[int], hub: int, weight: float = 1.0, bidirectional: bool = False
) -> list[Edge]:
    """``hub -> every other node``."""
    edges = [(int(hub), int(i), weight) for i in nodes if int(i) != int(hub)]
    return _both_ways(edges) if bidirectional else edges


def knn(
    nodes: Sequence[int],
    points: np.ndarray,
    k: int,
    weight: float = 1.0,
    bidirectional: bool = False,
) -> list[Edge]:
    """Each node listens to its ``k`` nearest other nodes (``points[i-1]`` is drone ``i``).

    Ties in distance are broken by the lower drone number, so the result is deterministic.
    The distances are ``np.linalg.norm`` of coordinate differences; a k-d tree
    (:class:`scipy.spatial.cKDTree`) finds the candidates (:func:`_knn_candidates`), so
    the work is ``O(N log N)`` for points in general position (``O(N^2)`` only where
    hundreds of points tie in distance around one).
    """
    src, dst = knn_arrays(nodes, points, k, bidirectional)
    return [(a, b, weight) for a, b in zip(src.tolist(), dst.tolist())]


def knn_arrays(
    nodes: Sequence[int], points: np.ndarray, k: int, bidirectional: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`knn`'s edges as arrays ``(from, to)`` (E,) int64, in its order (a file's
    generator of 10,000 drones made its 40,000 edges as tuples in 0.1 s)."""
    idx = np.array([int(i) for i in nodes], dtype=np.int64)
    P = np.asarray(points, float)[idx - 1]
    k = min(k, idx.size - 1)
    if k <= 0:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    order = _knn_order(P, idx, k)  # (M, k) positions into idx, nearest first
    src, dst = idx[order].ravel(), np.repeat(idx, k)
    if bidirectional:  # each reverse not already an edge, in the edges' order (as _both_ways)
        top = int(idx.max()) + 1
        back = ~np.isin(dst * top + src, src * top + dst)
        src, dst = np.concatenate([src, dst[back]]), np.concatenate([dst, src[back]])
    return src, dst


#: how far apart a k-d tree's distance and ``np.linalg.norm``'s may be, relative (a few
#: roundings of a 3-term sum of squares and a square root each)
_DIST_RTOL = 1e-12
#: the most candidates per node the k-d tree is asked for before a node's distances to
#: every node are computed instead (only where this many tie in distance)
_MAX_CANDIDATES = 256


def _knn_order(P: np.ndarray, idx: np.ndarray, k: int) -> np.ndarray:
    """(M, k): for each of the M points ``P`` (M, d), the positions of its ``k`` nearest
    others, by distance and then by number ``idx``, as :func:`_knn_rows` gives them."""
    import scipy.spatial

    M = P.shape[0]
    out = np.empty((M, k), dtype=np.int64)
    tree = scipy.spatial.cKDTree(P)
    todo = np.arange(M)
    q = min(M, k + 1)
    while todo.size:
        if q > _MAX_CANDIDATES and q < M:
            for a in todo.tolist():  # many ties: this node against every node
                out[a] = _knn_rows(P, idx, k, a)
            break
        reach, cand = tree.query(P[todo], k=q)
        reach = reach.reshape(todo.size, q)[:, -1]
        cand = cand.reshape(todo.size, q)
        d = np.linalg.norm(P[cand] - P[todo][:, None, :], axis=2)
        d[cand == todo[:, None]] = np.inf  # not its own neighbour
        pick = np.lexsort((idx[cand], d), axis=-1)[:, :k]
        best = np.take_along_axis(cand, pick, axis=1)
        kth = np.take_along_axis(d, pick[:, -1:], axis=1)[:, 0]
        # every node the tree left out is farther than its last candidate: settled when
        # that is beyond the k-th distance by more than the two distances' rounding
        settled = (q == M) | (reach * (1.0 - _DIST_RTOL) > kth * (1.0 + _DIST_RTOL))
        out[todo[settled]] = best[settled]
        todo = todo[~settled]
        q = min(M, 4 * q)
    return out


def _knn_rows(P: np.ndarray, idx: np.ndarray, k: int, a: int) -> np.ndarray:
    """(k,): the positions of the ``k`` nodes nearest to node ``a`` among ``P`` (M, d), by
    distance and then by number, from every node's distance (``O(M)``)."""
    d = np.linalg.norm(P - P[a], axis=1)
    d[a] = np.inf  # not its own neighbour
    return np.lexsort((idx, d))[:k]


#: pairs drawn at once by :func:`random_graph` (bounds its memory)
_DRAW_BLOCK = 1 << 22


def random_graph(
    nodes: Sequence[int],
    p: float,
    seed: int,
    weight: float = 1.0,
    tree: bool = True,
    roots: Sequence[int] = (),
    bidirectional: bool = False,
) -> list[Edge]:
    """Each ordered pair ``j -> i`` is an edge with probability ``p`` (seeded).

    With ``tree`` (the default) a random spanning tree is laid first: the ``roots`` (the
    drones that hear the leader; the first node when there are none) come first and every
    other node, in a random order, gets a random parent among the nodes placed before it,
    so every drone is reachable from the leader whatever ``p`` is.
    """
    rng = np.random.default_rng(seed)
    idx = [int(i) for i in nodes]
    have: set[tuple[int, int]] = set()
    edges: list[Edge] = []
    if tree and idx:
        first = [i for i in idx if i in set(roots)] or [idx[0]]
        rest = [i for i in idx if i not in set(first)]
        placed = list(first)
        for i in (rest[k] for k in rng.permutation(len(rest))):
            parent = placed[int(rng.integers(len(placed)))]
            edges.append((parent, i, weight))
            have.add((parent, i))
            placed.append(i)
    # one draw per ordered pair (j, i), j-major, skipping i == j and the tree's edges: the
    # same stream as drawing pair by pair, drawn a block of senders at a time (memory
    # O(block x N), not O(N^2))
    arr = np.array(idx, dtype=np.int64)
    pos = {node: k for k, node in enumerate(idx)}
    taken = np.array([(pos[j], pos[i]) for j, i in have], dtype=np.int64).reshape(-1, 2)
    m = arr.size
    block = max(1, _DRAW_BLOCK // max(m, 1))
    for start in range(0, m, block):
        rows = np.arange(start, min(start + block, m))
        eligible = np.ones((rows.size, m), dtype=bool)
        eligible[np.arange(rows.size), rows] = False
        mine = (taken[:, 0] >= rows[0]) & (taken[:, 0] <= rows[-1])
        eligible[taken[mine, 0] - start, taken[mine, 1]] = False
        jj, ii = np.nonzero(eligible)
        hit = rng.random(jj.size) < p
        edges.extend((int(arr[j]), int(arr[i]), weight) for j, i in zip(jj[hit] + start, ii[hit]))
    return _both_ways(edges) if bidirectional else edges


def leader_edges(drones: Sequence[int], weight: float = 1.0) -> list[Edge]:
    """``0 -> i`` for each drone ``i`` that hears the leader."""
    return [(0, int(i), weight) for i in drones]


# -- formation shapes -----------------------------------------------------------------------


def wedge(n: int, spacing: float, drop: float = 0.0) -> np.ndarray:
    """A V: drone 1 at the apex, then pairs (left, right) at rank 1, 2, ...

    Rank ``k`` sits ``k * spacing`` behind (-y), ``k * spacing`` to the side (-x left,
    +x right) and ``k * drop`` lower (-z): the paper's wedge is ``spacing = 5, drop = 1``.
    """
    out = np.zeros((n, 3))
    for i in range(1, n):
        k = (i + 1) // 2
        side = -1.0 if i % 2 == 1 else 1.0
        out[i] = (side * k * spacing, -k * spacing, -k * drop)
    return out


def line(n: int, spacing: float, axis: str = "x") -> np.ndarray:
    """``n`` drones ``spacing`` apart along ``axis``, centred on the origin."""
    out = np.zeros((n, 3))
    out[:, "xyz".index(axis)] = (np.arange(n) - (n - 1) / 2) * spacing
    return out


def ring_shape(n: int, spacing: float | None = None, radius: float | None = None) -> np.ndarray:
    """``n`` drones evenly on a horizontal circle, drone 1 straight ahead (+y).

    Give the ``radius``, or the ``spacing`` between neighbours (chord length).
    """
    if radius is None:
        if spacing is None:
            raise ScenarioError("formation", "a ring needs a radius or a spacing")
        radius = spacing / (2 * math.sin(math.pi / n)) if n > 1 else 0.0
    ang = np.pi / 2 - 2 * np.pi * np.arange(n) / n
    return np.stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(n)], axis=1)


def grid(n: int, spacing: float, columns: int | None = None) -> np.ndarray:
    """Rows of ``columns`` drones (default ``ceil(sqrt(n))``) in the horizontal plane.

    Row by row from the front (+y) to the back, left (-x) to right in each row; the full
    grid is centred on the origin.
    """
    cols = columns or math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    k = np.arange(n)
    x = (k % cols - (cols - 1) / 2) * spacing
    y = -(k // cols - (rows - 1) / 2) * spacing
    return np.stack([x, y, np.zeros(n)], axis=1)


def rotate_z(points: np.ndarray, heading_deg: float) -> np.ndarray:
    """Turn points about the z axis by ``heading_deg`` (counter-clockwise from above)."""
    a = math.radians(heading_deg)
    R = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0, 0, 1]])
    return np.asarray(points, float) @ R.T
