"""The law's internal model conditioned while the safety filter changes its command,
compiled (numba): the mirror of :func:`formflight.safety.conditioning.condition_model`,
one drone at a time, the same arithmetic (the cofactors of ``M`` in the same order).
Drones are independent: disjoint ranges may run in parallel, bit for bit as one."""

from __future__ import annotations

import numba as nb
import numpy as np

from ._args import Arr

_jit = nb.njit(cache=True, nogil=True)

#: the numbers of safety.conditioning (tests/test_safety_condition.py ties them)
SINGULAR = 1e-12


@_jit
def condition_range(z: Arr, K: Arr, gap: Arr, which: Arr, law: Arr, lo: int, hi: int) -> None:
    """Drones ``lo <= i < hi`` of ``condition_model``: ``z`` (N, 3, phi+1) in place, ``K``
    (N, 3, 6 + 3(phi+1)), ``gap`` and ``law`` (N, 3) m/s^2, ``which`` (N,) bool."""
    phi = z.shape[2] - 1
    M = np.empty((3, 3))
    adj = np.empty((3, 3))
    for i in range(lo, hi):
        if not which[i]:
            continue
        f2 = 0.0
        l2 = 0.0
        for a in range(3):
            fa = law[i, a] + gap[i, a]
            f2 += fa * fa
            l2 += law[i, a] * law[i, a]
        if not f2 <= l2:  # the filter pushed harder than the law: not windup
            continue
        big = 0.0
        for r in range(3):
            for a in range(3):
                M[r, a] = K[i, r, 6 + a * (phi + 1) + phi]
                big = max(big, abs(M[r, a]))
        c00 = M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1]
        c01 = M[1, 2] * M[2, 0] - M[1, 0] * M[2, 2]
        c02 = M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]
        det = M[0, 0] * c00 + M[0, 1] * c01 + M[0, 2] * c02
        if not abs(det) > SINGULAR * big * big * big:
            continue
        adj[0, 0], adj[1, 0], adj[2, 0] = c00, c01, c02
        adj[0, 1] = M[0, 2] * M[2, 1] - M[0, 1] * M[2, 2]
        adj[1, 1] = M[0, 0] * M[2, 2] - M[0, 2] * M[2, 0]
        adj[2, 1] = M[0, 1] * M[2, 0] - M[0, 0] * M[2, 1]
        adj[0, 2] = M[0, 1] * M[1, 2] - M[0, 2] * M[1, 1]
        adj[1, 2] = M[0, 2] * M[1, 0] - M[0, 0] * M[1, 2]
        adj[2, 2] = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        g0, g1, g2 = gap[i, 0], gap[i, 1], gap[i, 2]
        for a in range(3):
            z[i, a, phi] += (adj[a, 0] * g0 + adj[a, 1] * g1 + adj[a, 2] * g2) / det
