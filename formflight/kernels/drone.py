"""The per-drone law compiled (numba), one drone at a time: the mirrors of ``core``.

Each function computes what a numpy reference in :mod:`formflight.core` computes, without a
numpy call per small matrix (``tests/test_pairs.py`` holds every pair to its reference;
``docs/theory.md`` lists them): the observer and controller Riccati systems, the drone's
gains from its ``alpha_i`` (:func:`drone_gains`), its consensus terms and one controller
period (:func:`drone_tick`); its exact ZOH model is :mod:`~formflight.kernels.drone_zoh`'s.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ._args import (
    Arr,
    DroneLaw,
    DroneRows,
    DroneState,
    GainArgs,
    GainMemo,
    GainWork,
    LawRows,
    Neighbours,
)
from .care import OK, care_chord_in, care_work

_jit = nb.njit(cache=True, nogil=True)
_inline = nb.njit(cache=True, nogil=True, inline="always")  # helpers of one caller

#: Status of :func:`drone_gains`: which Riccati iteration failed.
OBSERVER_FAILED, CONTROLLER_FAILED = 1, 2


@_inline
def _companion_at(out: Arr, r: int, alpha: Arr, m: int) -> None:
    """``out[r:r+m, r:r+m] = companion(c)`` for ``c`` = ``alpha`` (m = phi) or ``(alpha, 0)``
    (m = phi + 1, whose companion is ``g_i1``, :func:`core.internal_model.internal_model_matrix`)
    onto zeros (see :func:`core.leader.companion`)."""
    phi = alpha.size
    for i in range(m - 1):
        out[r + i, r + i + 1] = 1.0
    for k in range(m):
        c = alpha[m - 1 - k] if m - 1 - k < phi else 0.0
        out[r + m - 1, r + k] = -c


@_jit
def _observer_system(alpha: Arr, A: Arr, G: Arr, Q: Arr) -> None:
    """Observer CARE (:func:`core.observer.observer_care`): ``A = S_i^T``, ``G = e_1 e_1^T``."""
    phi = alpha.size
    A[:, :] = 0.0
    for i in range(phi - 1):  # the transpose of companion(alpha)
        A[i + 1, i] = 1.0
    for k in range(phi):
        A[k, phi - 1] = -alpha[phi - 1 - k]
    G[:, :] = 0.0
    G[0, 0] = 1.0
    Q[:, :] = 0.0
    for i in range(phi):
        Q[i, i] = 1.0


@_jit
def _axis_system(alpha: Arr, e: float, gamma: float, A: Arr, G: Arr, Q: Arr) -> None:
    """One axis of the controller CARE (:func:`core.controller.axis_system`), ``G = b b^T``."""
    m = alpha.size + 1
    n = 2 + m
    A[:, :] = 0.0
    A[0, 1] = 1.0
    A[1, 1] = e
    _companion_at(A, 2, alpha, m)
    A[1 + m, 0] = 1.0
    G[:, :] = 0.0
    G[1, 1] = gamma * gamma
    Q[:, :] = 0.0
    for i in range(n):
        Q[i, i] = 1.0


@_jit
def _augmented_system(alpha: Arr, E: Arr, Gam: Arr, A: Arr, Bbar: Arr, G: Arr, Q: Arr) -> None:
    """Full controller CARE (:func:`core.controller.augmented_system`), ``G = Bbar Bbar^T``."""
    m = alpha.size + 1
    n = 6 + 3 * m
    A[:, :] = 0.0
    for a in range(3):
        A[a, 3 + a] = 1.0
    A[3:6, 3:6] = E
    for a in range(3):
        r = 6 + a * m
        _companion_at(A, r, alpha, m)
        A[r + m - 1, a] = 1.0
    Bbar[:, :] = 0.0
    Bbar[3:6, :] = Gam
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(3):
                s += Bbar[i, k] * Bbar[j, k]
            G[i, j] = s
    Q[:, :] = 0.0
    for i in range(n):
        Q[i, i] = 1.0


@_jit
def gain_work(phi: int, n: int) -> GainWork:
    """Working space of :func:`drone_gains_in` and :func:`drone_model_in` for a leader of
    degree ``phi`` and a controller equation of order ``n``."""
    m = 2 * phi + 1
    i64 = np.int64
    return GainWork(
        care_work(phi), care_work(n),
        np.empty((phi, phi)), np.empty((phi, phi)), np.empty((phi, phi)),
        np.empty((n, n)), np.empty((n, 3)), np.empty((n, n)), np.empty((n, n)),
        np.empty((m, m)), np.empty((m, 2)), np.empty((m, m + 2)), np.empty((m, m + 2)),
        np.zeros(m * m, dtype=i64), np.zeros(m + 1, dtype=i64),
    )  # fmt: skip


@_inline
def _axis_feedback(X: Arr, scale: float, K: Arr) -> None:
    """``K`` (3, 6+3m) from one axis' ``X`` (2+m, 2+m): ``scale = -kappa g`` times its row 1,
    the same on every axis."""
    m = X.shape[0] - 2
    for a in range(3):
        K[a, a] = scale * X[1, 0]
        K[a, 3 + a] = scale * X[1, 1]
        for k in range(m):
            K[a, 6 + a * m + k] = scale * X[1, 2 + k]


@_inline
def _augmented_feedback(B: Arr, X: Arr, kappa: float, K: Arr) -> None:
    """``K = -kappa Bbar^T Lambda`` (3, n) from the full equation's ``X`` (n, n)."""
    n = X.shape[0]
    for a in range(3):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += B[k, a] * X[k, j]
            K[a, j] = -kappa * s


#: The three-point prediction needs the last two moves within this ratio of each other
#: (unequal spacing amplifies the extrapolation's errors); otherwise the prediction is linear.
SPACING = 5.0


@_inline
def _path_weights(alpha: Arr, memo: GainMemo, i: int) -> tuple[float, float, float]:
    """Weights ``(w0, w1, w2)`` of drone ``i``'s solutions at ``memo.alpha_at[i]``,
    ``alpha_prev[i]``, ``alpha_prev2[i]`` that predict those at ``alpha``: the quadratic
    through the three, in the distance along the path (``h1 = |at - prev|``,
    ``h2 = |prev - prev2|``), evaluated at ``s h1`` beyond ``alpha_at[i]``, ``s`` the new
    move projected on the last one within ``[0, 2]``. Linear ``(1 + s, -s, 0)`` when the
    formation before the last is unknown or its move is not within :data:`SPACING` of the
    last one; ``(1, 0, 0)`` (no prediction) when the last move is unknown or zero."""
    at, prev, prev2 = memo.alpha_at, memo.alpha_prev, memo.alpha_prev2
    num, den, before = 0.0, 0.0, 0.0
    for k in range(alpha.size):
        last = at[i, k] - prev[i, k]
        num += (alpha[k] - at[i, k]) * last
        den += last * last
        step = prev[i, k] - prev2[i, k]
        before += step * step
    if not (np.isfinite(num) and np.isfinite(den)) or den == 0.0:
        return 1.0, 0.0, 0.0
    s = min(max(num / den, 0.0), 2.0)
    if s == 0.0:
        return 1.0, 0.0, 0.0
    r = SPACING * SPACING
    if not (den <= r * before and before <= r * den):  # also NaN: prev2 unknown
        return 1.0 + s, -s, 0.0
    h1, h2 = np.sqrt(den), np.sqrt(before)
    t = s * h1
    return (
        (t + h1) * (t + h1 + h2) / (h1 * (h1 + h2)),
        -t * (t + h1 + h2) / (h1 * h2),
        t * (t + h1) / ((h1 + h2) * h2),
    )


@_inline
def _predicted(X: Arr, X1: Arr, X2: Arr, w: tuple[float, float, float]) -> None:
    """``X <- w0 X + w1 X1 + w2 X2`` (:func:`_path_weights`; ``X`` unchanged for
    ``(1, 0, 0)``), then the history moves on: ``X2 <- X1``, ``X1 <-`` the old ``X``."""
    w0, w1, w2 = w
    n = X.shape[0]
    for r in range(n):
        for c in range(n):
            x, x1 = X[r, c], X1[r, c]
            if w2 != 0.0:
                X[r, c] = w0 * x + w1 * x1 + w2 * X2[r, c]
            elif w1 != 0.0:
                X[r, c] = w0 * x + w1 * x1
            X2[r, c] = x1
            X1[r, c] = x


@_jit
def drone_gains(alpha: Arr, i: int, gains: GainArgs) -> int:
    """Gains of drone ``i`` (cache row) at ``alpha`` (phi,) into ``gains.memo.L[i]`` (phi,)
    and ``gains.memo.K[i]`` (3, 6+3m); ``memo.alpha_at[i]`` is the ``alpha`` they were last
    formed at.

    An ``alpha`` equal to ``alpha_at[i]`` reuses them: the same equations have the same
    solutions, and in the tail of a run ``alpha_i`` stops changing in floating point. With an
    isotropic nominal plant the controller equation splits into three identical axis
    equations. Returns :data:`OK`, :data:`OBSERVER_FAILED` or :data:`CONTROLLER_FAILED`.
    """
    n = gains.controller.X.shape[1]
    return drone_gains_in(alpha, i, gains, gain_work(alpha.size, n), False)


@_jit
def drone_gains_in(alpha: Arr, i: int, gains: GainArgs, work: GainWork, predict: bool) -> int:
    """:func:`drone_gains` in the working space ``work`` (:func:`gain_work`), which a caller
    forming many drones' gains allocates once.

    ``predict``: start both iterations from the last three solutions extrapolated along
    the path of ``alpha`` (:func:`_path_weights`), for a drone whose ``alpha`` moves
    smoothly from formation to formation (the sampled engine's refreshes): the start is
    then third-order close (second-order after a restart) and the iterations take fewer
    steps, often none but the polishing one, to the same residual tolerance.
    """
    memo = gains.memo
    phi = alpha.size
    alpha_at = memo.alpha_at
    same = True
    for k in range(phi):
        if alpha[k] != alpha_at[i, k]:  # NaN (never formed) is never equal
            same = False
    if same:
        return OK
    w = _path_weights(alpha, memo, i) if predict else (1.0, 0.0, 0.0)
    for k in range(phi):
        memo.alpha_prev2[i, k] = memo.alpha_prev[i, k]
        memo.alpha_prev[i, k] = alpha_at[i, k]
        alpha_at[i, k] = np.nan  # not valid until both equations are solved
    nom, obs, ctrl = gains.nominal, gains.observer, gains.controller
    A, G, Q = work.A_o, work.G_o, work.Q_o
    _observer_system(alpha, A, G, Q)
    X = obs.X[i]
    _predicted(X, memo.X_obs[i], memo.X_obs2[i], w)
    st = care_chord_in(
        A, G, Q, X, obs.Jinv[i], obs.fresh[i], obs.pack, gains.observer_chord, work.observer
    )
    obs.fresh[i] = False
    if st != OK:
        return OBSERVER_FAILED
    for k in range(phi):
        memo.L[i, k] = X[k, 0]
    K = memo.K[i]
    K[:, :] = 0.0
    A, B, G, Q = work.A_c, work.B_c, work.G_c, work.Q_c
    if nom.isotropic:
        _axis_system(alpha, nom.e[i], nom.g[i], A, G, Q)
    else:
        _augmented_system(alpha, nom.E[i], nom.Gamma[i], A, B, G, Q)
    X = ctrl.X[i]
    _predicted(X, memo.X_ctrl[i], memo.X_ctrl2[i], w)
    st = care_chord_in(
        A, G, Q, X, ctrl.Jinv[i], ctrl.fresh[i], ctrl.pack, gains.controller_chord, work.controller
    )
    ctrl.fresh[i] = False
    if st != OK:
        return CONTROLLER_FAILED
    if nom.isotropic:
        _axis_feedback(X, -nom.kappa[i] * nom.g[i], K)
    else:
        _augmented_feedback(B, X, nom.kappa[i], K)
    alpha_at[i, :] = alpha
    return OK


@_inline
def _innovations(
    i: int, alpha: Arr, zeta: Arr, alpha0: Arr, p0: Arr, graph: Neighbours, ia: Arr, ip: Arr,
    r: int,
) -> None:  # fmt: skip
    """Drone ``i``'s ``sum_j a_ij (y_j - y_i) + a_i0 (y_0 - y_i)`` for ``alpha`` (N, phi) into
    row ``r`` of ``ia`` (R, phi) and for ``phat = zeta[:, 0]`` into row ``r`` of ``ip`` (R, 3)
    (:meth:`core.graph.Graph.innovation`), as pairwise differences: the differences of
    nearly equal estimates keep their accuracy, which an adaptive integrator needs."""
    phi = alpha.shape[1]
    for k in range(phi):
        ia[r, k] = 0.0
    q0 = q1 = q2 = 0.0  # ip's three sums in locals (each in the order of the edges)
    z0, z1, z2 = zeta[i, 0, 0], zeta[i, 0, 1], zeta[i, 0, 2]
    for e in range(graph.ptr[i], graph.ptr[i + 1]):
        j, w = graph.idx[e], graph.w[e]
        for k in range(phi):
            ia[r, k] += w * (alpha[j, k] - alpha[i, k])
        q0 += w * (zeta[j, 0, 0] - z0)
        q1 += w * (zeta[j, 0, 1] - z1)
        q2 += w * (zeta[j, 0, 2] - z2)
    lw = graph.lead_w[i]
    if lw != 0.0:
        for k in range(phi):
            ia[r, k] += lw * (alpha0[k] - alpha[i, k])
        q0 += lw * (p0[0] - z0)
        q1 += lw * (p0[1] - z1)
        q2 += lw * (p0[2] - z2)
    ip[r, 0], ip[r, 1], ip[r, 2] = q0, q1, q2


@_inline
def control_row(i: int, K: Arr, p: Arr, v: Arr, z: Arr, u: Arr, r: int) -> None:
    """``u[r] = K1 (p, v) + K2 z`` of drone row ``i`` of stacked ``K`` (N, 3, 6+3(phi+1)),
    ``p, v`` (N, 3), ``z`` (N, 3, phi+1) (:func:`core.controller.control`), ``z`` axis by
    axis: the one control of the kernels (:func:`tick_row` applies it, the sampled engine
    records it, the continuous right-hand side and its Jacobian use it)."""
    m1 = z.shape[2]
    # the three axes side by side: independent sums, each in the order of one axis alone
    u0 = u1 = u2 = 0.0
    for k in range(3):
        pk, vk = p[i, k], v[i, k]
        u0 += K[i, 0, k] * pk + K[i, 0, 3 + k] * vk
        u1 += K[i, 1, k] * pk + K[i, 1, 3 + k] * vk
        u2 += K[i, 2, k] * pk + K[i, 2, 3 + k] * vk
    for b in range(3):
        for k in range(m1):
            zk, col = z[i, b, k], 6 + b * m1 + k
            u0 += K[i, 0, col] * zk
            u1 += K[i, 1, col] * zk
            u2 += K[i, 2, col] * zk
    u[r, 0], u[r, 1], u[r, 2] = u0, u1, u2


@_inline
def tick_row(
    i: int, Phi: Arr, Gam: Arr, K: Arr, x: DroneRows, ia: Arr, ip: Arr, law: LawRows,
    dt: float, u: Arr, scratch: Arr,
) -> None:  # fmt: skip
    """One controller period of drone row ``i`` of stacked arrays, in place: the per-drone
    sampled-data law, written once for the swarm engine (every row) and the drone process
    (:func:`drone_tick`, one row).

    ``Phi`` (N, m, m), ``Gam`` (N, m, 2), ``K`` (N, 3, 6+3(phi+1)) are the drones' ZOH models
    (:func:`drone_model`) and gains; ``x`` holds stacked ``p, v`` (N, 3), ``alpha`` (N, phi),
    ``zeta`` (N, phi, 3), ``z`` (N, 3, phi+1); ``law`` stacked ``degree, mu_alpha, mu_zeta``
    (N,) and ``formation`` (N, 3); ``ia`` (N, phi), ``ip`` (N, 3) the innovations. Applies
    ``u = K1 (p, v) + K2 z`` (into ``u[i]``), then advances ``alpha, zeta, z`` of row ``i``
    over ``dt`` with the innovations held: ``alpha`` exactly, ``(zeta_a, z_a)`` by the ZOH
    model. ``scratch`` (m + 2, 3) is working space. Rows are indexed, never sliced: no array
    views (and their reference counts) per drone.
    """
    p, v, alpha, zeta, z = x.p, x.v, x.alpha, x.zeta, x.z
    phi = alpha.shape[1]
    m1 = phi + 1
    m = 2 * phi + 1
    control_row(i, K, p, v, z, u, i)
    # scratch[:m, a] = s_a = (zeta[:, a], z[a, :]); scratch[m:, a] = inputs (c_a, w_a)
    d = law.degree[i]
    for a in range(3):
        for k in range(phi):
            scratch[k, a] = zeta[i, k, a]
        for k in range(m1):
            scratch[phi + k, a] = z[i, a, k]
        scratch[m, a] = ip[i, a] + d * zeta[i, 0, a]  # sum_j a_ij phat_j + a_i0 p0
        scratch[m + 1, a] = p[i, a] - law.formation[i, a]
    for r in range(m):
        g0, g1 = Gam[i, r, 0], Gam[i, r, 1]
        s0 = g0 * scratch[m, 0] + g1 * scratch[m + 1, 0]
        s1 = g0 * scratch[m, 1] + g1 * scratch[m + 1, 1]
        s2 = g0 * scratch[m, 2] + g1 * scratch[m + 1, 2]
        # the observer does not hear the internal model: Phi's observer rows are exact
        # zeros in its columns (drone_model), products that would add nothing
        for c in range(phi if r < phi else m):
            f = Phi[i, r, c]
            s0 += f * scratch[c, 0]
            s1 += f * scratch[c, 1]
            s2 += f * scratch[c, 2]
        if r < phi:
            zeta[i, r, 0], zeta[i, r, 1], zeta[i, r, 2] = s0, s1, s2
        else:
            z[i, 0, r - phi], z[i, 1, r - phi], z[i, 2, r - phi] = s0, s1, s2
    # alpha' = mu_a (b - d alpha) with b = ia + d alpha held: exact solution
    mu_a = law.mu_alpha[i]
    step = (1.0 - np.exp(-mu_a * d * dt)) / d if d > 0.0 else mu_a * dt
    for k in range(phi):
        alpha[i, k] += step * ia[i, k]


@_jit
def drone_tick(
    Phi: Arr,
    Gam: Arr,
    K: Arr,
    x: DroneState,
    ia: Arr,
    ip: Arr,
    law: DroneLaw,
    dt: float,
    u: Arr,
) -> None:
    """One controller period of one drone, in place: :func:`tick_row` of a single row.

    Applies ``u = K1 (p, v) + K2 z`` (into ``u`` (3,)), then advances ``x.alpha`` (phi,),
    ``x.zeta`` (phi, 3), ``x.z`` (3, phi+1) over ``dt`` with the innovations ``ia`` (phi,),
    ``ip`` (3,) held, by the drone's ZOH model ``Phi`` (m, m), ``Gam`` (m, 2) of
    :func:`drone_model` (the numpy reference is :func:`core.law.controller_tick`). What
    each drone process runs; the sampled swarm engine runs :func:`tick_row` on every row.
    """
    phi = x.alpha.size
    m = 2 * phi + 1
    # one-row stacks (copies: the arguments may be of any layout), the state copied back
    Phi1, Gam1, K1 = np.empty((1, m, m)), np.empty((1, m, 2)), np.empty((1, 3, K.shape[1]))
    Phi1[0], Gam1[0], K1[0] = Phi, Gam, K
    rows = DroneRows(
        np.empty((1, 3)), np.empty((1, 3)), np.empty((1, phi)), np.empty((1, phi, 3)),
        np.empty((1, 3, phi + 1)),
    )  # fmt: skip
    rows.p[0], rows.v[0], rows.alpha[0], rows.zeta[0], rows.z[0] = x.p, x.v, x.alpha, x.zeta, x.z
    ia1, ip1, u1 = np.empty((1, phi)), np.empty((1, 3)), np.empty((1, 3))
    ia1[0], ip1[0] = ia, ip
    one = np.ones(1)
    f1 = np.empty((1, 3))
    f1[0] = law.formation
    law1 = LawRows(law.degree * one, law.mu_alpha * one, law.mu_zeta * one, f1)
    tick_row(0, Phi1, Gam1, K1, rows, ia1, ip1, law1, dt, u1, np.empty((m + 2, 3)))
    x.alpha[:], x.zeta[:, :], x.z[:, :] = rows.alpha[0], rows.zeta[0], rows.z[0]
    u[:] = u1[0]


@_jit
def drone_step(
    Phi: Arr, Gam: Arr, K: Arr, rows: DroneRows, graph: Neighbours, alpha0: Arr, p0: Arr,
    law: LawRows, dt: float, u: Arr, ia: Arr, ip: Arr, scratch: Arr,
) -> None:  # fmt: skip
    """One tick of one drone from what it heard, in place, allocating nothing: its consensus
    terms (:func:`_innovations`) and one controller period (:func:`tick_row`), the very
    code the sampled swarm engine runs for every row (``kernels.swarm``).

    Row 0 of ``rows`` is the drone (``p, v`` (3,) measured, ``alpha, zeta, z`` its
    controller state, advanced in place); rows ``1..k`` hold its ``k`` in-neighbours'
    ``alpha_j`` (in ``rows.alpha``) and ``phat_j`` (in ``rows.zeta[:, 0]``). ``graph``:
    one CSR row (``ptr = [0, k]``, ``idx = 1..k``, the weights ``a_ij``; ``lead_w[0]``
    ``a_i0``, 0 when the leader was not heard) with the leader's ``alpha0, p0``. The model
    ``Phi, Gam, K`` and ``law`` are one-row stacks (:func:`tick_row`); ``u`` (1, 3) gets
    the command, ``ia`` (1, phi), ``ip`` (1, 3) the innovations, ``scratch`` (m + 2, 3).
    """
    _innovations(0, rows.alpha, rows.zeta, alpha0, p0, graph, ia, ip, 0)
    tick_row(0, Phi, Gam, K, rows, ia, ip, law, dt, u, scratch)
