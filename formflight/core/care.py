"""Continuous-time algebraic Riccati equations, batched over leading axes.

Every solver returns the stabilising solution ``X`` of
``A^T X + X A - X B R^-1 B^T X + Q = 0`` for stacks ``A (..., n, n)``, ``B (..., n, m)``,
``Q (..., n, n)``, ``R (..., m, m)``, and checks its residual.

* :func:`solve_care_scipy` -- the plain reference: ``scipy.linalg.solve_continuous_are``
  per matrix of the stack.
* :func:`solve_care_hamiltonian` -- one batched eigen-decomposition of the Hamiltonians,
  polished by a Newton (Kleinman) step.
* :func:`newton_care` -- Newton-Kleinman iterations from a stabilising guess, batched
  (Lyapunov equations solved in Kronecker form; meant for small ``n``).

The swarm's fast path iterates from the previous solutions instead (``gains.ChordCare``,
compiled in ``kernels.care``), restarting from :func:`solve_care_hamiltonian`.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache

import numpy as np
import scipy.linalg

from ..errors import RiccatiError

#: Largest accepted relative residual of a Riccati solution.
RESIDUAL_TOL = 1e-8

#: A CARE solver: ``X`` from stacks ``A, B, Q, R`` (:func:`solve_care_scipy`,
#: :func:`solve_care_hamiltonian`).
CareSolver = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def _mT(a: np.ndarray) -> np.ndarray:
    return np.swapaxes(a, -1, -2)


def _gram(B: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``B R^-1 B^T`` for stacks."""
    return B @ np.linalg.solve(R, _mT(B))


def care_residual(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, X: np.ndarray
) -> np.ndarray:
    """Relative residual of ``X`` per matrix of the stack, shape ``A.shape[:-2]``.

    ``|A^T X + X A - X G X + Q|_F / (|Q|_F + 2 |A|_F |X|_F + |G|_F |X|_F^2)``.
    """
    G = _gram(B, R)
    res = _mT(A) @ X + X @ A - X @ G @ X + Q
    nA, nX, nQ, nG = (np.linalg.norm(m, axis=(-2, -1)) for m in (A, X, Q, G))
    return np.linalg.norm(res, axis=(-2, -1)) / (nQ + 2 * nA * nX + nG * nX**2)


def check_solution(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, X: np.ndarray, what: str
) -> None:
    """Raise :class:`RiccatiError` if any solution is non-finite or its residual too big."""
    rel = care_residual(A, B, Q, R, X)
    bad = ~np.isfinite(rel) | (rel > RESIDUAL_TOL)
    if np.any(bad):
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise RiccatiError(
            f"{what} Riccati equation not solved (relative residual {rel[index]:.3g})", index
        )


def solve_care_scipy(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Reference solver: ``scipy.linalg.solve_continuous_are`` on each matrix of the stack."""
    batch = np.broadcast_shapes(A.shape[:-2], B.shape[:-2], Q.shape[:-2], R.shape[:-2])
    n, m = A.shape[-1], B.shape[-1]
    A_, B_ = np.broadcast_to(A, (*batch, n, n)), np.broadcast_to(B, (*batch, n, m))
    Q_, R_ = np.broadcast_to(Q, (*batch, n, n)), np.broadcast_to(R, (*batch, m, m))
    X = np.empty((*batch, n, n))
    for idx in np.ndindex(*batch):
        try:
            X[idx] = scipy.linalg.solve_continuous_are(A_[idx], B_[idx], Q_[idx], R_[idx])
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise RiccatiError(f"scipy could not solve the Riccati equation: {exc}", idx) from None
    return X


def solve_care_hamiltonian(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, polish: int = 1
) -> np.ndarray:
    """Batched solver: stable invariant subspace of the Hamiltonian ``[[A, -G], [-Q, -A^T]]``.

    The ``n`` eigenvectors with negative real part span ``[U1; U2]``, ``X = U2 U1^-1``;
    ``polish`` Newton steps then remove most of the eigensolver's rounding.
    """
    batch = np.broadcast_shapes(A.shape[:-2], B.shape[:-2], Q.shape[:-2], R.shape[:-2])
    n = A.shape[-1]
    A = np.broadcast_to(A, (*batch, n, n))
    Q = np.broadcast_to(Q, (*batch, n, n))
    G = np.broadcast_to(_gram(B, R), (*batch, n, n))
    H = np.block([[A, -G], [-Q, -_mT(A)]])
    w, V = np.linalg.eig(H)
    order = np.argsort(w.real, axis=-1)[..., :n]
    Vs = np.take_along_axis(V, order[..., None, :], axis=-1)
    U1, U2 = Vs[..., :n, :], Vs[..., n:, :]
    # X = U2 U1^-1  <=>  U1^T X^T = U2^T
    X = _mT(np.linalg.solve(_mT(U1), _mT(U2))).real
    X = 0.5 * (X + _mT(X))
    if polish:
        X = newton_care(A, B, Q, R, X, iterations=polish)
    return X


@lru_cache(maxsize=32)
def _sym_maps(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The symmetric Lyapunov operator as a constant linear map of ``Ac``.

    Returns ``(T, upper, lower)``: for the n(n+1)/2 upper-triangle unknowns ``x`` of a
    symmetric ``X`` (at ``vec(X)[upper]``, mirrored at ``vec(X)[lower]``), the equations
    ``(Ac^T X + X Ac)[i, j], i <= j`` read ``M x`` with ``M = (vec(Ac) @ T)`` reshaped.
    """
    iu, ju = np.triu_indices(n)
    upper, lower = iu * n + ju, ju * n + iu
    ns = iu.size
    if n > SMALL_N:  # the template would be too large; lyapunov_operator assembles instead
        return np.zeros((0, 0)), upper, lower
    # Ac = E_pq (unit matrix): the operator maps X_c (symmetric unit pair c) to
    # E_pq^T X_c + X_c E_pq; evaluate for all p, q, c at once.
    E = np.eye(n * n).reshape(n * n, n, n)
    Xc = np.zeros((ns, n, n))
    Xc[np.arange(ns), iu, ju] = 1.0
    Xc[np.arange(ns), ju, iu] = 1.0
    out = np.swapaxes(E, -1, -2)[:, None] @ Xc[None] + Xc[None] @ E[:, None]  # (n^2, ns, n, n)
    T = np.swapaxes(out[:, :, iu, ju], 1, 2)  # (n^2, ns rows, ns cols)
    return T.reshape(n * n, ns * ns), upper, lower


#: Largest n solved in Kronecker form; larger ones go to scipy's Bartels-Stewart solver.
SMALL_N = 10


def _lyapunov_per_matrix(Ac: np.ndarray, C: np.ndarray) -> np.ndarray:
    X = np.empty(np.broadcast_shapes(Ac.shape, C.shape))
    Ab, Cb = np.broadcast_to(Ac, X.shape), np.broadcast_to(C, X.shape)
    for idx in np.ndindex(*X.shape[:-2]):
        X[idx] = scipy.linalg.solve_continuous_lyapunov(Ab[idx].T, -Cb[idx])
    return 0.5 * (X + _mT(X))


def lyapunov_kron(Ac: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Solve ``Ac^T X + X Ac + C = 0`` for symmetric ``C`` (stacks), via the Kronecker form.

    Only the n(n+1)/2 unknowns of the symmetric solution are solved for (a dense system
    about 5x cheaper than the full n^2 one); meant for small ``n``.
    """
    n = Ac.shape[-1]
    batch = Ac.shape[:-2]
    if n > SMALL_N:
        return _lyapunov_per_matrix(Ac, C)
    T, upper, lower = _sym_maps(n)
    ns = upper.size
    M = (Ac.reshape(-1, n * n) @ T).reshape(*batch, ns, ns)
    rhs = -C.reshape(*C.shape[:-2], n * n)[..., upper]
    x = np.linalg.solve(M, rhs[..., None])[..., 0]
    X = np.empty((*x.shape[:-1], n * n))
    X[..., upper] = x
    X[..., lower] = x
    return X.reshape(*x.shape[:-1], n, n)


def lyapunov_operator(Ac: np.ndarray) -> np.ndarray:
    """Matrix ``M`` (..., ns, ns) of ``X -> Ac^T X + X Ac`` on symmetric ``X``.

    Unknowns and equations are the upper triangle (``_sym_maps``), ``ns = n(n+1)/2``.
    Small ``n`` use a precomputed linear map of ``Ac``; larger ones assemble the n^2 x n^2
    Kronecker form and fold it onto the upper triangle.
    """
    n = Ac.shape[-1]
    if n <= SMALL_N:
        T, upper, _ = _sym_maps(n)
        return (Ac.reshape(-1, n * n) @ T).reshape(*Ac.shape[:-2], upper.size, upper.size)
    iu, ju = np.triu_indices(n)
    upper, lower = iu * n + ju, ju * n + iu
    eye = np.eye(n)
    # vec_row(Ac^T X + X Ac) = (Ac^T kron I + I kron Ac^T) vec_row(X)
    M = np.einsum("...ji,kl->...ikjl", Ac, eye) + np.einsum("ij,...lk->...ikjl", eye, Ac)
    M = M.reshape(*Ac.shape[:-2], n * n, n * n)[..., upper, :]
    return M[..., upper] + np.where(iu != ju, M[..., lower], 0.0)


def newton_care(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    X0: np.ndarray,
    iterations: int = 1,
) -> np.ndarray:
    """Newton-Kleinman steps ``(A - G X)^T X+ + X+ (A - G X) + Q + X G X = 0`` from ``X0``.

    Converges quadratically when ``A - G X0`` is Hurwitz (a nearby stabilising guess).
    """
    G = _gram(B, R)
    X = X0
    for _ in range(iterations):
        X = lyapunov_kron(A - G @ X, Q + X @ G @ X)
    return X
