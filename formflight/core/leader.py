"""The virtual leader (exosystem) ``r0' = S0 r0, p0 = W0 r0`` and its minimal polynomial.

Paper eq. (6). Only ``alpha_0`` (the minimal-polynomial coefficients) and
the output ``p0(t)`` ever leave the leader.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from ..errors import ScenarioError
from .assumptions import decaying_error, decaying_modes, finite_array

#: Relative residual below which a power of S0 counts as dependent on the lower ones.
MINPOLY_TOL = 1e-9
#: How far from zero a computed minimal polynomial may be on an eigenvalue (relative).
MINPOLY_SPECTRUM_TOL = 1e-5


def companion(coeffs: np.ndarray) -> np.ndarray:
    """Companion matrix of ``s^m + c_1 s^(m-1) + ... + c_m``.

    ``coeffs`` has shape ``(..., m)``; the result ``(..., m, m)`` has ones on the
    superdiagonal and last row ``(-c_m, ..., -c_1)``.
    """
    c = np.asarray(coeffs, dtype=float)
    m = c.shape[-1]
    out = np.zeros((*c.shape[:-1], m, m))
    idx = np.arange(m - 1)
    out[..., idx, idx + 1] = 1.0
    out[..., m - 1, :] = -c[..., ::-1]
    return out


def minimal_polynomial(S: np.ndarray, tol: float = MINPOLY_TOL) -> np.ndarray:
    """Coefficients ``(a_1..a_phi)`` of the monic minimal polynomial of ``S``.

    ``s^phi + a_1 s^(phi-1) + ... + a_phi``. Krylov construction on the powers of
    ``S / sigma`` (``sigma`` its 2-norm): the degree is the first ``k`` for which ``S^k``
    lies in the span of ``I, S, ..., S^(k-1)`` to relative accuracy ``tol``. This needs no
    eigenvalues, so repeated eigenvalues and Jordan blocks need no special care.
    """
    S = np.asarray(S, dtype=float)
    q = S.shape[0]
    sigma = float(np.linalg.norm(S, 2))
    if sigma == 0.0:
        return np.zeros(1)  # S = 0: minimal polynomial s
    Ss = S / sigma
    powers = [np.eye(q).ravel() / np.sqrt(q)]  # unit-norm columns keep lstsq well scaled
    norms = [np.sqrt(q)]
    P = np.eye(q)
    for k in range(1, q + 1):
        P = P @ Ss
        target = P.ravel()
        t_norm = float(np.linalg.norm(target))
        if t_norm <= 1e-14:  # nilpotent part exhausted: S^k = 0
            return np.zeros(k)
        basis = np.stack(powers, axis=1)
        c, *_ = np.linalg.lstsq(basis, target / t_norm, rcond=None)
        if np.linalg.norm(basis @ c - target / t_norm) <= tol:
            # S'^k = sum_j d_j S'^j  ->  minpoly s^k - d_{k-1} s^{k-1} - ... - d_0 (scaled S')
            d = c * t_norm / np.array(norms)
            scale: np.ndarray = np.power(sigma, np.arange(1, k + 1, dtype=float))
            a = -d[::-1] * scale
            a[np.abs(a) < 1e-12 * scale] = 0.0
            return a
        powers.append(target / t_norm)
        norms.append(t_norm)
    raise AssertionError("Cayley-Hamilton guarantees a dependency by degree q")  # pragma: no cover


def checked_minimal_polynomial(S: np.ndarray) -> np.ndarray:
    """:func:`minimal_polynomial` of ``S``, refused unless it vanishes on its eigenvalues.

    The Krylov construction's dependency test is relative, so for many widely spread
    modes (some 25 and more) or long Jordan chains beside other modes it can stop at too
    low a degree with a small residual; the polynomial then misses eigenvalues of ``S`` and
    ``alpha_0`` would be silently wrong. Every well-conditioned eigenvalue ``lambda``
    (condition number below 1e6; those of a Jordan block are not, and their computed
    values scatter) must give ``|p(lambda)| / sum_k |a_k| |lambda|^(phi-k)`` below
    :data:`MINPOLY_SPECTRUM_TOL`.
    """
    import scipy.linalg  # here: importing formflight.core stays light

    a = minimal_polynomial(S)
    lam, left, right = scipy.linalg.eig(S, left=True, right=True)
    cond = 1.0 / np.maximum(np.abs(np.sum(left.conj() * right, axis=0)), 1e-300)
    p = np.ones_like(lam)
    scale = np.ones(lam.shape)
    for c in a:  # Horner
        p = p * lam + c
        scale = scale * np.abs(lam) + abs(float(c))
    miss = (cond < 1e6) & (np.abs(p) > MINPOLY_SPECTRUM_TOL * np.maximum(scale, 1e-300))
    if np.any(miss):
        raise ScenarioError(
            "leader.S0",
            f"its minimal polynomial cannot be computed accurately (a degree-{a.shape[0]} "
            f"candidate misses {int(miss.sum())} of its {S.shape[0]} eigenvalues); describe "
            "the path by 'polynomial' and 'sinusoids' instead, whose alpha_0 is known exactly",
        )
    return a


def _annihilation_residual(S: np.ndarray, a: np.ndarray) -> float:
    """``|p(S)| / (sum_k |a_k| |S|^(phi-k))`` for ``p(s) = s^phi + a_1 s^(phi-1) + ...``."""
    sigma = max(float(np.linalg.norm(S, 2)), 1e-300)
    P = np.eye(S.shape[0])
    scale = 1.0
    for c in a:  # Horner: P <- P S + c I
        P = P @ S + c * np.eye(S.shape[0])
        scale = scale * sigma + abs(float(c))
    return float(np.linalg.norm(P, 2)) / max(scale, 1e-300)


@dataclass(frozen=True, eq=False)
class Leader:
    """Exosystem ``r0' = S0 r0``, ``p0 = W0 r0``, ``r0(0) = r0``.

    Shapes: ``S0`` (q, q), ``W0`` (3, q), ``r0`` (q,); positions in m, time in s.
    ``minpoly``: the minimal-polynomial coefficients ``alpha_0`` when they are known in
    closed form (the Remark-1 builder, :mod:`formflight.core.leader_spec`); they are checked to
    annihilate ``S0`` and then used instead of the numerical :func:`minimal_polynomial`,
    which loses accuracy for many widely spread modes.
    """

    S0: np.ndarray
    W0: np.ndarray
    r0: np.ndarray
    name: str = field(default="leader")
    minpoly: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        S0 = finite_array("leader.S0", self.S0, (None, None))
        q = S0.shape[0]
        if S0.shape != (q, q) or q == 0:
            raise ScenarioError("leader.S0", f"must be a non-empty square matrix, got {S0.shape}")
        W0 = finite_array("leader.W0", self.W0, (3, q))
        r0 = finite_array("leader.r0", self.r0, (q,))
        decaying = decaying_modes(S0)
        if decaying.size:
            raise decaying_error(decaying)
        object.__setattr__(self, "S0", S0)
        object.__setattr__(self, "W0", W0)
        object.__setattr__(self, "r0", r0)
        if self.minpoly is not None:
            a = finite_array("leader.minpoly", self.minpoly, (None,))
            if a.shape[0] == 0 or a.shape[0] > q or _annihilation_residual(S0, a) > 1e-8:
                raise ScenarioError(
                    "leader.minpoly", "is not a polynomial of degree <= q that annihilates S0"
                )
            object.__setattr__(self, "minpoly", a)

    @cached_property
    def alpha0(self) -> np.ndarray:
        """Minimal-polynomial coefficients ``(a_01..a_0phi)``, shape (phi,)."""
        if self.minpoly is not None:
            return self.minpoly
        a = checked_minimal_polynomial(self.S0)
        a.setflags(write=False)
        return a

    @property
    def phi(self) -> int:
        """Degree of the minimal polynomial of ``S0``."""
        return int(self.alpha0.shape[0])

    @property
    def q(self) -> int:
        """Dimension of the exosystem state."""
        return int(self.S0.shape[0])

    def state(self, t: np.ndarray | float) -> np.ndarray:
        """Closed-form leader state ``expm(S0 t) r0``; shape ``(*t.shape, q)``."""
        t_arr = np.asarray(t, dtype=float)
        flat = t_arr.ravel()
        import scipy.linalg

        out = np.stack([scipy.linalg.expm(self.S0 * tk) @ self.r0 for tk in flat])
        return out.reshape(*t_arr.shape, self.q)

    def output(self, t: np.ndarray | float) -> np.ndarray:
        """Closed-form leader path ``p0(t) = W0 expm(S0 t) r0``; shape ``(*t.shape, 3)``."""
        return self.state(t) @ self.W0.T

    def to_dict(self) -> dict[str, object]:
        """Plain data: the matrices, the name and the closed-form ``minpoly`` (or None)."""
        return {
            "S0": self.S0.tolist(),
            "W0": self.W0.tolist(),
            "r0": self.r0.tolist(),
            "name": self.name,
            "minpoly": None if self.minpoly is None else self.minpoly.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Leader:
        """The leader :meth:`to_dict` describes (one stored before names were: "leader")."""
        minpoly = d.get("minpoly")
        return cls(
            np.array(d["S0"], dtype=float),
            np.array(d["W0"], dtype=float),
            np.array(d["r0"], dtype=float),
            name=d.get("name", "leader"),
            minpoly=None if minpoly is None else np.array(minpoly, dtype=float),
        )


def paper_leader(omega: float = 0.3) -> Leader:
    """The paper's leader ``p0(t) = (0, t, sin(omega t))`` (the paper's Section 5)."""
    S0 = np.zeros((4, 4))
    # the blocks [[0, 1], [0, 0]] and [[0, 1], [-omega^2, 0]] on the diagonal
    S0[0, 1], S0[2, 3], S0[3, 2] = 1.0, 1.0, -(omega**2)
    W0 = np.array([[0.0, 0, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0]])
    r0 = np.array([0.0, 1.0, 0.0, omega])
    return Leader(S0=S0, W0=W0, r0=r0, name=f"paper (omega = {omega} rad/s)")
