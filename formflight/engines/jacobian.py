"""The continuous loop's sparse Jacobian with the gains frozen, for the implicit integrators.

:func:`closed_loop_jacobian` assembles :func:`kernels.swarm_jacobian`'s entries (its drone
ranges over threads, as the right-hand side's) into a CSC matrix whose pattern is fixed on
the first call; the reference backend has none (its integrators take finite differences).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse

from ..errors import RiccatiError
from ..gains import CompiledGains, GainSolver
from ..kernels import OK, GainArgs, bind, jacobian_starts, swarm_jacobian
from ..scenario.model import Scenario
from .loop import continuous_loop, layout, riccati_failed
from .threads import over_ranges, ranges, thread_count

#: the integrators that take the frozen-gain Jacobian (:func:`closed_loop_jacobian`)
IMPLICIT_METHODS = ("Radau", "BDF")

Jacobian = Callable[[float, np.ndarray], scipy.sparse.csc_matrix]


def closed_loop_jacobian(
    scenario: Scenario, gains: GainSolver, internal_model: bool = True
) -> Jacobian | None:
    """``J(t, y)``: the sparse Jacobian (size x size, CSC) of :func:`closed_loop_rhs` with
    the gains frozen (:mod:`kernels.jacobian` says exactly what is frozen), for the
    implicit integrators; ``gains`` must be those of the right-hand side (they share the
    drones' gain caches).

    The compiled backend has it (:func:`kernels.swarm_jacobian`, its drone ranges over
    threads as the right-hand side's); the reference backend returns None: its
    integrators estimate the Jacobian by finite differences of the reference right-hand
    side, so that the reference path stays plain numpy and scipy.
    """
    return gains.pick(
        reference=lambda g: None,
        compiled=lambda g: _compiled_jacobian(scenario, g, internal_model),
    )


@dataclass(frozen=True)
class _Pattern:
    """Where each entry of :func:`kernels.swarm_jacobian` lands in the CSC arrays."""

    slot: np.ndarray  # (entries,) position in ``data`` (repeated positions add)
    indices: np.ndarray  # (nnz,) CSC row indices
    indptr: np.ndarray  # (size+1,)

    @classmethod
    def of(cls, rows: np.ndarray, cols: np.ndarray, size: int) -> _Pattern:
        key = cols * size + rows  # column-major: sorted keys are CSC order
        uniq, slot = np.unique(key, return_inverse=True)
        indptr = np.zeros(size + 1, dtype=np.int64)
        np.cumsum(np.bincount(uniq // size, minlength=size), out=indptr[1:])
        return cls(slot.reshape(-1), uniq % size, indptr)


def _compiled_jacobian(scenario: Scenario, gains: CompiledGains, internal_model: bool) -> Jacobian:
    lay = layout(scenario)
    sw = continuous_loop(scenario, internal_model)
    drones = np.arange(lay.n)
    status = np.zeros(lay.n, dtype=np.int64)
    start = jacobian_starts(sw)
    entries = int(start[-1])
    rows = np.full(entries, -1, dtype=np.int64)
    cols = np.full(entries, -1, dtype=np.int64)
    vals = np.zeros(entries)
    a0 = sum(lay.sizes[:3])
    a1 = a0 + lay.n * lay.phi
    threads = thread_count()
    parts = ranges(lay.n, threads)
    kernel: list[Callable[..., int]] = []
    pattern: list[_Pattern] = []  # built from the first call's entries (they never move)

    def jac(t: float, y: np.ndarray) -> scipy.sparse.csc_matrix:
        y = np.ascontiguousarray(y)

        def run(args: GainArgs) -> bool:
            if not kernel:
                kernel.append(
                    bind(swarm_jacobian, y, sw, args, status, start, rows, cols, vals, 0, lay.n)
                )
            call = kernel[0]
            codes = over_ranges(
                lambda lo, hi: call(y, sw, args, status, start, rows, cols, vals, lo, hi),
                parts,
                threads,
            )
            return all(code == OK for code in codes)

        try:
            gains.solve(run, y[a0:a1].reshape(lay.n, lay.phi), drones, status)
        except RiccatiError as exc:
            raise riccati_failed(exc, t) from None
        if not pattern:
            pattern.append(_Pattern.of(rows, cols, lay.size))
        pat = pattern[0]
        data = np.bincount(pat.slot, weights=vals, minlength=pat.indices.size)
        shape = (lay.size, lay.size)
        return scipy.sparse.csc_matrix((data, pat.indices.copy(), pat.indptr.copy()), shape)

    return jac
