"""Delay margin of the observer's consensus loop at ``alpha_0`` (``formflight check``).

Linearised at ``alpha_i = alpha_0`` (so ``S_i = S = companion(alpha_0)`` and ``L_i = L``,
the observer Riccati gain), with every message delayed by ``tau`` and the receiver's own
value not delayed (as the engine uses it), the error ``xi_i = zeta_i - z_0`` (``z_0`` the
leader's state in companion coordinates) of one axis obeys

    xi_i' = S xi_i + mu_i L (sum_j a_ij W xi_j(t - tau) - d_i W xi_i(t)) + forcing,

``d_i = sum_j a_ij + a_i0``, ``W = e_1^T``; the forcing (``p_0(t - tau) - p_0(t)``) is the
lag, not the stability. Stacked over the drones: ``x' = A0 x + A1 x(t - tau)`` with
``A0 = blockdiag(S - mu_i d_i L W)``, ``A1 = [mu_i a_ij L W]``. Two margins:

* :func:`delay_margin` (continuous time, any ``A0, A1``): the smallest ``tau`` at which a
  root of ``det(s I - A0 - A1 e^{-s tau})`` reaches the imaginary axis, by the frequency
  sweep: a root at ``s = j w`` needs an eigenvalue ``lambda`` of ``(j w I - A0)^{-1} A1``
  with ``|lambda| = 1``, and then ``tau = (arg lambda mod 2 pi) / w``. Needs ``A0 + A1``
  Hurwitz (stable without delay); ``inf`` when no eigenvalue ever reaches the unit circle
  (delay-independent stability, e.g. an acyclic graph, where ``A1`` is nilpotent).
* :func:`tick_delay_margin` (the sampled engine's arithmetic): a message stamped at tick
  ``k`` is used from tick ``k + D``, ``D = ceil(delay * rate)``; each drone advances
  ``zeta`` exactly over a period with its consensus input held, ``x_{k+1} = Phi x_k +
  Gam (A (x) W) x_{k-D}`` (``Phi, Gam`` the ZOH of ``S - mu d_i L W`` and ``mu L``), and with
  ``hold = "extrapolate"`` the held value is carried forward by the receiver's own
  estimate, which adds ``Gam d_i W (I - expm(-S D dt))`` to the own term. Stable iff the
  augmented matrix over ``(x_k, ..., x_{k-D})`` has spectral radius below 1; the margin is
  the smallest unstable ``D``, searched by doubling and bisection (assumes the stable
  delays form an interval from 0: checked by a full scan in the tests).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from ..core.graph import Graph
from ..core.leader import companion
from ..core.observer import observer_gain, observer_riccati
from ..core.zoh import zoh

#: Frequencies the sweep samples (log-spaced) before refining each crossing.
SWEEP_POINTS = 4000
#: Largest tick delay :func:`tick_delay_margin` searches.
TICK_CAP = 4096
#: Augmented systems larger than this use ARPACK for the spectral radius.
DENSE_MAX = 2500


@dataclass(frozen=True)
class ObserverLoop:
    """The observer's consensus loop at ``alpha_0``, one axis: ``n = N phi`` states."""

    S: np.ndarray  # (phi, phi) companion(alpha_0)
    L: np.ndarray  # (phi,) observer gain
    graph: Graph  # node 0 the leader
    mu_zeta: np.ndarray  # (N,)

    @property
    def n_drones(self) -> int:
        return self.graph.n_drones

    @property
    def phi(self) -> int:
        return int(self.S.shape[0])

    @property
    def degree(self) -> np.ndarray:
        return self.graph.in_degree

    @property
    def acyclic(self) -> bool:
        """The drones' graph has no directed cycle (``A1`` nilpotent)."""
        return self.graph.acyclic

    def _drones(self) -> np.ndarray:
        """The drone-to-drone adjacency (N, N), dense: for the bounded loops of graphs with
        cycles only (:data:`DENSE_MAX`)."""
        return np.asarray(self.graph.sparse[1:, 1:].toarray())

    def continuous(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A0, A1)`` of ``x' = A0 x + A1 x(t - tau)``, (N phi, N phi) each."""
        n, phi = self.n_drones, self.phi
        LW = np.outer(self.L, np.eye(phi)[0])
        A0 = np.zeros((n * phi, n * phi))
        A1 = np.kron(self._drones() * self.mu_zeta[:, None], LW)
        for i in range(n):
            b = slice(i * phi, (i + 1) * phi)
            A0[b, b] = self.S - self.mu_zeta[i] * self.degree[i] * LW
        return A0, A1

    def blocks(self, dt: float, D: int, hold: str) -> tuple[np.ndarray, np.ndarray]:
        """Each drone's own tick map ``Phi`` (N, phi, phi) and input ``Gam`` (N, phi, 1) at
        period ``dt``: the diagonal blocks of :meth:`ticks`, O(N) memory."""
        phi = self.phi
        W = np.eye(phi)[0]
        d = self.degree
        LW = np.outer(self.L, W)
        F = self.S[None] - (self.mu_zeta * d)[:, None, None] * LW[None]
        G = (self.mu_zeta[:, None] * self.L[None, :])[:, :, None]  # (N, phi, 1)
        Phi, Gam = zoh(F, G, dt)
        if hold == "extrapolate" and D > 0:
            back = W @ (np.eye(phi) - scipy.linalg.expm(-self.S * D * dt))  # (phi,)
            Phi = Phi + d[:, None, None] * Gam * back[None, None, :]
        return Phi, Gam

    def ticks(self, dt: float, D: int, hold: str) -> tuple[np.ndarray, np.ndarray]:
        """``(F0, F1)`` of ``x_{k+1} = F0 x_k + F1 x_{k-D}`` (per axis) at period ``dt``,
        dense (N phi, N phi): for the bounded loops of graphs with cycles."""
        W = np.eye(self.phi)[0]
        Phi, Gam = self.blocks(dt, D, hold)
        F0 = scipy.linalg.block_diag(*Phi)
        F1 = np.kron(self._drones(), np.outer(np.ones(1), W))  # (N, N phi)
        Gb = scipy.linalg.block_diag(*Gam)  # (N phi, N)
        return F0, Gb @ F1


def observer_loop(
    alpha0: np.ndarray, graph: Graph | np.ndarray, mu_zeta: np.ndarray | float
) -> ObserverLoop:
    """The loop of a scenario: ``S = companion(alpha_0)``, ``L`` from the observer CARE;
    ``graph`` a :class:`Graph` (or a small dense adjacency (N+1, N+1))."""
    alpha0 = np.asarray(alpha0, dtype=float)
    g = graph if isinstance(graph, Graph) else Graph(np.asarray(graph, dtype=float))
    mu = np.broadcast_to(np.asarray(mu_zeta, dtype=float), (g.n_drones,)).copy()
    return ObserverLoop(companion(alpha0), observer_gain(observer_riccati(alpha0)), g, mu)


def _hurwitz(M: np.ndarray) -> bool:
    return bool(np.linalg.eigvals(M).real.max() < -1e-12 * max(1.0, float(np.abs(M).max())))


def _crossings(M: Callable[[float], np.ndarray], grid: np.ndarray) -> list[tuple[float, complex]]:
    """Where an eigenvalue of ``M(x)`` crosses the unit circle along the sorted ``grid``
    (a change in how many lie outside, refined by bisection): ``(x, lambda)`` pairs, one
    for each eigenvalue on the circle at the crossing."""

    def outside(x: float) -> int:
        return int(np.count_nonzero(np.abs(np.linalg.eigvals(M(x))) > 1.0))

    counts = [outside(float(x)) for x in grid]
    out = []
    for k in np.flatnonzero(np.diff(counts) != 0):
        lo, hi, c_lo = float(grid[k]), float(grid[k + 1]), counts[k]
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if outside(mid) == c_lo:
                lo = mid
            else:
                hi = mid
        x = 0.5 * (lo + hi)
        lam = np.linalg.eigvals(M(x))
        gap = np.abs(np.abs(lam) - 1.0)
        # every eigenvalue on the circle here (symmetric graphs cross several at once)
        for z in lam[gap <= max(1e-6, 10.0 * float(gap.min()))]:
            out.append((x, complex(z)))
    return out


def _resonances(centres: np.ndarray, widths: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Extra sweep points around lightly damped modes, where ``lambda`` moves fast."""
    pts = [c + w * np.linspace(-60.0, 60.0, 241) for c, w in zip(centres, widths) if w > 0]
    x = np.concatenate(pts) if pts else np.zeros(0)
    return x[(x > lo) & (x < hi)]


def delay_margin(A0: np.ndarray, A1: np.ndarray, points: int = SWEEP_POINTS) -> float:
    """Smallest ``tau >= 0`` at which ``x' = A0 x + A1 x(t - tau)`` loses stability (s):
    ``0`` when ``A0 + A1`` is not Hurwitz, ``inf`` when stable for every delay.

    Frequency sweep over ``w`` in ``[1e-4, 1e4] * scale`` (``scale`` the norm of
    ``A0, A1``), densified around the lightly damped modes of ``A0``: where the count of
    eigenvalues of ``(j w I - A0)^{-1} A1`` outside the unit circle changes, bisection
    finds the crossing ``w_c`` and its eigenvalue ``lambda`` on the circle gives ``tau =
    (arg lambda mod 2 pi) / w_c``. Two crossings in opposite directions between two
    samples, or one that merely touches the circle, are missed (hence the dense sweep).
    """
    A0 = np.asarray(A0, dtype=float)
    A1 = np.asarray(A1, dtype=float)
    if not _hurwitz(A0 + A1):
        return 0.0
    if not np.any(A1):
        return math.inf
    n = A0.shape[0]
    scale = max(float(np.linalg.norm(A0, 2)), float(np.linalg.norm(A1, 2)), 1e-300)
    lo, hi = 1e-4 * scale, 1e4 * scale
    ev = np.linalg.eigvals(A0)
    up = ev[ev.imag > 0]
    grid = np.unique(
        np.concatenate([np.geomspace(lo, hi, points), _resonances(up.imag, -up.real, lo, hi)])
    )
    eye = np.eye(n)

    def M(w: float) -> np.ndarray:
        return np.linalg.solve(1j * w * eye - A0, A1)

    taus = [(math.atan2(z.imag, z.real) % (2 * math.pi)) / w for w, z in _crossings(M, grid)]
    return min(taus, default=math.inf)


def tick_crossing(F0: np.ndarray, F1: np.ndarray, points: int = SWEEP_POINTS) -> float:
    """Smallest real ``D >= 0`` at which a root of ``z^D (z I - F0) - F1`` reaches the unit
    circle (``inf``: none), by the sweep of :func:`delay_margin` on ``z = e^{j theta}``:
    ``D = (arg lambda mod 2 pi) / theta`` for an eigenvalue ``lambda`` of
    ``(z I - F0)^{-1} F1`` on the circle. The tick system is stable for every whole
    ``D`` below it when it is stable at ``D = 0``."""
    n = F0.shape[0]
    if not np.any(F1):
        return math.inf
    ev = np.linalg.eigvals(F0)
    up = ev[ev.imag > 0]
    lo, hi = 1e-7, math.pi
    grid = np.unique(
        np.concatenate(
            [
                np.geomspace(lo, hi, points),
                _resonances(np.angle(up), 1.0 - np.abs(up), lo, hi),
            ]
        )
    )
    eye = np.eye(n)

    def M(th: float) -> np.ndarray:
        return np.linalg.solve(np.exp(1j * th) * eye - F0, F1)

    Ds = [(math.atan2(z.imag, z.real) % (2 * math.pi)) / th for th, z in _crossings(M, grid)]
    return min(Ds, default=math.inf)


def tick_radius(F0: np.ndarray, F1: np.ndarray, D: int) -> float:
    """Spectral radius of ``x_{k+1} = F0 x_k + F1 x_{k-D}`` (the augmented matrix over
    ``(x_k, ..., x_{k-D})``; dense up to :data:`DENSE_MAX` states, ARPACK beyond)."""
    n = F0.shape[0]
    if D == 0:
        return float(np.abs(np.linalg.eigvals(F0 + F1)).max())
    m = n * (D + 1)
    if m <= DENSE_MAX:
        M = np.zeros((m, m))
        M[:n, :n] = F0
        M[:n, D * n :] = F1
        M[n:, :-n] = np.eye(m - n)
        return float(np.abs(np.linalg.eigvals(M)).max())
    shift = scipy.sparse.eye(m - n, m, format="csr")
    top = scipy.sparse.hstack(
        [scipy.sparse.csr_matrix(F0), scipy.sparse.csr_matrix((n, (D - 1) * n)), F1]
    )
    Ms = scipy.sparse.vstack([top, shift], format="csr")
    try:
        vals = scipy.sparse.linalg.eigs(
            Ms, k=6, ncv=min(m - 1, 60), which="LM", return_eigenvectors=False, maxiter=20 * m
        )
    except scipy.sparse.linalg.ArpackNoConvergence as exc:
        vals = exc.eigenvalues
        if vals.size == 0:
            return math.nan
    return float(np.abs(vals).max())


def tick_stable(loop: ObserverLoop, dt: float, D: int, hold: str) -> tuple[bool, float]:
    """Whether the tick system with a delay of ``D`` ticks is stable, and its spectral
    radius (nan: not converged). On an acyclic graph the augmented matrix is block
    triangular: its radius is that of the drones' own blocks (the shift adds zero
    eigenvalues), computed drone by drone."""
    Phi, _ = loop.blocks(dt, D, hold)
    own = float(np.abs(np.linalg.eigvals(Phi)).max())
    if loop.acyclic or own >= 1.0:
        return own < 1.0 - 1e-12, own
    F0, F1 = loop.ticks(dt, D, hold)
    r = tick_radius(F0, F1, D)
    return bool(r < 1.0 - 1e-12), r


#: Most multiply-adds :func:`transient_peak` spends on one response.
PEAK_WORK = 2e9


def transient_peak(loop: ObserverLoop, dt: float, D: int, hold: str) -> float | None:
    """The largest ``max_i |xi_i|`` of the tick system's response to a unit estimate
    error in every drone (and the same error held in every delayed message), over
    ``max(2000, 50 (D + 1))`` ticks (at most 20,000; stopped early once above ``1e12``):
    what a stable but badly damped loop does before it settles. None where the dense
    response would cost more than :data:`PEAK_WORK` (a large graph)."""
    n = loop.n_drones * loop.phi
    horizon = min(20_000, max(2_000, 50 * (D + 1)))
    if n > DENSE_MAX or float(n) * n * 2 * horizon > PEAK_WORK:
        return None
    F0, F1 = loop.ticks(dt, D, hold)
    x = np.zeros(n)
    x[:: loop.phi] = 1.0
    ring = np.tile(x, (D + 1, 1))  # x_{k-D} .. x_k, cyclically
    peak = 1.0
    for k in range(horizon):
        x = F0 @ x + F1 @ ring[k % (D + 1)]
        ring[k % (D + 1)] = x
        peak = max(peak, float(np.abs(x).max()))
        if not peak < 1e12:
            break
    return peak


@dataclass(frozen=True)
class TickMargin:
    """The tick system's delay margin for one hold strategy: ``first`` the smallest whole
    delay (ticks) found unstable, None when none was up to ``checked`` ticks; ``crossing``
    the real-valued first crossing of :func:`tick_crossing` (``hold = "hold"`` only, where
    the loop depends on ``D`` through the delay alone)."""

    first: int | None
    checked: int
    crossing: float | None


def tick_margin(
    loop: ObserverLoop, dt: float, hold: str, upto: int, max_states: int = DENSE_MAX
) -> TickMargin:
    """Scan the whole delays ``0 .. upto`` for the first unstable one (the stable delays
    need not form an interval, so no bisection). ``hold = "hold"``: the crossing of
    :func:`tick_crossing` bounds the scan from below (no root can reach the circle before
    it) and ``inf`` proves every delay stable. The scan stops at augmented systems beyond
    ``max_states`` states (``checked`` says how far it went)."""
    crossing = None
    start = 0
    if hold == "hold":
        if not tick_stable(loop, dt, 0, hold)[0]:
            return TickMargin(0, 0, 0.0)
        crossing = math.inf if loop.acyclic else tick_crossing(*loop.ticks(dt, 1, hold))
        if loop.acyclic or math.isinf(crossing):
            return TickMargin(None, upto, math.inf)
        if crossing > upto:  # no root reaches the circle below it
            return TickMargin(None, upto, crossing)
        start = max(1, math.floor(crossing))
    n = loop.n_drones * loop.phi
    checked = start - 1
    for D in range(start, upto + 1):
        if not loop.acyclic and n * (D + 1) > max_states:
            break
        if not tick_stable(loop, dt, D, hold)[0]:
            return TickMargin(D, D, crossing)
        checked = D
    return TickMargin(None, max(checked, 0), crossing)
