"""``formflight check``'s closed loops, drone by drone: the loop at ``alpha_0`` with the
nominal and the true plant, whether it is Hurwitz, and each drone's robustness margin.

Each drone's robustness margin is the largest ``s`` such that the closed loop at
``alpha_0`` (controller designed on the nominal plant) stays Hurwitz for every plant
``E_i^o + t dE_i, Gamma_i^o + t dGamma_i`` with ``0 <= t <= s``; the true plant is
``t = 1``. It is found by a geometric scan of ``t`` followed by bisection, and capped at
:data:`MARGIN_CAP`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..core.controller import closed_loop_matrix
from ..gains import RiccatiMethod, solver_for
from ..gains.parts import distinct, over_parts
from .check_data import Condition, DroneRow, drones_text
from .spec import ScenarioSpec

#: Largest uncertainty scaling the margin search tries.
MARGIN_CAP = 1e3
#: Number of geometric scan points between 1e-3 and the cap.
MARGIN_SCAN = 160
#: The margins' eigenvalue work ``check`` does unless asked for all (:func:`margin_work`):
#: about 1,000 distinct drones of the paper's 18-state loops, or 1 of 150 states...
MARGIN_WORK = 7e8
#: Most bytes of matrices one batched eigenvalue call is given.
CHUNK_BYTES = 1 << 26
#: A matrix counts as Hurwitz when max Re eig < -HURWITZ_TOL * max(1, |A|).
HURWITZ_TOL = 1e-9

#: Distinct nominal drones from which the check's gains take the compiled path: loading
#: its kernel from numba's cache (0.3-1.3 s, which a sampled run does not otherwise need)
#: costs more than scipy's ~2 ms per drone below it; both agree within the solvers'
#: tolerance (tests/test_check_batched.py).
COMPILED_FROM = 128
_CLOSED_LOOP = "closed loop at alpha_0 Hurwitz with the true E_i, Gamma_i"


def robustness_margin(
    K: np.ndarray,
    alpha0: np.ndarray,
    E_nom: np.ndarray,
    Gamma_nom: np.ndarray,
    dE: np.ndarray,
    dGamma: np.ndarray,
    cap: float = MARGIN_CAP,
    scan: int = MARGIN_SCAN,
    rtol: float = 1e-4,
) -> float:
    """Largest ``s <= cap`` with the loop Hurwitz for every scaling ``t`` in ``[0, s]``.

    One drone: ``K`` (3, n), the rest (3, 3). ``inf`` when the uncertainty is zero and the
    nominal loop is Hurwitz; ``0`` when the nominal loop itself is not; ``cap`` when no
    failure is found up to ``cap``. One row of :func:`robustness_margins`.
    """
    stack = robustness_margins(
        K[None], alpha0, E_nom[None], Gamma_nom[None], dE[None], dGamma[None], cap, scan, rtol
    )
    return float(stack[0])


def _chunks(count: int, per_item_bytes: int) -> list[slice]:
    """Slices of ``range(count)`` holding at most :data:`CHUNK_BYTES` each."""
    step = max(1, CHUNK_BYTES // max(per_item_bytes, 1))
    return [slice(i, min(i + step, count)) for i in range(0, count, step)]


def robustness_margins(
    K: np.ndarray,
    alpha0: np.ndarray,
    E_nom: np.ndarray,
    Gamma_nom: np.ndarray,
    dE: np.ndarray,
    dGamma: np.ndarray,
    cap: float = MARGIN_CAP,
    scan: int = MARGIN_SCAN,
    rtol: float = 1e-4,
    threads: int = 1,
) -> np.ndarray:
    """:func:`robustness_margin` of ``U`` drones at once: ``K`` (U, 3, n), the rest
    (U, 3, 3); returns (U,). The scan and every bisection step are one batched eigenvalue
    call over the drones still searching (in chunks of bounded memory, over ``threads``
    threads: the numbers do not depend on it)."""
    U, n = K.shape[0], K.shape[-1]

    def ok(idx: np.ndarray, ts: np.ndarray) -> np.ndarray:
        def form(s: slice) -> np.ndarray:
            i, t = idx[s], ts[s][:, None, None]
            E = E_nom[i] + t * dE[i]
            G = Gamma_nom[i] + t * dGamma[i]
            return closed_loop_matrix(K[i], alpha0, E, G)

        return _max_re(idx.shape[0], n, form, threads)[1]

    margin = np.full(U, np.nan)
    every = np.arange(U)
    nominal = ok(every, np.zeros(U))
    certain = ~(dE.any(axis=(1, 2)) | dGamma.any(axis=(1, 2)))
    margin[~nominal] = 0.0
    margin[nominal & certain] = math.inf
    todo = every[nominal & ~certain]
    ts = np.sort(np.concatenate([np.geomspace(1e-3, cap, scan), [1.0]]))
    good = ok(np.repeat(todo, ts.size), np.tile(ts, todo.size)).reshape(todo.size, ts.size)
    never = good.all(axis=1)
    margin[todo[never]] = cap
    rest, k = todo[~never], np.argmin(good[~never], axis=1)
    lo = np.where(k > 0, ts[np.maximum(k - 1, 0)], 0.0)
    hi = ts[k]
    while True:
        active = np.flatnonzero(hi - lo > rtol * hi)
        if active.size == 0:
            break
        mid = 0.5 * (lo[active] + hi[active])
        stable = ok(rest[active], mid)
        lo[active[stable]] = mid[stable]
        hi[active[~stable]] = mid[~stable]
    margin[rest] = lo
    return margin


def _alike(*stacks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(first, which)`` over rows of the stacks (each (M, ...)): the first row of each
    distinct combination, and for every row the index of its distinct one."""
    M = stacks[0].shape[0]
    keys = np.concatenate([np.asarray(a, dtype=float).reshape(M, -1) for a in stacks], axis=1)
    return distinct(keys)


def _distinct_drones(spec: ScenarioSpec) -> tuple[np.ndarray, np.ndarray]:
    """``(first, which)``: the first drone (0-based) of each distinct plant and gain, and
    for every drone the index of its distinct one (drones alike share their numbers)."""
    n = spec.n_drones
    plants = (spec.E_nom, spec.Gamma_nom, spec.dE, spec.dGamma)
    return _alike(*(np.broadcast_to(a, (n, 3, 3)) for a in plants), np.asarray(spec.kappa))


def margin_work(distinct: int, n_states: int) -> float:
    """The eigenvalue work of the margins of ``distinct`` drones with loops of
    ``n_states`` states, in units of ``n_states**3`` (compare :data:`MARGIN_WORK`)."""
    return float(distinct) * (MARGIN_SCAN + 18) * float(n_states) ** 3


def loop_gains(
    alpha0: np.ndarray,
    E_nom: np.ndarray,
    G_nom: np.ndarray,
    kappa: np.ndarray,
    full_rank: np.ndarray,
    threads: int = 1,
) -> np.ndarray:
    """``K`` (U, 3, 6 + 3(phi+1)) at ``alpha0`` (phi,) of drones with ``E_nom, G_nom``
    (U, 3, 3) and ``kappa`` (U,); NaN where ``full_rank`` (U,) is False or the equations
    are not solved. Each distinct nominal drone solved once, in one batch: through the
    gains layer's compiled path (the engines'), over ``threads`` threads, from
    :data:`COMPILED_FROM` distinct drones, through its reference path below."""
    U, phi = E_nom.shape[0], alpha0.shape[0]
    first, which = _alike(E_nom, G_nom, kappa)
    K = np.full((first.size, 3, 6 + 3 * (phi + 1)), np.nan)
    solve = first[full_rank[first]]
    if solve.size:
        riccati: RiccatiMethod = "fast" if solve.size >= COMPILED_FROM else "reference"
        solver = solver_for(E_nom[solve], G_nom[solve], kappa[solve], riccati)
        alpha = np.array(np.broadcast_to(alpha0, (solve.size, phi)), dtype=float)
        K[full_rank[first]] = solver.each(alpha, threads)[1]
    return K[which] if U else K


def loop_max_re(
    K: np.ndarray, alpha0: np.ndarray, E: np.ndarray, G: np.ndarray, threads: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """The closed loops at ``alpha0`` of gains ``K`` (U, 3, n) on plants ``E, G`` (U, 3, 3):
    :func:`_max_re` of each."""
    return _max_re(
        K.shape[0],
        K.shape[-1],
        lambda s: closed_loop_matrix(K[s], alpha0, E[s], G[s]),
        threads,
    )


def _max_re(
    count: int, n: int, form: Callable[[slice], np.ndarray], threads: int
) -> tuple[np.ndarray, np.ndarray]:
    """The largest real part of an eigenvalue of each of ``count`` matrices (n, n), and
    whether each is Hurwitz (``max Re eig < -HURWITZ_TOL * max(1, |M|)``); ``form(s)``
    makes the matrices ``s`` (a slice of ``range(count)``), called in chunks of bounded
    memory over ``threads`` threads (the numbers do not depend on it)."""
    top = np.empty(count)
    hurwitz = np.empty(count, dtype=bool)

    def part(lo: int, hi: int) -> None:
        for c in _chunks(hi - lo, 8 * n * n):
            s = slice(lo + c.start, lo + c.stop)
            M = form(s)
            top[s] = top_real_eig(M)
            hurwitz[s] = top[s] < -HURWITZ_TOL * np.maximum(1.0, np.abs(M).max(axis=(-2, -1)))

    over_parts(part, count, threads)
    return top, hurwitz


def axis_order(n: int) -> np.ndarray | None:
    """The closed loop's states (``n = 6 + 3 (phi + 1)``: ``p``, ``v``, then ``z`` axis by
    axis) reordered axis by axis: ``p_a, v_a, z_a`` for ``a = x, y, z``; None when ``n`` is
    not of that form."""
    m, rest = divmod(n, 3)
    if rest or m < 3:
        return None
    z = m - 2  # phi + 1
    return np.array([i for a in range(3) for i in (a, 3 + a, *range(6 + a * z, 6 + (a + 1) * z))])


def top_real_eig(M: np.ndarray) -> np.ndarray:
    """The largest real part of an eigenvalue of each closed loop ``M`` (c, n, n). A loop
    that couples no axis with another -- every entry between two axes' states exactly zero,
    as for plants with diagonal ``E, Gamma`` and gains formed axis by axis -- has the
    eigenvalues of its three per-axis loops (n / 3 states each), and of one of them when
    the three are equal (an isotropic drone); the others are solved whole. The same
    eigenvalues either way, within LAPACK's rounding (``tests/test_check_batched.py``)."""
    c, n = M.shape[0], M.shape[-1]
    order = axis_order(n)
    if order is None or c == 0:
        return np.linalg.eigvals(M).real.max(axis=-1)
    m = n // 3
    flat = (order[:, None] * n + order[None, :]).ravel()
    blocks = M.reshape(c, n * n)[:, flat].reshape(c, 3, m, 3, m).transpose(0, 1, 3, 2, 4)
    across = ~np.eye(3, dtype=bool)
    split = ~blocks[:, across].any(axis=(1, 2, 3))
    top = np.empty(c)
    if not split.all():
        top[~split] = np.linalg.eigvals(M[~split]).real.max(axis=-1)
    if split.any():
        own = blocks[split][:, [0, 1, 2], [0, 1, 2]]  # (c', 3, m, m): the per-axis loops
        same = (own[:, 1:] == own[:, :1]).all(axis=(1, 2, 3))
        at = np.flatnonzero(split)
        if same.any():
            top[at[same]] = np.linalg.eigvals(own[same, 0]).real.max(axis=-1)
        if not same.all():
            top[at[~same]] = np.linalg.eigvals(own[~same]).real.max(axis=(-2, -1))
    return top


def _loop_numbers(
    spec: ScenarioSpec,
    alpha0: np.ndarray,
    ranks: np.ndarray,
    margins: bool | None,
    threads: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int], list[int], str | None]:
    """Per drone (N,): max Re eig of the loop at ``alpha0`` with the nominal and with the
    true plant, and the robustness margin (NaN: not evaluated); the 1-based drones whose
    true loop is not Hurwitz and those not evaluated; and why the margins were not
    computed (or None). ``margins``: True computes them, None within :data:`MARGIN_WORK`,
    False not at all. Drones alike are evaluated once: the gains and the nominal loop per
    distinct nominal drone, the true loop and the margin per distinct true one."""
    n = spec.n_drones
    first, which = _distinct_drones(spec)
    E_nom, G_nom, dE, dG = (
        np.broadcast_to(a, (n, 3, 3))[first]
        for a in (spec.E_nom, spec.Gamma_nom, spec.dE, spec.dGamma)
    )
    kappa = np.asarray(spec.kappa, dtype=float).reshape(n)[first]
    U = first.size
    n_states = 6 + 3 * (alpha0.shape[0] + 1)  # p, v and the internal model z (3, phi + 1)
    K = loop_gains(alpha0, E_nom, G_nom, kappa, ranks[first] == 3, threads)
    done = np.flatnonzero(np.isfinite(K).all(axis=(1, 2)))
    nominal = np.full(U, np.nan)
    true = np.full(U, np.nan)
    true_ok = np.ones(U, dtype=bool)
    margin = np.full(U, np.nan)
    note = None
    if done.size:
        g_first, g_which = _alike(E_nom[done], G_nom[done], kappa[done])
        nominal[done] = loop_max_re(
            K[done][g_first], alpha0, E_nom[done][g_first], G_nom[done][g_first], threads
        )[0][g_which]
        true[done], true_ok[done] = loop_max_re(
            K[done], alpha0, E_nom[done] + dE[done], G_nom[done] + dG[done], threads
        )
        if margins is None and margin_work(done.size, n_states) > MARGIN_WORK:
            note = (
                f"not computed: {done.size} distinct drones with {n_states}-state loops exceed "
                "the work `formflight check` does by default; --all-margins computes them"
            )
        elif margins is not False:
            margin[done] = robustness_margins(
                K[done], alpha0, E_nom[done], G_nom[done], dE[done], dG[done], threads=threads
            )
    missing = [int(i) + 1 for i in np.flatnonzero(~np.isfinite(true[which]))]
    not_hurwitz = [int(i) + 1 for i in np.flatnonzero(~true_ok[which])]
    return nominal[which], true[which], margin[which], not_hurwitz, missing, note


def drone_rows(
    spec: ScenarioSpec,
    alpha0: np.ndarray | None,
    ranks: np.ndarray,
    margins: bool | None,
    threads: int = 1,
) -> tuple[list[DroneRow], list[int], list[int], str | None]:
    """The per-drone rows, the drones whose true loop is not Hurwitz, those not evaluated,
    and why the margins were not computed (or None)."""
    g = spec.graph
    n = spec.n_drones
    nan = np.full(n, np.nan)
    nominal, true, margin, not_hurwitz, unevaluated, note = (
        _loop_numbers(spec, alpha0, ranks, margins, threads)
        if alpha0 is not None
        else (nan, nan, nan, [], list(range(1, n + 1)), None)
    )
    ptr, idx, _ = g.in_neighbour_csr
    # every drone's numbers converted at once (one by one: 3 s for 100,000 drones)
    senders = (idx + 1).tolist()
    ends = ptr.tolist()
    columns = zip(
        range(1, n + 1),
        (senders[a:b] for a, b in zip(ends[:-1], ends[1:])),
        np.asarray(g.leader_weights, dtype=float).tolist(),
        np.asarray(ranks).astype(int).tolist(),
        *(
            np.broadcast_to(np.asarray(x, dtype=float), (n,)).tolist()
            for x in (spec.mu_alpha, spec.mu_zeta, spec.kappa)
        ),
        *(_numbers(x) for x in (nominal, true, margin)),
    )
    return [DroneRow(*c) for c in columns], not_hurwitz, unevaluated, note


def _numbers(x: np.ndarray) -> list[float | None]:
    """``x`` (N,) as floats, None where NaN."""
    return [None if v != v else v for v in np.asarray(x, dtype=float).tolist()]


def closed_loop(
    rows: list[DroneRow], not_hurwitz: list[int], unevaluated: list[int], n: int
) -> Condition:
    if unevaluated:
        return Condition(
            "sufficient",
            _CLOSED_LOOP,
            None if not not_hurwitz else False,
            f"not evaluated for {drones_text(unevaluated, n)}"
            + (f"; not Hurwitz for {drones_text(not_hurwitz, n)}" if not_hurwitz else ""),
            not_hurwitz + unevaluated,
        )
    worst = max(rows, key=lambda r: r.max_re_true or -math.inf)
    return Condition(
        "sufficient",
        _CLOSED_LOOP,
        not not_hurwitz,
        (
            f"NOT Hurwitz for {drones_text(not_hurwitz, n)}; "
            if not_hurwitz
            else f"Hurwitz for all {n} drones; "
        )
        + f"largest Re eig {worst.max_re_true:.4g} (drone {worst.drone})",
        not_hurwitz,
    )
