"""Leaders for every reference signal of the paper's Remark 1, built automatically.

Remark 1 admits any leader path whose components are polynomials in ``t`` and sums of
sinusoids (and sums of both). :class:`LeaderSpec` describes such a path in closed form,

    p0(t) = sum_k c_k t^k  +  sum_j A_j * sin(omega_j t + phase_j)        (per axis)

and :meth:`LeaderSpec.build` turns it into a minimal exosystem ``(S0, W0, r0(0))``:

* the polynomial part becomes ONE nilpotent Jordan chain shared by the three axes, of the
  largest degree ``d`` that has a non-zero coefficient: state
  ``(t^d/d!, ..., t, 1)``, ``S = ones on the superdiagonal``, ``r(0) = e_{d+1}``;
* every DISTINCT angular frequency ``w`` (equal within :data:`FREQ_RTOL`) becomes one 2x2
  block ``[[0, 1], [-w^2, 0]]`` on the state ``(sin wt, w cos wt)``, ``r(0) = (0, w)``,
  shared by all axes and all terms of that frequency (their phasors add up);
* blocks whose output is zero (amplitudes that cancel) are dropped.

Blocks have disjoint spectra, each is observable through its output row and excited by its
initial state, so the realisation is minimal: ``q = phi``, and the minimal polynomial of
``S0`` is ``s^(d+1) prod_w (s^2 + w^2)`` (``s^4 + w^2 s^2`` for the paper). With a single
chain of degree 1 and one frequency this reproduces the paper's ``(S0, W0, r0)`` exactly.

:func:`minimal_realisation` reduces an explicit ``(S0, W0, r0)`` to its reachable and
observable part (the same signal with the fewest states), for leaders given as matrices.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ..errors import ScenarioError
from .leader import Leader, minimal_polynomial

#: Angular frequencies closer than this (relative) are one mode.
FREQ_RTOL = 1e-9
#: Output rows smaller than this (relative to the largest coefficient) count as zero.
ZERO_RTOL = 1e-12
AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Sinusoid:
    """``amplitude[a] * sin(omega t + phase[a])`` on each axis ``a``; omega in rad/s."""

    omega: float
    amplitude: tuple[float, float, float]
    phase: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def on_axis(cls, axis: str, amplitude: float, omega: float, phase: float = 0.0) -> Sinusoid:
        """A sinusoid on one axis (``"x"``, ``"y"`` or ``"z"``)."""
        a = AXES.index(axis)
        amp = [0.0, 0.0, 0.0]
        amp[a] = float(amplitude)
        ph = [0.0, 0.0, 0.0]
        ph[a] = float(phase)
        return cls(float(omega), (amp[0], amp[1], amp[2]), (ph[0], ph[1], ph[2]))

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """Closed form, shape ``(*t.shape, 3)``."""
        t = np.asarray(t, dtype=float)[..., None]
        return np.asarray(self.amplitude) * np.sin(self.omega * t + np.asarray(self.phase))


@dataclass(frozen=True)
class LeaderSpec:
    """A Remark-1 leader path: per-axis polynomial coefficients plus sinusoids.

    ``polynomial[a]`` lists ``(c_0, c_1, ..., c_d)`` of ``sum_k c_k t^k`` for axis ``a``
    (x, y, z); shorter lists (or empty ones) are padded with zeros.
    """

    polynomial: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]] = ((), (), ())
    sinusoids: tuple[Sinusoid, ...] = ()
    name: str = "leader"
    freq_rtol: float = field(default=FREQ_RTOL)

    def evaluate(self, t: np.ndarray | float) -> np.ndarray:
        """The closed-form path ``p0(t)``, shape ``(*t.shape, 3)``."""
        t_arr = np.asarray(t, dtype=float)
        out = np.zeros((*t_arr.shape, 3))
        for a, coeffs in enumerate(self.polynomial):
            # Horner's rule, highest power first
            acc = np.zeros(t_arr.shape)
            for c in reversed(coeffs):
                acc = acc * t_arr + c
            out[..., a] = acc
        for s in self.sinusoids:
            out = out + s.evaluate(t_arr)
        return out

    # -- the modes -----------------------------------------------------------------------
    def _modes(self) -> tuple[np.ndarray, list[tuple[float, np.ndarray, np.ndarray]]]:
        """Polynomial coefficients (3, d+1) incl. constants from omega = 0 terms, and
        ``(omega, sin-coefficients (3,), cos-coefficients (3,))`` per distinct omega > 0."""
        deg = max((len(c) for c in self.polynomial), default=0)
        poly = np.zeros((3, max(deg, 1)))
        for a, coeffs in enumerate(self.polynomial):
            poly[a, : len(coeffs)] = coeffs
        terms: list[tuple[float, np.ndarray, np.ndarray]] = []
        for s in self.sinusoids:
            amp, ph = np.asarray(s.amplitude, float), np.asarray(s.phase, float)
            w = float(s.omega)
            if w < 0:  # A sin(-|w| t + ph) = A sin(|w| t + pi - ph)
                w, ph = -w, np.pi - ph
            if w == 0:
                poly[:, 0] += amp * np.sin(ph)
                continue
            # A sin(wt + ph) = A cos(ph) sin(wt) + A sin(ph) cos(wt)
            terms.append((w, amp * np.cos(ph), amp * np.sin(ph)))
        terms.sort(key=lambda x: x[0])
        merged: list[tuple[float, np.ndarray, np.ndarray]] = []
        for w, cs, cc in terms:
            if merged and w - merged[-1][0] <= self.freq_rtol * w:
                w0, cs0, cc0 = merged[-1]
                merged[-1] = (w0, cs0 + cs, cc0 + cc)
            else:
                merged.append((w, cs, cc))
        return poly, merged

    def _scale(self) -> float:
        vals = [abs(c) for cs in self.polynomial for c in cs]
        vals += [abs(a) for s in self.sinusoids for a in s.amplitude]
        return max(vals, default=0.0)

    def realisation(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(S0, W0, r0, alpha_0)``: the minimal exosystem (module docstring) and the
        coefficients of its minimal polynomial ``s^(d+1) prod_w (s^2 + w^2)`` in closed form.
        """
        poly, freqs = self._modes()
        tiny = ZERO_RTOL * max(self._scale(), 1e-300)
        live = [(w, cs, cc) for w, cs, cc in freqs if np.abs(np.concatenate([cs, cc])).max() > tiny]
        blocks_S: list[np.ndarray] = []
        blocks_W: list[np.ndarray] = []
        blocks_r: list[np.ndarray] = []
        minpoly = np.array([1.0])
        nz = np.flatnonzero(np.abs(poly).max(axis=0) > tiny)
        if nz.size or not live:
            d = int(nz.max()) if nz.size else 0  # the zero path: realised as the constant 0
            m = d + 1
            W = np.zeros((3, m))
            for k in range(m):  # column m-1-k carries t^k / k!
                W[:, m - 1 - k] = poly[:, k] * math.factorial(k)
            r = np.zeros(m)
            r[-1] = 1.0
            blocks_S.append(np.eye(m, k=1))
            blocks_W.append(W)
            blocks_r.append(r)
            minpoly = np.concatenate([[1.0], np.zeros(m)])  # s^m
        for w, cs, cc in live:
            blocks_S.append(np.array([[0.0, 1.0], [-(w**2), 0.0]]))
            blocks_W.append(np.stack([cs, cc / w], axis=1))  # state (sin wt, w cos wt)
            blocks_r.append(np.array([0.0, w]))
            minpoly = np.convolve(minpoly, [1.0, 0.0, w**2])
        S0 = scipy.linalg.block_diag(*blocks_S)
        W0 = np.concatenate(blocks_W, axis=1)
        r0 = np.concatenate(blocks_r)
        return S0, W0, r0, minpoly[1:]

    def build(self) -> Leader:
        """The minimal exosystem as a :class:`Leader` (module docstring)."""
        S0, W0, r0, alpha0 = self.realisation()
        minpoly = closed_form_if_needed(S0, alpha0)
        return Leader(S0=S0, W0=W0, r0=r0, name=self.name, minpoly=minpoly)

    @property
    def degree(self) -> int:
        """``phi``: the degree of the minimal polynomial of the built ``S0``.

        ``(d + 1)`` for a polynomial part of degree ``d`` plus 2 per distinct frequency
        that survives; the zero path counts as a constant (``phi = 1``).
        """
        return int(self.realisation()[3].shape[0])

    def minimal_polynomial(self) -> np.ndarray:
        """``alpha_0`` in closed form: coefficients of ``s^(d+1) prod_w (s^2 + w^2)``."""
        return self.realisation()[3]


def closed_form_if_needed(S0: np.ndarray, alpha0: np.ndarray) -> np.ndarray | None:
    """``alpha0`` where the numerical :func:`minimal_polynomial` of ``S0`` gets it wrong.

    ``None`` (let :class:`Leader` compute it as for any other leader, which makes a built
    leader behave bit for bit like the same matrices given by hand) when the numerical
    coefficients have the right degree and agree to ``1e-9`` relative; the closed form
    otherwise (many widely spread modes, where the Krylov construction loses the degree).
    """
    num = minimal_polynomial(S0)
    if num.shape == alpha0.shape:
        scale = np.maximum(np.abs(alpha0), 1e-12 * max(float(np.abs(alpha0).max()), 1.0))
        if np.all(np.abs(num - alpha0) <= 1e-9 * scale):
            return None
    return alpha0


def polynomial_leader(
    x: Sequence[float] = (), y: Sequence[float] = (), z: Sequence[float] = (), name: str = "leader"
) -> Leader:
    """A leader whose path is a polynomial per axis (coefficients lowest power first)."""
    spec = LeaderSpec((tuple(map(float, x)), tuple(map(float, y)), tuple(map(float, z))), (), name)
    return spec.build()


def _krylov_basis(A: np.ndarray, B: np.ndarray, tol: float) -> np.ndarray:
    """Orthonormal basis of ``span{B, A B, A^2 B, ...}`` by block Arnoldi with deflation.

    A candidate direction is kept when what is left of it after two Gram-Schmidt passes
    exceeds ``tol`` times the norm it had (``|A v|`` for ``v`` in the basis).
    """
    n = A.shape[0]
    basis: list[np.ndarray] = []

    def add(w: np.ndarray, ref: float) -> bool:
        for _ in range(2):
            for b in basis:
                w = w - (b @ w) * b
        nw = float(np.linalg.norm(w))
        if nw > tol * max(ref, 1e-300) and len(basis) < n:
            basis.append(w / nw)
            return True
        return False

    frontier = []
    for col in np.asarray(B, float).T:
        if add(col.copy(), float(np.linalg.norm(col))):
            frontier.append(basis[-1])
    while frontier and len(basis) < n:
        new = []
        for v in frontier:
            w = A @ v
            if add(w, max(float(np.linalg.norm(w)), float(np.linalg.norm(A, 2)))):
                new.append(basis[-1])
        frontier = new
    return np.stack(basis, axis=1) if basis else np.zeros((n, 0))


def minimal_realisation(
    S0: np.ndarray, W0: np.ndarray, r0: np.ndarray, tol: float = 1e-9
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reachable-from-``r0`` and observable part of ``(S0, W0, r0)``.

    Same output ``W0 expm(S0 t) r0`` with the fewest states: first restrict to the Krylov
    space of ``r0`` (the states the signal ever visits), then to the part ``W0`` can see
    (Kalman decomposition by Arnoldi). Returns ``(S, W, r)`` in orthonormal coordinates;
    ``S`` is cyclic, so its dimension is the degree of the signal's minimal polynomial.
    """
    S0 = np.asarray(S0, float)
    W0 = np.asarray(W0, float)
    r0 = np.asarray(r0, float)
    V = _krylov_basis(S0, r0[:, None], tol)
    if V.shape[1] == 0:
        raise ScenarioError("leader.r0", "is zero: the leader never moves from the origin")
    S, W, r = V.T @ S0 @ V, W0 @ V, V.T @ r0
    U = _krylov_basis(S.T, W.T, tol)
    if U.shape[1] == 0:
        raise ScenarioError("leader.W0", "sees none of the leader's motion: the path is zero")
    return U.T @ S @ U, W @ U, U.T @ r


def signal_degree(leader: Leader, tol: float = 1e-9) -> int:
    """Degree of the minimal polynomial of the leader's SIGNAL (its minimal realisation)."""
    try:
        S, _, _ = minimal_realisation(leader.S0, leader.W0, leader.r0, tol)
    except ScenarioError:
        return 0
    return int(S.shape[0])
