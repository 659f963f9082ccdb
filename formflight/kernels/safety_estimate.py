"""Each drone's fitted model for its safety filter, compiled (numba): the mirror of
:class:`formflight.safety.estimate.ModelEstimate`, one drone at a time, no allocation.

:func:`estimate_update` is one tick of the recursive least squares of ``a - (E^o v +
Gamma^o u) = Theta^T [v; Gamma^o u; 1]``; :func:`estimate_model` forms ``(E, G, d)`` from
``Theta``, keeping the nominal input gain where the fitted one is ill-conditioned or has
flipped its determinant's sign (its Frobenius condition number from the cofactors, as
numpy's ``cond(G, "fro")``). Drones are independent: disjoint ranges may run in parallel.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ._args import Arr

_jit = nb.njit(cache=True, nogil=True)
_inline = nb.njit(cache=True, nogil=True, inline="always")


@_jit
def estimate_update(
    theta: Arr, P: Arr, v_now: Arr, v_before: Arr, u_before: Arr, E_nom: Arr, G_nom: Arr,
    tick: float, drift: float, noise: float, miss: Arr, lo: int, hi: int,
) -> None:  # fmt: skip
    """Drones ``lo <= i < hi`` of ``ModelEstimate.update``: ``theta`` (N, 7, 3) and ``P``
    (N, 7, 7) in place; ``miss`` (N,) each drone's ``|measured - predicted|`` m/s^2."""
    phi = np.empty(7)
    y = np.empty(3)
    Pphi = np.empty(7)
    for i in range(lo, hi):
        vb, ub, G, E = v_before[i], u_before[i], G_nom[i], E_nom[i]
        for x in range(3):
            phi[x] = vb[x]
            phi[3 + x] = G[x, 0] * ub[0] + G[x, 1] * ub[1] + G[x, 2] * ub[2]
        phi[6] = 1.0
        th = theta[i]
        m2 = 0.0
        for x in range(3):
            nominal = E[x, 0] * vb[0] + E[x, 1] * vb[1] + E[x, 2] * vb[2] + phi[3 + x]
            pred = 0.0
            for k in range(7):
                pred += phi[k] * th[k, x]
            y[x] = (v_now[i, x] - vb[x]) / tick - nominal - pred
            m2 += y[x] * y[x]
        miss[i] = np.sqrt(m2)
        Pi = P[i]
        for k in range(7):
            Pi[k, k] += drift
        den = noise
        for k in range(7):
            s = 0.0
            for j in range(7):
                s += Pi[k, j] * phi[j]
            Pphi[k] = s
            den += phi[k] * s
        for k in range(7):
            g = Pphi[k] / den
            for x in range(3):
                th[k, x] += g * y[x]
            for j in range(7):
                Pi[k, j] -= g * Pphi[j]


@_inline
def _det3(G: Arr) -> float:
    return (
        G[0, 0] * (G[1, 1] * G[2, 2] - G[1, 2] * G[2, 1])
        - G[0, 1] * (G[1, 0] * G[2, 2] - G[1, 2] * G[2, 0])
        + G[0, 2] * (G[1, 0] * G[2, 1] - G[1, 1] * G[2, 0])
    )


@_jit
def condition3(G: Arr) -> float:
    """The Frobenius-norm condition number ``|G|_F |G^-1|_F`` of a 3 x 3 matrix (``inf``
    if singular; numpy's ``cond(G, "fro")``), from its cofactors: ``G^-1 = adj(G) / det G``."""
    g2 = 0.0
    c2 = 0.0
    for r in range(3):
        r1, r2 = (r + 1) % 3, (r + 2) % 3
        for c in range(3):
            c1, c2_ = (c + 1) % 3, (c + 2) % 3
            g2 += G[r, c] * G[r, c]
            cof = G[r1, c1] * G[r2, c2_] - G[r1, c2_] * G[r2, c1]
            c2 += cof * cof
    det = abs(_det3(G))
    if det == 0.0:
        return np.inf
    return np.sqrt(g2) * np.sqrt(c2) / det


@_jit
def estimate_model(
    theta: Arr, E_nom: Arr, G_nom: Arr, max_condition: float, E: Arr, G: Arr, d: Arr,
    lo: int, hi: int, need: Arr,
) -> None:  # fmt: skip
    """Drones ``lo <= i < hi`` of ``ModelEstimate.model`` into ``E``, ``G`` (N, 3, 3) and
    ``d`` (N, 3); only those with ``need[i]`` when ``need`` (bool) has N entries."""
    every = need.shape[0] == 0
    for i in range(lo, hi):
        if not every and not need[i]:
            continue
        th, En, Gn, Gi = theta[i], E_nom[i], G_nom[i], G[i]
        for r in range(3):
            d[i, r] = th[6, r]
            for c in range(3):
                E[i, r, c] = En[r, c] + th[c, r]
                s = Gn[r, c]
                for j in range(3):
                    s += th[3 + j, r] * Gn[j, c]
                Gi[r, c] = s
        fitted, nominal = _det3(Gi), _det3(Gn)
        if not (condition3(Gi) < max_condition and np.sign(fitted) == np.sign(nominal)):
            for r in range(3):
                for c in range(3):
                    Gi[r, c] = Gn[r, c]
