"""The graph over time: which edge set is active when, and joint connectivity per window."""

from __future__ import annotations

import numpy as np

from .model import Switching

#: Mixed into the seed of the random switching sequence.
SWITCH_TAG = 0x53574954  # "SWIT"


def switch_tick(t: float, rate_hz: float) -> int:
    """The controller tick from which a switch at ``t`` s holds: the first tick at or after
    it (``from times[k] on``, as a dropout's start; ``1e-9`` absorbs the rounding of a time
    given on a tick)."""
    return int(np.ceil(t * rate_hz - 1e-9))


def graph_sequence(sw: Switching, duration: float) -> list[tuple[float, int]]:
    """``[(start s, graph index), ...]`` over ``[0, duration]``; index -1 is the scenario's
    own graph (before a schedule's first time)."""
    if sw.kind == "schedule":
        order = sw.order or tuple(range(len(sw.times)))
        seq = [(float(t), int(g)) for t, g in zip(sw.times, order)]
        if not seq or seq[0][0] > 0.0:
            seq.insert(0, (0.0, -1))
        return [s for s in seq if s[0] <= duration]
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([sw.seed, SWITCH_TAG])))
    count = int(np.floor(duration / sw.dwell)) + 1
    picks = rng.integers(0, len(sw.graphs), size=count)
    return [(k * sw.dwell, int(g)) for k, g in enumerate(picks)]


def _unreached(n: int, src: np.ndarray, dst: np.ndarray) -> list[int]:
    """Nodes 1..n with no directed path from node 0 along ``src -> dst``: a frontier sweep,
    O(depth x E), vectorised over the edges."""
    seen = np.zeros(n + 1, dtype=bool)
    seen[0] = True
    while True:
        new = dst[seen[src] & ~seen[dst]]
        if new.size == 0:
            break
        seen[new] = True
    return [int(i) for i in np.flatnonzero(~seen)]


def joint_reachability(
    graphs: list[tuple[np.ndarray, np.ndarray]],
    sequence: list[tuple[float, int]],
    window: float,
    duration: float,
    n_drones: int,
) -> list[tuple[float, list[int]]]:
    """For each window ``[k w, (k+1) w)`` of ``[0, duration)``, the nodes (1-based) the union
    of the graphs active in it leaves unreachable from the leader; only failing windows.
    ``graphs[g + 1]`` is graph ``g`` (index 0: the scenario's own graph) as its edges
    ``(src (E,), dst (E,))``, node 0 the leader."""
    out = []
    starts = np.array([s for s, _ in sequence])
    n_win = max(1, int(np.ceil(duration / window - 1e-9)))
    for k in range(n_win):
        a, b = k * window, min((k + 1) * window, duration)
        active = [
            g for (s, g), e in zip(sequence, [*starts[1:].tolist(), np.inf]) if s < b and e > a
        ]
        src = np.concatenate([graphs[g + 1][0] for g in active])
        dst = np.concatenate([graphs[g + 1][1] for g in active])
        bad = _unreached(n_drones, src, dst)
        if bad:
            out.append((a, bad))
    return out
