"""The kernels' arguments with names: NamedTuples of arrays (numba compiles them as records).

Shapes: ``D`` cache rows (drones), ``N`` drones, ``n`` the order of an equation and
``ns = n(n+1)/2`` its packed unknowns, ``phi`` the leader's degree, ``m = 2 phi + 1`` the
controller state of one axis, ``E`` drone-to-drone edges. Arrays are C-contiguous float64
(int64 for indices, bool for flags) and writable: numba compiles read-only arrays as
another type.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

Arr = np.ndarray


class Packing(NamedTuple):
    """The packed upper triangle of a symmetric ``n x n`` matrix (:func:`packing`)."""

    pos: Arr  # (n, n) packed index of (i, j) and (j, i)
    iu: Arr  # (ns,) row of each packed unknown
    ju: Arr  # (ns,) column


class Chord(NamedTuple):
    """When a chord iteration stops and when it re-forms its operator (:func:`care_chord`)."""

    tol: float  # relative Riccati residual to reach
    max_iter: int
    slow_ratio: float  # a step that keeps more than this fraction of the residual re-forms J


class CareCache(NamedTuple):
    """Per cache row: the last solution, the kept chord operator and whether it is stale."""

    X: Arr  # (D, n, n)
    Jinv: Arr  # (D, ns, ns)
    fresh: Arr  # (D,) bool: Jinv must be re-formed before use
    pack: Packing


class CareWork(NamedTuple):
    """Working space of one chord iteration of order ``n`` (``kernels.care.care_work``),
    reused from equation to equation so that none allocates."""

    f: Arr  # (ns,) packed residual
    P: Arr  # (n, n) A^T X
    XG: Arr  # (n, n) X G, only G's nonzero columns are written
    X0: Arr  # (n, n) the converged X before its polish step
    C: Arr  # (n, n) the semidefiniteness test's factor
    a_ptr: Arr  # (n+1,) int64: A's nonzeros by column (_nonzeros)
    a_idx: Arr  # (n n,) int64
    g_ptr: Arr  # (n+1,) int64: G's
    g_idx: Arr  # (n n,) int64
    g_cols: Arr  # (n,) int64: G's nonzero columns


class Nominal(NamedTuple):
    """What each drone's controller knows of its plant (``E_i^o, Gamma_i^o``) and ``kappa_i``."""

    isotropic: bool  # every E_i^o = e_i I3 and Gamma_i^o = g_i I3
    e: Arr  # (D,) the e_i (zero unless isotropic)
    g: Arr  # (D,) the g_i (zero unless isotropic)
    E: Arr  # (D, 3, 3)
    Gamma: Arr  # (D, 3, 3)
    kappa: Arr  # (D,)


class GainMemo(NamedTuple):
    """Each drone's last gains and the ``alpha`` they were formed at (NaN: none), and the
    two formations before (their ``alpha`` and Riccati solutions: a predicted warm start)."""

    alpha_at: Arr  # (D, phi)
    L: Arr  # (D, phi)
    K: Arr  # (D, 3, 6 + 3(phi+1))
    alpha_prev: Arr  # (D, phi) the alpha of the formation before the last (NaN: none)
    X_obs: Arr  # (D, phi, phi) the observer solution at alpha_prev
    X_ctrl: Arr  # (D, n, n) the controller solution at alpha_prev
    alpha_prev2: Arr  # (D, phi) the alpha of the formation before that (NaN: none)
    X_obs2: Arr  # (D, phi, phi) the observer solution at alpha_prev2
    X_ctrl2: Arr  # (D, n, n) the controller solution at alpha_prev2


class GainWork(NamedTuple):
    """Working space of one drone's gains and ZOH model (``kernels.drone.gain_work``),
    reused from drone to drone so that forming them allocates nothing."""

    observer: CareWork  # order phi
    controller: CareWork  # order n of the controller equation
    A_o: Arr  # (phi, phi) the observer equation
    G_o: Arr
    Q_o: Arr
    A_c: Arr  # (n, n) the controller equation
    B_c: Arr  # (n, 3)
    G_c: Arr  # (n, n)
    Q_c: Arr  # (n, n)
    F: Arr  # (m, m) the drone's observer and internal model, m = 2 phi + 1
    Gz: Arr  # (m, 2) their inputs
    T: Arr  # (m, m + 2) the exponential's Taylor terms
    U: Arr  # (m, m + 2)
    nz: Arr  # (m m,) int64: F's nonzeros by row
    ptr: Arr  # (m + 1,) int64


class GainArgs(NamedTuple):
    """Everything :func:`drone_gains` reads and updates (``CompiledGains.kernel_args``)."""

    nominal: Nominal
    observer: CareCache  # n = phi
    controller: CareCache  # n = 2 + (phi+1) per axis when isotropic, else 6 + 3(phi+1)
    observer_chord: Chord
    controller_chord: Chord
    memo: GainMemo


class Neighbours(NamedTuple):
    """In-neighbours of every drone in CSR form (0-based), and the leader's weights."""

    ptr: Arr  # (N+1,) drone i's edges are ptr[i]:ptr[i+1]
    idx: Arr  # (E,) sender of each edge
    w: Arr  # (E,) a_ij
    lead_w: Arr  # (N,) a_i0


class ContinuousLoop(NamedTuple):
    """The fixed data of the continuous closed loop (:func:`swarm_rhs`), true plant included."""

    n_drones: int
    q: int  # leader states
    phi: int
    S0: Arr  # (q, q)
    W0: Arr  # (3, q)
    alpha0: Arr  # (phi,)
    graph: Neighbours
    E: Arr  # (N, 3, 3) true damping
    Gamma: Arr  # (N, 3, 3) true input gain
    formation: Arr  # (N, 3)
    mu_alpha: Arr  # (N,)
    mu_zeta: Arr  # (N,)
    freeze_z: bool  # the ablation without internal model
    u_max: Arr  # (N,) actuator limit of each drone's command in m/s^2, inf: none
    limit_axis: bool  # clip each axis to u_max (else the norm, the direction kept)
    conditional: bool  # anti-windup: z' = 0 while a drone's command is beyond its limit


class SampledLoop(NamedTuple):
    """The fixed data of one controller period of the sampled swarm (:func:`swarm_drones`)."""

    plant_Phi: Arr  # (N, 6, 6) exact ZOH transition of the true plant
    plant_Gam: Arr  # (N, 6, 3)
    leader_Phi: Arr  # (q, q)
    W0: Arr  # (3, q)
    alpha0: Arr  # (phi,)
    graph: Neighbours
    degree: Arr  # (N,) d_i = sum_j a_ij + a_i0
    mu_alpha: Arr  # (N,)
    mu_zeta: Arr  # (N,)
    formation: Arr  # (N, 3)
    dt: float  # s


class SwarmArrays(NamedTuple):
    """The sampled swarm's changing state, stacked over drones (updated in place)."""

    p: Arr  # (N, 3)
    v: Arr  # (N, 3)
    alpha: Arr  # (N, phi)
    zeta: Arr  # (N, phi, 3)
    z: Arr  # (N, 3, phi+1)
    r0: Arr  # (q,) leader state


class DroneState(NamedTuple):
    """One drone's measured state and controller state (controller state updated in place)."""

    p: Arr  # (3,)
    v: Arr  # (3,)
    alpha: Arr  # (phi,)
    zeta: Arr  # (phi, 3)
    z: Arr  # (3, phi+1)


class DroneLaw(NamedTuple):
    """One drone's parameters of the sampled-data law (:func:`drone_tick`, :func:`drone_model`)."""

    degree: float  # d_i
    mu_alpha: float
    mu_zeta: float
    formation: Arr  # (3,) p_fi


class DroneRows(NamedTuple):
    """:class:`DroneState` stacked over drones, a row each (``kernels.drone.tick_row``)."""

    p: Arr  # (N, 3)
    v: Arr  # (N, 3)
    alpha: Arr  # (N, phi)
    zeta: Arr  # (N, phi, 3)
    z: Arr  # (N, 3, phi+1)


class LawRows(NamedTuple):
    """:class:`DroneLaw` stacked over drones, a row each (``kernels.drone.tick_row``)."""

    degree: Arr  # (N,)
    mu_alpha: Arr  # (N,)
    mu_zeta: Arr  # (N,)
    formation: Arr  # (N, 3)


class HeldInputs(NamedTuple):
    """What each drone uses of its in-neighbours under an unreliable network
    (:func:`swarm_held_innovations`): per edge of the loop's ``graph`` (CSR order) and per drone
    for the leader; ``heard`` false: nothing received yet (the term is zero)."""

    alpha: Arr  # (E, phi) alpha_j as received
    p_hat: Arr  # (E, 3) p_hat_j as used (held or extrapolated)
    heard: Arr  # (E,) bool
    lead_alpha: Arr  # (N, phi) alpha_0 as received
    lead_p: Arr  # (N, 3) p_0 as used
    lead_heard: Arr  # (N,) bool
