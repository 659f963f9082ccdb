"""Communication digraph: node 0 is the virtual leader, nodes 1..N the drones.

``adjacency[i, j] = a_ij > 0`` when node ``j`` sends to node ``i``.
``H = L_s + diag(a_10, ..., a_N0)``; Assumption 1 is a spanning tree rooted at node 0.
Consensus sums are formed as pairwise differences ``sum_j a_ij (y_j - y_i)``, which are
cheaper for an adaptive integrator than Laplacian products.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ScenarioError
from .assumptions import unreachable, unreachable_error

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


@dataclass(frozen=True, eq=False)
class Graph:
    """Weighted digraph on nodes ``0..N``; ``adjacency`` has shape (N+1, N+1)."""

    adjacency: np.ndarray

    def __post_init__(self) -> None:
        try:
            A = np.array(self.adjacency, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ScenarioError("graph.adjacency", f"must be a matrix of numbers ({exc})") from None
        if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] < 2:
            raise ScenarioError(
                "graph.adjacency",
                f"must be a square (N+1) x (N+1) matrix with N >= 1, got {A.shape}",
            )
        if not np.all(np.isfinite(A)):
            raise ScenarioError("graph.adjacency", "contains NaN or infinity")
        if np.any(A < 0):
            i, j = np.argwhere(A < 0)[0]
            raise ScenarioError(
                f"graph.adjacency[{i}][{j}]",
                f"weight {A[i, j]:g} is negative; weights must be >= 0",
            )
        if np.any(np.diag(A) != 0):
            i = int(np.flatnonzero(np.diag(A))[0])
            raise ScenarioError(f"graph.adjacency[{i}][{i}]", f"self-loop at node {i}; remove it")
        if np.any(A[0] != 0):
            j = int(np.flatnonzero(A[0])[0])
            raise ScenarioError(
                f"graph.adjacency[0][{j}]",
                "the leader (node 0) listens to nobody; row 0 must be zero",
            )
        A.setflags(write=False)
        object.__setattr__(self, "adjacency", A)
        if self.unreachable:
            raise unreachable_error(self.unreachable, "graph")

    @classmethod
    def from_edges(
        cls, n_drones: int, edges: Iterable[tuple[int, int] | tuple[int, int, float]]
    ) -> Graph:
        """Build from ``(from, to)`` or ``(from, to, weight)`` tuples (weight 1 by default)."""
        A = np.zeros((n_drones + 1, n_drones + 1))
        for k, edge in enumerate(edges):
            src, dst = int(edge[0]), int(edge[1])
            w = float(edge[2]) if len(edge) > 2 else 1.0
            problem = node_error(src, n_drones) or node_error(dst, n_drones)
            problem = problem or edge_error(src, dst, w)
            if problem is None and A[dst, src] != 0:
                problem = f"duplicate edge {src} -> {dst}; give each edge once"
            if problem is not None:
                raise ScenarioError(f"graph.edges[{k}]", problem)
            A[dst, src] = w
        return cls(A)

    @property
    def n_drones(self) -> int:
        return int(self.adjacency.shape[0] - 1)

    @property
    def edges(self) -> list[tuple[int, int, float]]:
        """All edges ``(from, to, weight)``, sorted by receiver then sender."""
        dst, src = np.nonzero(self.adjacency)
        return [(int(j), int(i), float(self.adjacency[i, j])) for i, j in zip(dst, src)]

    @cached_property
    def leader_weights(self) -> np.ndarray:
        """``a_i0`` for drones 1..N, shape (N,)."""
        w = self.adjacency[1:, 0].copy()
        w.setflags(write=False)
        return w

    @cached_property
    def in_degree(self) -> np.ndarray:
        """``d_i = sum_j a_ij + a_i0`` for drones 1..N, shape (N,)."""
        d = self.adjacency[1:, :].sum(axis=1)
        d.setflags(write=False)
        return d

    @cached_property
    def laplacian(self) -> np.ndarray:
        """``L_s`` among the drones, shape (N, N)."""
        Ad = self.adjacency[1:, 1:]
        return np.diag(Ad.sum(axis=1)) - Ad

    @cached_property
    def H(self) -> np.ndarray:
        """``H = L_s + diag(a_i0)``, shape (N, N)."""
        return self.laplacian + np.diag(self.leader_weights)

    @property
    def min_re_eig_H(self) -> float:
        """Smallest real part of an eigenvalue of ``H`` (> 0 under Assumption 1)."""
        return float(np.linalg.eigvals(self.H).real.min())

    def in_neighbours(self, drone: int) -> list[int]:
        """Drones (1-based) that send to ``drone`` (1-based); the leader is not included."""
        return [int(j) for j in np.flatnonzero(self.adjacency[drone, 1:]) + 1]

    @cached_property
    def unreachable(self) -> list[int]:
        """Drones (1-based) with no directed path from node 0 (Assumption 1: none)."""
        return unreachable(self.adjacency)

    @cached_property
    def in_neighbour_csr(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """In-neighbours of every drone in CSR form, 0-based: ``(ptr (N+1,), idx (E,), w (E,))``.

        Drone ``i``'s in-neighbours are ``idx[ptr[i]:ptr[i+1]]`` (ascending) with weights
        ``a_ij`` in ``w``; contiguous int64/float64 arrays, as the kernels take them.
        """
        Ad = self.adjacency[1:, 1:]
        dst, src = np.nonzero(Ad)  # sorted by receiver, then sender
        ptr = np.concatenate([[0], np.cumsum(np.bincount(dst, minlength=self.n_drones))])
        return (
            ptr.astype(np.int64),
            src.astype(np.int64),
            np.ascontiguousarray(Ad[dst, src], dtype=float),
        )

    @cached_property
    def _incidence(self) -> tuple[np.ndarray, np.ndarray, scipy.sparse.csr_array]:
        """Drone-to-drone edges as (src, dst) 0-based indices and the (N, E) weighted scatter."""
        import scipy.sparse  # here: importing formflight.core stays light

        Ad = self.adjacency[1:, 1:]
        dst, src = np.nonzero(Ad)
        w = Ad[dst, src]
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
        order = np.concatenate([[0], np.asarray(perm) + 1])
        return Graph(self.adjacency[np.ix_(order, order)])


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
    out = np.tensordot(np.asarray(weights, dtype=float), neighbour_values - own, axes=(0, 0))
    if leader_weight and leader_value is not None:
        out = out + leader_weight * (leader_value - own)
    return np.asarray(out, dtype=float)


def paper_graph() -> Graph:
    """The graph of the paper's Section 5: 0->1, 1->2, 1->3, 2->3, 2->4, 3->5, unit weights."""
    return Graph.from_edges(5, [(0, 1), (1, 2), (1, 3), (2, 3), (2, 4), (3, 5)])
