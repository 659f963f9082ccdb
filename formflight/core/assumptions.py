"""The paper's standing assumptions, each one predicate and one message; well-formed arrays.

* Assumption 1: every drone is reachable from the leader (node 0) by a directed path;
* the leader's modes do not decay (every eigenvalue of ``S0`` has ``Re >= 0``, eq. (6));
* every drone is fully actuated (``rank(Gamma_i^o) = 3``).

The constructors of :class:`~formflight.core.graph.Graph`,
:class:`~formflight.core.leader.Leader` and :class:`~formflight.core.plant.Plant`, the
scenario loader and ``formflight check`` all use these predicates and messages.
:func:`finite_array` is the one guard of the arrays the Python API takes.
"""

from __future__ import annotations

import numpy as np

from ..errors import ScenarioError

#: Eigenvalues with real part below ``-DECAY_TOL * max(1, |eig|)`` count as decaying modes.
DECAY_TOL = 1e-9
#: Relative singular-value floor below which ``Gamma^o`` counts as rank deficient.
RANK_TOL = 1e-9


def finite_array(name: str, value: object, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a read-only float array of ``shape`` (None: any size) with finite entries;
    else a :class:`ScenarioError` naming the field ``name``."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(name, f"must be numbers ({exc})") from None
    if arr.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, arr.shape)):
        want = " x ".join("n" if s is None else str(s) for s in shape)
        raise ScenarioError(name, f"must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(name, "contains NaN or infinity; every entry must be finite")
    arr.setflags(write=False)
    return arr


def _plural(items: list[int], word: str) -> str:
    return f"{word}{'s' if len(items) > 1 else ''}"


# -- Assumption 1 -------------------------------------------------------------------------


def unreachable(adjacency: np.ndarray) -> list[int]:
    """Drones (1-based) with no directed path from node 0 (``adjacency[i, j]``: j -> i)."""
    import scipy.sparse.csgraph  # here: importing formflight.core stays light

    A = np.asarray(adjacency)
    sends = scipy.sparse.csr_array(A.T)  # sends[j, i] > 0: j sends to i
    reached = scipy.sparse.csgraph.breadth_first_order(
        sends, 0, directed=True, return_predecessors=False
    )
    mask = np.ones(A.shape[0], dtype=bool)
    mask[reached] = False
    return [int(i) for i in np.flatnonzero(mask)]


def unreachable_error(bad: list[int], field: str, source: str | None = None) -> ScenarioError:
    """The error for drones ``bad`` (1-based) that cannot be reached from the leader."""
    return ScenarioError(
        field,
        "Assumption 1 fails: no spanning tree rooted at the leader (node 0); "
        f"{_plural(bad, 'drone')} {', '.join(map(str, bad))} "
        f"receive{'' if len(bad) > 1 else 's'} no leader information. Add an edge "
        "from the leader or from a reachable drone to each of them.",
        source,
    )


# -- the leader's modes -------------------------------------------------------------------


def decay_floor(eig: np.ndarray) -> float:
    """``DECAY_TOL * max(1, max |eig|)``: real parts within this of 0 count as 0."""
    return DECAY_TOL * max(1.0, float(np.abs(eig).max(initial=0.0)))


def decaying_modes(S0: np.ndarray) -> np.ndarray:
    """Eigenvalues of ``S0`` (q, q) with ``Re < 0`` beyond :func:`decay_floor`."""
    eig = np.linalg.eigvals(S0)
    return np.asarray(eig[eig.real < -decay_floor(eig)])


def decaying_error(modes: np.ndarray, source: str | None = None) -> ScenarioError:
    """The error for a leader with the decaying eigenvalues ``modes``."""
    return ScenarioError(
        "leader.S0",
        f"has decaying modes (eigenvalues {', '.join(f'{z:.4g}' for z in modes)} with "
        "Re < 0); a reference signal must not decay: every eigenvalue of S0 needs "
        "Re >= 0 (paper eq. (6))",
        source,
    )


# -- rank of Gamma_i^o ---------------------------------------------------------------------


def gamma_ranks(Gamma_nom: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Numerical ranks (N,) of the stack ``Gamma_nom`` (N, 3, 3) and its singular values (N, 3)."""
    sv = np.linalg.svd(Gamma_nom, compute_uv=False)
    floor = RANK_TOL * np.maximum(sv[:, :1], 1e-300)
    return (sv > floor).sum(axis=1), sv


def rank_deficient(Gamma_nom: np.ndarray) -> list[int]:
    """Drones (1-based) whose ``Gamma_i^o`` (of the stack (N, 3, 3)) has rank < 3."""
    ranks, _ = gamma_ranks(Gamma_nom)
    return [int(i) + 1 for i in np.flatnonzero(ranks < 3)]


def rank_error(
    Gamma_nom: np.ndarray, bad: list[int], field: str, source: str | None = None
) -> ScenarioError:
    """The error for the rank-deficient drones ``bad`` (1-based) of ``Gamma_nom`` (N, 3, 3)."""
    sv = gamma_ranks(Gamma_nom)[1][bad[0] - 1]
    return ScenarioError(
        field,
        f"rank(Gamma_i^o) < 3 for {_plural(bad, 'drone')} {', '.join(map(str, bad))} "
        f"(singular values {', '.join(f'{s:.3g}' for s in sv)}); every drone must be "
        "fully actuated: Gamma_i^o needs rank 3",
        source,
    )
