"""Communication digraph: node 0 is the virtual leader, nodes 1..N the drones.

``a_ij > 0`` when node ``j`` sends to node ``i``; the graph is held as its edge list
(O(N + E) memory), with ``adjacency[i, j] = a_ij`` available densely for small graphs.
``H = L_s + diag(a_10, ..., a_N0)``; Assumption 1 is a spanning tree rooted at node 0.
Consensus sums are formed as pairwise differences ``sum_j a_ij (y_j - y_i)``, which are
cheaper for an adaptive integrator than Laplacian products.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ScenarioError
from .assumptions import unreachable_error
from .spectrum import DENSE_SPECTRUM_MAX, min_re_eig

if TYPE_CHECKING:
    import scipy.sparse


def node_error(node: int, n_drones: int) -> str | None:
    """Why ``node`` cannot be a node of a graph of ``n_drones`` drones, or None."""
    if not 0 <= node <= n_drones:
        return f"node {node} is out of range 0..{n_drones} (0 is the leader, drones 1..{n_drones})"
    return None


def edge_error(src: int, dst: int, weight: float) -> str | None:
    """Why ``src -> dst`` with ``weight`` cannot be an edge, or None."""
    if not math.isfinite(weight):
        return f"weight {weight:g} must be finite and > 0"
    if weight <= 0:
        return f"weight {weight:g} must be > 0 (leave the edge out for no link)"
    if src == dst:
        return f"self-loop at node {src}; an edge needs two different nodes"
    if dst == 0:
        return "edge into the leader (node 0): the leader listens to nobody"
    return None


#: components up to this size have their blocks stacked and solved in one batched call
_BATCHED_MAX = 32


def _validated(
    n: int, src: np.ndarray, dst: np.ndarray, w: np.ndarray, field: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The edge arrays checked (nodes, weights, no self-loops, none into the leader, no
    duplicates) and sorted by receiver, then sender; the first bad edge is a
    :class:`ScenarioError` naming ``field[k]`` (``k`` its position as given)."""
    bad = ~((src >= 0) & (src <= n) & (dst >= 0) & (dst <= n))
    bad |= ~np.isfinite(w) | (w <= 0) | (src == dst) | (dst == 0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        j, i, x = int(src[k]), int(dst[k]), float(w[k])
        problem = node_error(j, n) or node_error(i, n) or edge_error(j, i, x)
        raise ScenarioError(f"{field}[{k}]", str(problem))
    order = np.lexsort((src, dst))
    src, dst, w = src[order], dst[order], w[order]
    dup = (src[1:] == src[:-1]) & (dst[1:] == dst[:-1])
    if dup.any():
        k = int(order[np.flatnonzero(dup)[0] + 1])
        raise ScenarioError(
            f"{field}[{k}]", f"duplicate edge {int(src[k])} -> {int(dst[k])}; give each edge once"
        )
    return src, dst, w


class Graph:
    """Weighted digraph on nodes ``0..N`` (0 the virtual leader), held as its E edges.

    ``src``, ``dst`` (E,) int64 and ``weight`` (E,) float: node ``src[k]`` sends to
    ``dst[k]`` with weight ``a_{dst src} > 0``, sorted by receiver then sender. Memory
    and work are O(N + E): nothing dense N x N is formed unless :attr:`adjacency` is
    asked for. ``Graph(A)`` takes an (N+1, N+1) matrix, dense or scipy sparse, with
    ``A[i, j] = a_ij`` the weight of ``j -> i``; :meth:`from_edges` and
    :meth:`from_arrays` take edges.
    """

    __slots__ = ("__dict__", "dst", "n_drones", "src", "weight")
    n_drones: int
    src: np.ndarray
    dst: np.ndarray
    weight: np.ndarray

    def __init__(self, adjacency: Any) -> None:
        import scipy.sparse

        if scipy.sparse.issparse(adjacency):
            A = scipy.sparse.coo_array(adjacency)
            shape, rows, cols, vals = A.shape, A.row, A.col, A.data.astype(float)
            keep = vals != 0
            rows, cols, vals = rows[keep], cols[keep], vals[keep]
        else:
            try:
                D = np.array(adjacency, dtype=float)
            except (TypeError, ValueError) as exc:
                raise ScenarioError(
                    "graph.adjacency", f"must be a matrix of numbers ({exc})"
                ) from None
            shape = D.shape
            if D.ndim == 2 and D.shape[0] == D.shape[1] and not np.all(np.isfinite(D)):
                raise ScenarioError("graph.adjacency", "contains NaN or infinity")
            rows, cols = np.nonzero(D) if D.ndim == 2 else (np.zeros(0, int),) * 2
            vals = D[rows, cols] if D.ndim == 2 else np.zeros(0)
        if len(shape) != 2 or shape[0] != shape[1] or shape[0] < 2:
            raise ScenarioError(
                "graph.adjacency",
                f"must be a square (N+1) x (N+1) matrix with N >= 1, got {tuple(shape)}",
            )
        if not np.all(np.isfinite(vals)):
            raise ScenarioError("graph.adjacency", "contains NaN or infinity")
        for bad, why in (
            (vals < 0, "weight {w:g} is negative; weights must be >= 0"),
            (rows == cols, "self-loop at node {i}; remove it"),
            (rows == 0, "the leader (node 0) listens to nobody; row 0 must be zero"),
        ):
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                i, j = int(rows[k]), int(cols[k])
                raise ScenarioError(f"graph.adjacency[{i}][{j}]", why.format(w=float(vals[k]), i=i))
        self._set(shape[0] - 1, cols.astype(np.int64), rows.astype(np.int64), vals)

    def _set(
        self, n: int, src: np.ndarray, dst: np.ndarray, w: np.ndarray, reachable: bool = True
    ) -> None:
        order = np.lexsort((src, dst))
        for name, arr in (("src", src[order]), ("dst", dst[order]), ("weight", w[order])):
            arr = np.ascontiguousarray(arr)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "n_drones", int(n))
        if reachable and self.unreachable:
            raise unreachable_error(self.unreachable, "graph")

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"Graph is immutable; cannot set {name!r}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuilt, (self.n_drones, self.src, self.dst, self.weight))

    @classmethod
    def from_arrays(
        cls,
        n_drones: int,
        src: Any,
        dst: Any,
        weight: Any = 1.0,
        field: str = "graph.edges",
        require_reachable: bool = True,
    ) -> Graph:
        """From edge arrays (E,): ``src[k] -> dst[k]`` with ``weight[k]`` (a scalar: every
        edge); checked vectorised, the first bad edge named ``field[k]``. Assumption 1 (every
        drone reachable from the leader) is enforced unless ``require_reachable`` is False
        (a scenario file's graph, which ``formflight check`` reports on)."""
        s = np.asarray(src, dtype=np.int64).ravel()
        d = np.asarray(dst, dtype=np.int64).ravel()
        w = np.broadcast_to(np.asarray(weight, dtype=float), s.shape).copy()
        if d.shape != s.shape:
            raise ScenarioError(field, f"{s.size} senders but {d.size} receivers")
        s, d, w = _validated(int(n_drones), s, d, w, field)
        g = cls.__new__(cls)
        g._set(int(n_drones), s, d, w, require_reachable)
        return g

    @classmethod
    def from_edges(
        cls, n_drones: int, edges: Iterable[tuple[int, int] | tuple[int, int, float]]
    ) -> Graph:
        """Build from ``(from, to)`` or ``(from, to, weight)`` tuples (weight 1 by default)."""
        items = [tuple(e) for e in edges]
        src = np.array([int(e[0]) for e in items], dtype=np.int64)
        dst = np.array([int(e[1]) for e in items], dtype=np.int64)
        w = np.array([float(e[2]) if len(e) > 2 else 1.0 for e in items], dtype=float)
        return cls.from_arrays(n_drones, src, dst, w)

    # -- the edges ---------------------------------------------------------------------------
    @property
    def n_edges(self) -> int:
        return int(self.src.size)

    @property
    def edges(self) -> list[tuple[int, int, float]]:
        """All edges ``(from, to, weight)``, sorted by receiver then sender."""
        return [
            (int(j), int(i), float(w))
            for j, i, w in zip(self.src.tolist(), self.dst.tolist(), self.weight.tolist())
        ]

    @cached_property
    def sparse(self) -> scipy.sparse.csr_array:
        """The adjacency (N+1, N+1) as a CSR matrix, ``[i, j] = a_ij`` (j -> i)."""
        import scipy.sparse

        m = self.n_drones + 1
        return scipy.sparse.csr_array((self.weight, (self.dst, self.src)), shape=(m, m))

    @cached_property
    def adjacency(self) -> np.ndarray:
        """The adjacency (N+1, N+1) as a dense array: O(N^2) memory, for small graphs and
        tests; nothing in formflight's hot paths or checks uses it."""
        A = self.sparse.toarray()
        A.setflags(write=False)
        return A

    @cached_property
    def leader_weights(self) -> np.ndarray:
        """``a_i0`` for drones 1..N, shape (N,)."""
        w = np.zeros(self.n_drones)
        lead = self.src == 0
        w[self.dst[lead] - 1] = self.weight[lead]
        w.setflags(write=False)
        return w

    @cached_property
    def in_degree(self) -> np.ndarray:
        """``d_i = sum_j a_ij + a_i0`` for drones 1..N, shape (N,)."""
        d = np.bincount(self.dst - 1, weights=self.weight, minlength=self.n_drones)
        d.setflags(write=False)
        return d

    @cached_property
    def laplacian(self) -> scipy.sparse.csr_array:
        """``L_s`` among the drones, (N, N) sparse."""
        import scipy.sparse

        Ad = self.sparse[1:, 1:]
        deg = np.asarray(Ad.sum(axis=1)).ravel()
        return scipy.sparse.csr_array(scipy.sparse.diags_array(deg) - Ad)

    @cached_property
    def H(self) -> scipy.sparse.csr_array:
        """``H = L_s + diag(a_i0)``, (N, N) sparse."""
        import scipy.sparse

        return scipy.sparse.csr_array(
            self.laplacian + scipy.sparse.diags_array(self.leader_weights)
        )

    @cached_property
    def _components(self) -> tuple[int, np.ndarray]:
        """Strongly connected components of the drones' graph: ``(count, label (N,))``."""
        import scipy.sparse
        import scipy.sparse.csgraph

        drones = self.src > 0
        m = scipy.sparse.csr_array(
            (np.ones(int(drones.sum())), (self.src[drones] - 1, self.dst[drones] - 1)),
            shape=(self.n_drones, self.n_drones),
        )
        count, label = scipy.sparse.csgraph.connected_components(
            m, directed=True, connection="strong"
        )
        return int(count), np.asarray(label)

    @cached_property
    def _spectrum(self) -> tuple[float, int]:
        """``min Re eig(H)`` and the size of the largest strongly connected component.

        Ordered by its strongly connected components, ``H`` is block triangular, so its
        eigenvalues are those of the components' diagonal blocks: a lone drone's is its
        in-degree, a component of up to :data:`DENSE_SPECTRUM_MAX` drones is solved
        densely (exact), a larger one by ARPACK (an estimate).
        """
        count, label = self._components
        sizes = np.bincount(label, minlength=count)
        single = sizes[label] == 1
        best = float(self.in_degree[single].min()) if single.any() else math.inf
        # the blocks of small components at once, built from the edges: (K, s, s) per size
        order = np.argsort(label, kind="stable")
        starts = np.cumsum(sizes) - sizes
        pos = np.empty(self.n_drones, dtype=np.int64)
        pos[order] = np.arange(self.n_drones) - starts[label[order]]
        drones = self.src > 0
        src, dst, w = self.src[drones] - 1, self.dst[drones] - 1, self.weight[drones]
        inner = label[src] == label[dst]
        src, dst, w = src[inner], dst[inner], w[inner]
        for size in np.unique(sizes[(sizes > 1) & (sizes <= _BATCHED_MAX)]):
            comps = np.flatnonzero(sizes == size)
            k = np.full(count, -1, dtype=np.int64)
            k[comps] = np.arange(comps.size)
            blocks = np.zeros((comps.size, size, size))
            nodes = np.flatnonzero(k[label] >= 0)
            blocks[k[label[nodes]], pos[nodes], pos[nodes]] = self.in_degree[nodes]
            e = k[label[dst]] >= 0
            np.subtract.at(blocks, (k[label[dst[e]]], pos[dst[e]], pos[src[e]]), w[e])
            best = min(best, float(np.linalg.eigvals(blocks).real.min()))
        H = self.H
        for c in np.flatnonzero(sizes > _BATCHED_MAX):
            idx = np.flatnonzero(label == c)
            best = min(best, min_re_eig(H[idx][:, idx]))
        return best, int(sizes.max(initial=0))

    @property
    def min_re_eig_H(self) -> float:
        """Smallest real part of an eigenvalue of ``H`` (> 0 under Assumption 1): exact
        unless a strongly connected component has more than :data:`DENSE_SPECTRUM_MAX`
        drones (then an ARPACK estimate; see :meth:`spectrum_note`)."""
        return self._spectrum[0]

    def spectrum_note(self) -> str | None:
        """None when :attr:`min_re_eig_H` is exact; else how it was estimated."""
        largest = self._spectrum[1]
        if largest <= DENSE_SPECTRUM_MAX:
            return None
        return (
            f"by sparse iterations (ARPACK, inverse iteration; a certified lower bound) for a "
            f"strongly connected component of {largest} > {DENSE_SPECTRUM_MAX} drones"
        )

    @property
    def acyclic(self) -> bool:
        """The drones' graph (leader left out) has no directed cycle."""
        return self._components[0] == self.n_drones

    @cached_property
    def in_neighbour_csr(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """In-neighbours of every drone in CSR form, 0-based: ``(ptr (N+1,), idx (E,), w (E,))``.

        Drone ``i``'s in-neighbours are ``idx[ptr[i]:ptr[i+1]]`` (ascending) with weights
        ``a_ij`` in ``w``; contiguous int64/float64 arrays, as the kernels take them.
        """
        drones = self.src > 0
        dst, src, w = self.dst[drones] - 1, self.src[drones] - 1, self.weight[drones]
        ptr = np.concatenate([[0], np.cumsum(np.bincount(dst, minlength=self.n_drones))])
        return (
            ptr.astype(np.int64),
            np.ascontiguousarray(src, dtype=np.int64),
            np.ascontiguousarray(w, dtype=float),
        )

    def in_neighbours(self, drone: int) -> list[int]:
        """Drones (1-based) that send to ``drone`` (1-based); the leader is not included."""
        ptr, idx, _ = self.in_neighbour_csr
        return [int(j) + 1 for j in idx[ptr[drone - 1] : ptr[drone]]]

    def in_weights(self, drone: int) -> np.ndarray:
        """``a_ij`` of :meth:`in_neighbours` (same order), shape (k,)."""
        ptr, _, w = self.in_neighbour_csr
        return w[ptr[drone - 1] : ptr[drone]].copy()

    @cached_property
    def unreachable(self) -> list[int]:
        """Drones (1-based) with no directed path from node 0 (Assumption 1: none)."""
        return unreachable_from_edges(self.n_drones, self.src, self.dst)

    @cached_property
    def _incidence(self) -> tuple[np.ndarray, np.ndarray, scipy.sparse.csr_array]:
        """Drone-to-drone edges as (src, dst) 0-based indices and the (N, E) weighted scatter."""
        import scipy.sparse  # here: importing formflight.core stays light

        drones = self.src > 0
        src, dst, w = self.src[drones] - 1, self.dst[drones] - 1, self.weight[drones]
        scatter = scipy.sparse.csr_array(
            (w, (dst, np.arange(dst.size))), shape=(self.n_drones, dst.size)
        )
        return src, dst, scatter

    def innovation(self, values: np.ndarray, leader_value: np.ndarray) -> np.ndarray:
        """``sum_j a_ij (y_j - y_i) + a_i0 (y_0 - y_i)`` for every drone.

        ``values`` (N, ...) stacks ``y_i``; ``leader_value`` broadcasts against one ``y_i``.
        """
        src, dst, scatter = self._incidence
        flat = values.reshape(values.shape[0], -1)
        out = scatter @ (flat[src] - flat[dst])
        lead = np.broadcast_to(np.asarray(leader_value, dtype=float), values.shape[1:]).ravel()
        out = out + self.leader_weights[:, None] * (lead[None, :] - flat)
        return np.asarray(out).reshape(values.shape)

    def relabel(self, perm: np.ndarray) -> Graph:
        """The same graph with drone ``perm[k]`` (0-based) becoming drone ``k``."""
        perm = np.asarray(perm, dtype=np.int64)
        new = np.empty(self.n_drones + 1, dtype=np.int64)
        new[0] = 0
        new[perm + 1] = np.arange(1, self.n_drones + 1)
        g = Graph.__new__(Graph)
        g._set(self.n_drones, new[self.src], new[self.dst], self.weight.copy())
        return g


def _rebuilt(n: int, src: np.ndarray, dst: np.ndarray, weight: np.ndarray) -> Graph:
    """A pickled :class:`Graph` back (its edges were checked when it was made)."""
    g = Graph.__new__(Graph)
    g._set(n, np.array(src), np.array(dst), np.array(weight), reachable=False)
    return g


def unreachable_from_edges(n: int, src: np.ndarray, dst: np.ndarray) -> list[int]:
    """Nodes 1..n with no directed path from node 0 along ``src -> dst`` edges."""
    import scipy.sparse
    import scipy.sparse.csgraph

    sends = scipy.sparse.csr_array(
        (np.ones(src.size), (src, dst)), shape=(n + 1, n + 1)
    )  # sends[j, i] > 0: j sends to i
    reached = scipy.sparse.csgraph.breadth_first_order(
        sends, 0, directed=True, return_predecessors=False
    )
    mask = np.ones(n + 1, dtype=bool)
    mask[reached] = False
    return [int(i) for i in np.flatnonzero(mask)]


def local_innovation(
    own: np.ndarray,
    neighbour_values: np.ndarray,
    weights: np.ndarray,
    leader_weight: float = 0.0,
    leader_value: np.ndarray | None = None,
) -> np.ndarray:
    """One drone's ``sum_j a_ij (y_j - y_i) + a_i0 (y_0 - y_i)`` from its inbox.

    ``own`` (...), ``neighbour_values`` (k, ...), ``weights`` (k,).
    """
    d = np.asarray(neighbour_values - own, dtype=float)
    rest = d.shape[1:]
    # np.tensordot(weights, d, axes=(0, 0)) without its Python overhead (~10 us a call, two
    # calls a drone tick): the same single dot product, so the same floating-point result
    w = np.asarray(weights, dtype=float).reshape(1, -1)
    out = np.dot(w, d.reshape(d.shape[0], math.prod(rest))).reshape(rest)
    if leader_weight and leader_value is not None:
        out = out + leader_weight * (leader_value - own)
    return np.asarray(out, dtype=float)


def paper_graph() -> Graph:
    """The graph of the paper's Section 5: 0->1, 1->2, 1->3, 2->3, 2->4, 3->5, unit weights."""
    return Graph.from_edges(5, [(0, 1), (1, 2), (1, 3), (2, 3), (2, 4), (3, 5)])
