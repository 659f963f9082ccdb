"""``formflight check``: every condition of the paper, with the numbers, without simulating.

Conditions come in two grades:

* **standing assumptions** of the problem (a spanning tree rooted at the leader, no
  decaying leader modes, ``rank(Gamma_i^o) = 3``): a file that violates one is invalid
  (exit status 2) and ``formflight run`` refuses it;
* **sufficient conditions** of the paper's results (Lemma 1's gain bounds, the closed loop
  at ``alpha_0`` Hurwitz with the TRUE plant for every drone): when one fails the file is
  still valid and a run is possible, but the paper no longer guarantees convergence
  (exit status 1; ``formflight run`` warns).

Each drone's robustness margin is the largest ``s`` such that the closed loop at
``alpha_0`` (controller designed on the nominal plant) stays Hurwitz for every plant
``E_i^o + t dE_i, Gamma_i^o + t dGamma_i`` with ``0 <= t <= s``; the true plant is
``t = 1``. It is found by a geometric scan of ``t`` followed by bisection, and capped at
:data:`MARGIN_CAP`.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

from ..core.assumptions import decay_floor, gamma_ranks
from ..core.controller import closed_loop_matrix
from ..core.leader import checked_minimal_polynomial
from ..core.leader_spec import signal_degree
from ..core.separation import closest_pairs
from ..errors import FormflightError, ScenarioError
from ..gains import solver_for
from ..network import NetworkModel, graph_sequence, joint_reachability, message_bytes
from ..plants import CommandLimit, max_acceleration
from .delay_margin import (
    DENSE_MAX,
    ObserverLoop,
    delay_margin,
    observer_loop,
    tick_margin,
    tick_stable,
)
from .model import network_error, switching_error
from .safety_checks import filter_conditions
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

Grade = Literal["standing", "sufficient", "info"]


@dataclass
class Condition:
    """One line of the report; ``ok`` is None when it could not be evaluated."""

    grade: Grade
    name: str
    ok: bool | None
    detail: str
    drones: list[int] = field(default_factory=list)  # the drones that fail it


@dataclass
class DroneRow:
    drone: int
    in_neighbours: list[int]
    leader_weight: float
    rank_gamma: int
    mu_alpha: float
    mu_zeta: float
    kappa: float
    max_re_nominal: float | None  # closed loop at alpha_0 with the nominal plant
    max_re_true: float | None  # ... with the true plant
    margin: float | None  # None: not computed; inf: no uncertainty; MARGIN_CAP: capped


@dataclass
class CheckReport:
    name: str
    source: str | None
    n_drones: int
    q: int
    phi: int | None
    alpha0: list[float] | None
    eig_S0: list[complex]
    min_re_eig_H: float
    conditions: list[Condition]
    drones: list[DroneRow]
    numbers_per_message: int | None
    full_information_numbers: int
    margins_note: str | None = None  # why the margins were not computed

    @property
    def status(self) -> int:
        """0: everything holds; 1: a sufficient condition fails; 2: a standing one does."""
        if any(c.grade == "standing" and c.ok is False for c in self.conditions):
            return 2
        if any(c.grade == "sufficient" and c.ok is not True for c in self.conditions):
            return 1
        return 0

    def failures(self, grade: Grade) -> list[Condition]:
        return [c for c in self.conditions if c.grade == grade and c.ok is not True]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["eig_S0"] = [[z.real, z.imag] for z in self.eig_S0]
        d["status"] = self.status
        for row in d["drones"]:
            if row["margin"] is not None and math.isinf(row["margin"]):
                row["margin"] = "inf"
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)


# ---------------------------------------------------------------------------------------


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
) -> np.ndarray:
    """:func:`robustness_margin` of ``U`` drones at once: ``K`` (U, 3, n), the rest
    (U, 3, 3); returns (U,). The scan and every bisection step are one batched eigenvalue
    call over the drones still searching (in chunks of bounded memory)."""
    U, n = K.shape[0], K.shape[-1]

    def ok(idx: np.ndarray, ts: np.ndarray) -> np.ndarray:
        out = np.empty(idx.shape[0], dtype=bool)
        for c in _chunks(idx.shape[0], 8 * n * n):
            i, t = idx[c], ts[c][:, None, None]
            E = E_nom[i] + t * dE[i]
            G = Gamma_nom[i] + t * dGamma[i]
            out[c] = _max_re(closed_loop_matrix(K[i], alpha0, E, G))[1]
        return out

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


def _poly_text(alpha: np.ndarray) -> str:
    phi = alpha.shape[0]
    terms = [f"s^{phi}" if phi > 1 else "s"]
    for k, a in enumerate(alpha, start=1):
        if a == 0:
            continue
        power = phi - k
        mono = "" if power == 0 else ("s" if power == 1 else f"s^{power}")
        sign = "-" if a < 0 else "+"
        coef = f"{abs(a):.6g}"
        terms.append(f"{sign} {coef}{' ' + mono if mono else ''}")
    return " ".join(terms)


def _modes_text(eig: np.ndarray) -> str:
    groups: list[tuple[complex, int]] = []
    for z in sorted(eig, key=lambda z: (round(z.real, 9), round(z.imag, 9))):
        zr = complex(0.0 if abs(z.real) < 1e-12 else z.real, 0.0 if abs(z.imag) < 1e-12 else z.imag)
        if groups and abs(groups[-1][0] - zr) < 1e-9 * max(1.0, abs(zr)):
            groups[-1] = (groups[-1][0], groups[-1][1] + 1)
        else:
            groups.append((zr, 1))
    parts = []
    for z, m in groups:
        if z.imag < 0:
            continue  # shown with its conjugate
        if z.imag == 0:
            txt = f"{z.real:.4g}"
        elif z.real == 0:
            txt = f"±{z.imag:.4g}i"
        else:
            txt = f"{z.real:.4g}±{z.imag:.4g}i"
        parts.append(txt + (f" (x{m})" if m > 1 else ""))
    return ", ".join(parts)


def _drones_text(drones: list[int], n: int) -> str:
    if len(drones) == n and n > 1:
        return f"every drone ({n})"
    word = "drone" if len(drones) == 1 else "drones"
    if len(drones) > 12:
        return f"{word} {', '.join(map(str, drones[:10]))}, ... ({len(drones)} drones)"
    return f"{word} {', '.join(map(str, drones))}"


_ASSUMPTION_1 = "Assumption 1: spanning tree rooted at the leader"
_LEMMA_1 = (
    "Lemma 1: mu_alpha > max Re eig(S0) / min Re eig(H)",
    "Lemma 1: mu_zeta > 1 / min Re eig(H)",
)
_CLOSED_LOOP = "closed loop at alpha_0 Hurwitz with the true E_i, Gamma_i"


def _assumption_1(spec: ScenarioSpec, min_re_H: float) -> Condition:
    n = spec.n_drones
    unreachable = spec.unreachable()
    if unreachable:
        return Condition(
            "standing",
            _ASSUMPTION_1,
            False,
            f"{_drones_text(unreachable, n)} "
            f"cannot be reached from node 0 (min Re eig(H) = {min_re_H:.4g})",
            unreachable,
        )
    hearing = [int(i) + 1 for i in np.flatnonzero(spec.graph.leader_weights)]
    return Condition(
        "standing",
        _ASSUMPTION_1,
        True,
        f"all {n} drones reachable from node 0 (leader heard by "
        f"{_drones_text(hearing, n)}); "
        f"min Re eig(H) = {min_re_H:.4g}" + _spectrum_note(spec),
    )


def _spectrum_note(spec: ScenarioSpec) -> str:
    note = spec.graph.spectrum_note()
    return "" if note is None else f" ({note})"


def _leader_modes(spec: ScenarioSpec, eig_S0: np.ndarray) -> tuple[Condition, np.ndarray]:
    """The leader-modes condition and the decaying modes."""
    decaying = spec.decaying_modes()
    cond = Condition(
        "standing",
        "leader modes: every eigenvalue of S0 has Re >= 0",
        not decaying.size,
        (f"decaying modes {', '.join(f'{z:.4g}' for z in decaying)}; " if decaying.size else "")
        + f"eig(S0) = {_modes_text(eig_S0)}",
    )
    return cond, decaying


def _alpha0(spec: ScenarioSpec, decaying: np.ndarray) -> np.ndarray | None:
    """``alpha_0`` of the leader (of ``S0`` alone when it decays); None if it cannot be had."""
    try:
        return spec.leader().alpha0 if not decaying.size else checked_minimal_polynomial(spec.S0)
    except FormflightError:
        return None


def _minimal_polynomial_note(
    spec: ScenarioSpec, alpha0: np.ndarray, decaying: np.ndarray
) -> Condition:
    phi, q = int(alpha0.shape[0]), int(spec.S0.shape[0])
    note = ""
    sig = signal_degree(spec.leader()) if not decaying.size else phi
    if 0 < sig < phi:
        note = (
            f"; the path itself needs only degree {sig}: a smaller S0 would send "
            f"{phi - sig} fewer numbers per message"
        )
    return Condition(
        "info",
        "leader minimal polynomial",
        True,
        f"{_poly_text(alpha0)} (phi = {phi}, q = {q} states), alpha_0 = "
        f"({', '.join(f'{a:.6g}' for a in alpha0)}){note}",
    )


def _rank_condition(spec: ScenarioSpec, sv: np.ndarray) -> Condition:
    deficient = spec.rank_deficient()
    return Condition(
        "standing",
        "rank(Gamma_i^o) = 3 for every drone",
        not deficient,
        (f"rank < 3 for {_drones_text(deficient, spec.n_drones)}; " if deficient else "")
        + f"smallest singular value {sv[:, -1].min():.4g} "
        f"(drone {int(sv[:, -1].argmin()) + 1})",
        deficient,
    )


def _lemma_1(spec: ScenarioSpec, max_re_S0: float, min_re_H: float) -> list[Condition]:
    n = spec.n_drones
    if not min_re_H > 1e-12:
        return [
            Condition(
                "sufficient",
                name,
                None,
                f"not evaluated: min Re eig(H) = {min_re_H:.4g} (Assumption 1 fails)",
            )
            for name in _LEMMA_1
        ]
    bound_a = max_re_S0 / min_re_H
    bound_z = 1.0 / min_re_H
    bad_a = [i + 1 for i in range(n) if not spec.mu_alpha[i] > bound_a]
    bad_z = [i + 1 for i in range(n) if not spec.mu_zeta[i] > bound_z]
    return [
        Condition(
            "sufficient",
            _LEMMA_1[0],
            not bad_a,
            f"min mu_alpha = {spec.mu_alpha.min():.4g} vs {max_re_S0:.4g} / {min_re_H:.4g} = "
            f"{bound_a:.4g}" + (f"; fails for {_drones_text(bad_a, n)}" if bad_a else ""),
            bad_a,
        ),
        Condition(
            "sufficient",
            _LEMMA_1[1],
            not bad_z,
            f"min mu_zeta = {spec.mu_zeta.min():.4g} vs 1 / {min_re_H:.4g} = {bound_z:.4g}"
            + (f"; fails for {_drones_text(bad_z, n)}" if bad_z else ""),
            bad_z,
        ),
    ]


def _kappa_note(spec: ScenarioSpec) -> Condition:
    kappa_low = [i + 1 for i in range(spec.n_drones) if spec.kappa[i] < 0.5]
    return Condition(
        "info",
        "kappa_i >= 1/2 (nominal closed loop Hurwitz by the paper's Lemma 2.12)",
        not kappa_low,
        "holds for every drone"
        if not kappa_low
        else f"kappa < 1/2 for {_drones_text(kappa_low, spec.n_drones)}; see the nominal column",
        kappa_low,
    )


#: The name of the separation line of the report (``formflight check`` warns when it fails).
SPACING = "formation offsets and initial positions apart by the safety radius"


PLANT = "true plant"


def _spacing(spec: ScenarioSpec) -> Condition:
    """The closest formation offsets and initial positions, against ``[safety] radius``
    (an ``info`` line: it fails when either is closer, without changing the status)."""
    radius = spec.safety.radius
    parts: list[str] = []
    close: list[int] = []
    for what, pts in (("offsets", spec.formation), ("initial positions", spec.p_init)):
        dist, pair = closest_pairs(np.asarray(pts, dtype=float)[None])
        if np.isnan(dist[0]):
            continue
        i, j = (int(x) + 1 for x in pair[0])
        parts.append(f"closest {what}: drones {i} and {j}, {dist[0]:.4g} m")
        if dist[0] < radius:
            close.extend((i, j))
    if not parts:
        return Condition("info", SPACING, True, "one drone: nothing to separate")
    if close:
        limit = f": closer than the safety radius {radius:g} m"
    else:
        limit = f" (safety radius {radius:g} m)" if radius > 0 else " (no safety radius)"
    return Condition("info", SPACING, not close, "; ".join(parts) + limit, sorted(set(close)))


def _distinct_drones(spec: ScenarioSpec) -> tuple[np.ndarray, np.ndarray]:
    """``(first, which)``: the first drone (0-based) of each distinct plant and gain, and
    for every drone the index of its distinct one (drones alike share their numbers)."""
    n = spec.n_drones
    keys = np.concatenate(
        [
            np.broadcast_to(a, (n, 3, 3)).reshape(n, 9)
            for a in (spec.E_nom, spec.Gamma_nom, spec.dE, spec.dGamma)
        ]
        + [np.asarray(spec.kappa, dtype=float).reshape(n, 1)],
        axis=1,
    )
    _, first, which = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    return first, which.reshape(n)


def margin_work(distinct: int, n_states: int) -> float:
    """The eigenvalue work of the margins of ``distinct`` drones with loops of
    ``n_states`` states, in units of ``n_states**3`` (compare :data:`MARGIN_WORK`)."""
    return float(distinct) * (MARGIN_SCAN + 18) * float(n_states) ** 3


def _loop_numbers(
    spec: ScenarioSpec, alpha0: np.ndarray, ranks: np.ndarray, margins: bool | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int], list[int], str | None]:
    """Per drone (N,): max Re eig of the loop at ``alpha0`` with the nominal and with the
    true plant, and the robustness margin (NaN: not evaluated); the 1-based drones whose
    true loop is not Hurwitz and those not evaluated; and why the margins were not
    computed (or None). ``margins``: True computes them, None within :data:`MARGIN_WORK`,
    False not at all."""
    n = spec.n_drones
    first, which = _distinct_drones(spec)
    E_nom, G_nom, dE, dG = (
        np.broadcast_to(a, (n, 3, 3))[first]
        for a in (spec.E_nom, spec.Gamma_nom, spec.dE, spec.dGamma)
    )
    U = first.size
    n_states = 6 + 3 * (alpha0.shape[0] + 1)  # p, v and the internal model z (3, phi + 1)
    K = np.full((U, 3, n_states), np.nan)
    for u, i in enumerate(first):
        if ranks[i] != 3:
            continue
        try:
            K[u] = solver_for(E_nom[u], G_nom[u], spec.kappa[i], "fast")(alpha0)[1]
        except (FormflightError, np.linalg.LinAlgError, ArithmeticError, ValueError):
            pass
    done = np.flatnonzero(np.isfinite(K).all(axis=(1, 2)))
    nominal = np.full(U, np.nan)
    true = np.full(U, np.nan)
    true_ok = np.ones(U, dtype=bool)
    margin = np.full(U, np.nan)
    note = None
    if done.size:
        nominal[done] = _max_re(closed_loop_matrix(K[done], alpha0, E_nom[done], G_nom[done]))[0]
        true[done], true_ok[done] = _max_re(
            closed_loop_matrix(K[done], alpha0, E_nom[done] + dE[done], G_nom[done] + dG[done])
        )
        if margins is None and margin_work(done.size, n_states) > MARGIN_WORK:
            note = (
                f"not computed: {done.size} distinct drones with {n_states}-state loops exceed "
                "the work `formflight check` does by default; --all-margins computes them"
            )
        elif margins is not False:
            margin[done] = robustness_margins(
                K[done], alpha0, E_nom[done], G_nom[done], dE[done], dG[done]
            )
    missing = [int(i) + 1 for i in np.flatnonzero(~np.isfinite(true[which]))]
    not_hurwitz = [int(i) + 1 for i in np.flatnonzero(~true_ok[which])]
    return nominal[which], true[which], margin[which], not_hurwitz, missing, note


def _max_re(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Largest real part of an eigenvalue of each matrix of ``M`` (U, n, n), and whether
    each is Hurwitz: ``max Re eig < -HURWITZ_TOL * max(1, |M|)`` (in bounded chunks)."""
    top = np.empty(M.shape[0])
    for c in _chunks(M.shape[0], 8 * M.shape[-1] ** 2):
        top[c] = np.linalg.eigvals(M[c]).real.max(axis=-1)
    return top, top < -HURWITZ_TOL * np.maximum(1.0, np.abs(M).max(axis=(-2, -1)))


def _drone_rows(
    spec: ScenarioSpec, alpha0: np.ndarray | None, ranks: np.ndarray, margins: bool | None
) -> tuple[list[DroneRow], list[int], list[int], str | None]:
    """The per-drone rows, the drones whose true loop is not Hurwitz, those not evaluated,
    and why the margins were not computed (or None)."""
    g = spec.graph
    n = spec.n_drones
    nan = np.full(n, np.nan)
    nominal, true, margin, not_hurwitz, unevaluated, note = (
        _loop_numbers(spec, alpha0, ranks, margins)
        if alpha0 is not None
        else (nan, nan, nan, [], list(range(1, n + 1)), None)
    )
    rows: list[DroneRow] = []
    for i in range(n):
        rows.append(
            DroneRow(
                i + 1,
                g.in_neighbours(i + 1),
                float(g.leader_weights[i]),
                int(ranks[i]),
                float(spec.mu_alpha[i]),
                float(spec.mu_zeta[i]),
                float(spec.kappa[i]),
                _number(nominal[i]),
                _number(true[i]),
                _number(margin[i]),
            )
        )
    return rows, not_hurwitz, unevaluated, note


def _number(x: float) -> float | None:
    return None if np.isnan(x) else float(x)


def _closed_loop(
    rows: list[DroneRow], not_hurwitz: list[int], unevaluated: list[int], n: int
) -> Condition:
    if unevaluated:
        return Condition(
            "sufficient",
            _CLOSED_LOOP,
            None if not not_hurwitz else False,
            f"not evaluated for {_drones_text(unevaluated, n)}"
            + (f"; not Hurwitz for {_drones_text(not_hurwitz, n)}" if not_hurwitz else ""),
            not_hurwitz + unevaluated,
        )
    worst = max(rows, key=lambda r: r.max_re_true or -math.inf)
    return Condition(
        "sufficient",
        _CLOSED_LOOP,
        not not_hurwitz,
        (
            f"NOT Hurwitz for {_drones_text(not_hurwitz, n)}; "
            if not_hurwitz
            else f"Hurwitz for all {n} drones; "
        )
        + f"largest Re eig {worst.max_re_true:.4g} (drone {worst.drone})",
        not_hurwitz,
    )


def _switching_windows(spec: ScenarioSpec, net: NetworkModel) -> Condition:
    """Joint connectivity: the union of the graphs active in each window has a spanning
    tree rooted at the leader (the usual sufficient condition under switching)."""
    sw = net.switching
    assert sw is not None
    n, duration = spec.n_drones, spec.settings.duration
    adjs = [(spec.graph.src, spec.graph.dst)]
    for g in sw.graphs:
        arr = np.asarray([(j, i) for j, i, _ in g], dtype=np.int64).reshape(-1, 2)
        adjs.append((arr[:, 0], arr[:, 1]))
    seq = graph_sequence(sw, duration)
    if sw.window is not None:
        window = sw.window
    elif sw.kind == "random":
        window = sw.dwell
    else:
        starts = [t for t, _ in seq] + [duration]
        window = (
            min(b - a for a, b in zip(starts, starts[1:]) if b > a) if len(seq) > 1 else duration
        )
    bad = joint_reachability(adjs, seq, window, duration, n)
    name = f"switching: union over each {window:g} s window has a spanning tree from the leader"
    if not bad:
        return Condition("sufficient", name, True, f"{len(seq)} graph periods over {duration:g} s")
    t0, drones = bad[0]
    detail = (
        f"{len(bad)} window(s) fail, the first from t = {t0:g} s: drone(s) "
        f"{_drones_text(drones, n)} unreachable"
    )
    return Condition("sufficient", name, False, detail, drones)


#: The name of the delay-margin line of the report.
DELAY_MARGIN = "network: delay below the margin of the observer's consensus loop at alpha_0"
#: Largest ``N phi`` (states per axis) whose delay margin ``check`` sweeps on a cyclic graph.
DELAY_MARGIN_STATES = 160


def _seconds(x: float) -> str:
    return "inf" if math.isinf(x) else f"{x:.4g} s"


def _delay_margin(spec: ScenarioSpec, net: NetworkModel, alpha0: np.ndarray) -> Condition:
    """The delay margin of the observer's consensus loop at ``alpha_0``, linearised, on the
    scenario's graph (``scenario.delay_margin``): the continuous one (frequency sweep, the
    receiver's own value current) and the sampled engine's tick system for the configured
    hold strategy, scanned over every whole delay the configured delays (and send period)
    can give."""
    rate = spec.settings.rate_hz
    ratio = 1 if net.rate_hz is None else max(1, round(rate / net.rate_hz))
    pairs = [(net.loss, net.delay)] + [(lo, de) for _, _, lo, de in net.links]
    low = min(de.base for _, de in pairs)
    high = max(de.bound for _, de in pairs)
    d_lo = math.ceil(low * rate - 1e-9)
    d_hi = math.ceil(high * rate - 1e-9) + ratio - 1
    loop = observer_loop(alpha0, spec.graph, spec.mu_zeta)
    where = "scenario graph" + (" only (not the switched ones)" if net.switching else "")
    states = loop.n_drones * loop.phi
    if not loop.acyclic and states > DELAY_MARGIN_STATES:
        return Condition(
            "sufficient",
            DELAY_MARGIN,
            None,
            f"not computed: {states} states per axis on a graph with cycles "
            f"(at most {DELAY_MARGIN_STATES})",
        )
    tau = math.inf if loop.acyclic else delay_margin(*loop.continuous())
    tm = tick_margin(loop, 1.0 / rate, net.hold, d_hi)
    ticks = f"{d_lo}..{d_hi}" if d_lo != d_hi else f"{d_hi}"
    head = (
        f"linearised, {where}, constant delays; continuous margin (hold) tau* = "
        f"{_seconds(tau)}{' (acyclic graph: every delay)' if loop.acyclic else ''}; "
        f"tick system at {rate:g} Hz, hold {net.hold!r}, configured delays {ticks} ticks "
        f"(<= {high:g} s" + (f", send every {ratio} ticks" if ratio > 1 else "") + "): "
    )
    cross = ""
    if tm.crossing is not None and math.isfinite(tm.crossing) and tm.crossing > 0:
        c = tm.crossing
        cross = f"; first root on the unit circle at {c:.4g} ticks ({c / rate:.4g} s)"
    at = ""
    if not loop.acyclic and states * (d_hi + 1) <= 4 * DENSE_MAX:
        r = tick_stable(loop, 1.0 / rate, d_hi, net.hold)[1]
        at = f"; spectral radius at {d_hi} ticks {r:.6g}"
    if tm.first is not None:
        return Condition(
            "sufficient",
            DELAY_MARGIN,
            tm.first > d_hi,
            head + f"margin {tm.first} ticks ({tm.first / rate:g} s): the first unstable "
            f"delay{cross}{at}",
        )
    if tm.checked < d_hi:
        return Condition(
            "sufficient",
            DELAY_MARGIN,
            None,
            head + f"stable up to {tm.checked} ticks, not checked beyond{cross}{at}",
        )
    every = tm.crossing is not None and math.isinf(tm.crossing)
    return Condition(
        "sufficient",
        DELAY_MARGIN,
        True,
        head
        + ("stable for every delay" if every else f"stable up to {d_hi} ticks")
        + cross
        + at
        + _extrapolate_hint(loop, net.hold, 1.0 / rate, d_hi),
    )


def _extrapolate_hint(loop: ObserverLoop, hold: str, dt: float, d_hi: int) -> str:
    """With ``hold = "hold"``: a suggestion of ``"extrapolate"`` where its tick system is
    stable for every configured delay (it kept the tail error at the undelayed level on the
    paper under 0.5 s of delay; on graphs with cycles it has a finite margin)."""
    if hold != "hold" or d_hi == 0:
        return ""
    alt = tick_margin(loop, dt, "extrapolate", d_hi)
    if alt.first is not None or alt.checked < d_hi:
        return ""
    return (
        "; hold = 'extrapolate' is stable for these delays too and cuts the lag they cause "
        "(docs/network.md, Measured)"
    )


def _network(
    spec: ScenarioSpec, net: NetworkModel, phi: int | None, alpha0: np.ndarray | None = None
) -> list[Condition]:
    """The ``[network]`` table: runnable in this mode, what it does, switching windows."""
    out = []
    try:  # a bound on the work below: refused (exit 2)
        switching_error(net, spec.settings)
    except ScenarioError as exc:
        raise ScenarioError(exc.field, exc.message, spec.source) from None
    try:
        network_error(net, spec.settings)
        out.append(Condition("standing", "network: sampled-data mode, send rate", True, "ok"))
    except FormflightError as exc:
        out.append(Condition("standing", "network: sampled-data mode, send rate", False, str(exc)))
    rate = net.rate_hz or spec.settings.rate_hz
    lo, de = net.loss, net.delay
    loss = f"loss {lo.mean(1.0 / rate):.3g} per message" + (" (bursts)" if lo.bursty else "")
    delay = f"delay {de.base:g} s" if de.bound == de.base else f"delay {de.base:g}..{de.bound:g} s"
    cost = "" if phi is None else f", {message_bytes(phi) * rate:g} B/s per drone at most"
    detail = (
        f"{loss}, {delay}, send rate {rate:g} Hz{cost}, hold {net.hold!r}, seed {net.seed}"
        f"{f', {len(net.links)} link override(s)' if net.links else ''}"
        f"{f', {len(net.dropouts)} dropout(s)' if net.dropouts else ''}"
        f"{', event-triggered' if net.trigger else ''}"
    )
    out.append(Condition("info", "network", True, detail))
    if net.switching is not None:
        out.append(_switching_windows(spec, net))
    delays = [net.delay] + [de for _, _, _, de in net.links]
    if alpha0 is not None and max(de.bound for de in delays) > 0.0:
        out.append(_delay_margin(spec, net, alpha0))
    return out


def _plant(spec: ScenarioSpec) -> Condition:
    """What the true plant is, and what the paper's conditions then cover."""
    veh, act = spec.vehicle, spec.actuation
    if veh is None:
        if not act.limited:
            return Condition("info", PLANT, True, "double integrators, no actuator limit")
        assert act.u_max is not None
        lim = f"|u_i| <= {act.u_max.min():g}" + (
            f"..{act.u_max.max():g}" if act.u_max.max() > act.u_max.min() else ""
        )
        detail = (
            f"double integrators, {lim} m/s^2 ({act.kind}), anti-windup {act.anti_windup!r}; "
            "the paper's guarantees assume no limit: an open-loop unstable drone "
            "(Re eig(E_i) > 0) at its limit can be lost"
        )
        return Condition("info", PLANT, True, detail)
    if spec.settings.mode != "sampled":
        return Condition(
            "standing",
            PLANT,
            False,
            f"RotorPy vehicles need the sampled-data mode, not {spec.settings.mode!r}: set "
            'simulation.mode = "sampled"',
        )
    wind = "no wind" if veh.wind is None else f"{veh.wind.kind} wind"
    detail = (
        f"RotorPy {veh.vehicle} via {veh.command}, physics step {veh.physics_step:g} s, "
        f"{'batched (compiled RK4)' if veh.batched(spec.n_drones) else 'one by one (RotorPy)'}, "
        f"{'aero' if veh.aero else 'no aero'}, {wind}; at most {max_acceleration(veh.params):.3g} "
        f"m/s^2 upward beyond hover; {CommandLimit.of(veh.params).describe()}"
        f"{'' if veh.command_limit == 'vehicle' else ' (not applied: plant.command_limit)'}"
        ". The conditions above are for the nominal model "
        "(E_nom, Gamma_nom): the vehicle's attitude and motor lag, quadratic drag, motor "
        "limits and wind are outside them (docs/quadrotors.md)"
    )
    return Condition("info", PLANT, True, detail)


def check(spec: ScenarioSpec, margins: bool | None = None) -> CheckReport:
    """Evaluate every condition of the paper for a parsed scenario file.

    ``margins``: None computes the robustness margins when their work is within
    :data:`MARGIN_WORK` (the report says when it is not), True always, False never.
    """
    n = spec.n_drones
    min_re_H = spec.graph.min_re_eig_H
    eig_S0 = np.linalg.eigvals(spec.S0)
    max_re_S0 = float(eig_S0.real.max())
    if abs(max_re_S0) <= decay_floor(eig_S0):
        max_re_S0 = 0.0
    modes, decaying = _leader_modes(spec, eig_S0)
    conditions = [_assumption_1(spec, min_re_H), modes]
    alpha0 = _alpha0(spec, decaying)
    phi = None if alpha0 is None else int(alpha0.shape[0])
    q = int(spec.S0.shape[0])
    if alpha0 is not None:
        conditions.append(_minimal_polynomial_note(spec, alpha0, decaying))
    ranks, sv = gamma_ranks(spec.Gamma_nom)
    conditions.append(_rank_condition(spec, sv))
    conditions += _lemma_1(spec, max_re_S0, min_re_H)
    conditions.append(_kappa_note(spec))
    rows, not_hurwitz, unevaluated, margins_note = _drone_rows(spec, alpha0, ranks, margins)
    conditions.append(_closed_loop(rows, not_hurwitz, unevaluated, n))
    conditions.append(_spacing(spec))
    conditions += [Condition(*c) for c in filter_conditions(spec)]
    conditions.append(_plant(spec))
    if spec.network is not None:
        conditions += _network(spec, spec.network, phi, alpha0)
    return CheckReport(
        name=spec.name,
        source=spec.source,
        n_drones=n,
        q=q,
        phi=phi,
        alpha0=None if alpha0 is None else [float(a) for a in alpha0],
        eig_S0=[complex(z) for z in eig_S0],
        min_re_eig_H=min_re_H,
        conditions=conditions,
        drones=rows,
        numbers_per_message=None if phi is None else phi + 3,
        full_information_numbers=q * q + 3 * q + q,
        margins_note=margins_note,
    )
