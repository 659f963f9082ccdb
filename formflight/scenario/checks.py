"""``formflight check``: every condition of the paper, with the numbers, without simulating.

Conditions come in two grades:

* **standing assumptions** of the problem (a spanning tree rooted at the leader, no
  decaying leader modes, ``rank(Gamma_i^o) = 3``): a file that violates one is invalid
  (exit status 2) and ``formflight run`` refuses it;
* **sufficient conditions** of the paper's results (Lemma 1's gain bounds, the closed loop
  at ``alpha_0`` Hurwitz with the TRUE plant for every drone): when one fails the file is
  still valid and a run is possible, but the paper no longer guarantees convergence
  (exit status 1; ``formflight run`` warns).

The conditions are here; the report's data in :mod:`.check_data`, the per-drone closed
loops and margins in :mod:`.loop_checks`, the ``[network]`` table's in
:mod:`.network_checks` and the safety filter's in :mod:`.safety_checks`.
"""

from __future__ import annotations

import numpy as np

from ..core.assumptions import decay_floor, gamma_ranks
from ..core.leader import checked_minimal_polynomial
from ..core.leader_spec import signal_degree
from ..core.separation import closest_pairs
from ..errors import FormflightError
from ..plants import CommandLimit, max_acceleration
from .check_data import CheckReport as CheckReport
from .check_data import Condition as Condition
from .check_data import DroneRow as DroneRow
from .check_data import Grade as Grade
from .check_data import drones_text, modes_text, poly_text
from .loop_checks import MARGIN_CAP as MARGIN_CAP
from .loop_checks import MARGIN_WORK as MARGIN_WORK
from .loop_checks import closed_loop, drone_rows
from .loop_checks import margin_work as margin_work
from .loop_checks import robustness_margin as robustness_margin
from .loop_checks import robustness_margins as robustness_margins
from .network_checks import DELAY_MARGIN as DELAY_MARGIN
from .network_checks import network_conditions
from .safety_checks import filter_conditions
from .show_checks import show_conditions
from .spec import ScenarioSpec

_ASSUMPTION_1 = "Assumption 1: spanning tree rooted at the leader"
_LEMMA_1 = (
    "Lemma 1: mu_alpha > max Re eig(S0) / min Re eig(H)",
    "Lemma 1: mu_zeta > 1 / min Re eig(H)",
)


def _assumption_1(spec: ScenarioSpec, min_re_H: float) -> Condition:
    n = spec.n_drones
    unreachable = spec.unreachable()
    if unreachable:
        return Condition(
            "standing",
            _ASSUMPTION_1,
            False,
            f"{drones_text(unreachable, n)} "
            f"cannot be reached from node 0 (min Re eig(H) = {min_re_H:.4g})",
            unreachable,
        )
    hearing = [int(i) + 1 for i in np.flatnonzero(spec.graph.leader_weights)]
    return Condition(
        "standing",
        _ASSUMPTION_1,
        True,
        f"all {n} drones reachable from node 0 (leader heard by "
        f"{drones_text(hearing, n)}); "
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
        + f"eig(S0) = {modes_text(eig_S0)}",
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
        f"{poly_text(alpha0)} (phi = {phi}, q = {q} states), alpha_0 = "
        f"({', '.join(f'{a:.6g}' for a in alpha0)}){note}",
    )


def _rank_condition(spec: ScenarioSpec, sv: np.ndarray) -> Condition:
    deficient = spec.rank_deficient()
    return Condition(
        "standing",
        "rank(Gamma_i^o) = 3 for every drone",
        not deficient,
        (f"rank < 3 for {drones_text(deficient, spec.n_drones)}; " if deficient else "")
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
            f"{bound_a:.4g}" + (f"; fails for {drones_text(bad_a, n)}" if bad_a else ""),
            bad_a,
        ),
        Condition(
            "sufficient",
            _LEMMA_1[1],
            not bad_z,
            f"min mu_zeta = {spec.mu_zeta.min():.4g} vs 1 / {min_re_H:.4g} = {bound_z:.4g}"
            + (f"; fails for {drones_text(bad_z, n)}" if bad_z else ""),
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
        else f"kappa < 1/2 for {drones_text(kappa_low, spec.n_drones)}; see the nominal column",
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


def check(spec: ScenarioSpec, margins: bool | None = None, threads: int = 1) -> CheckReport:
    """Evaluate every condition of the paper for a parsed scenario file.

    ``margins``: None computes the robustness margins when their work is within
    :data:`MARGIN_WORK` (the report says when it is not), True always, False never.
    ``threads``: the per-drone gains and closed loops over that many threads (the
    command line gives :func:`engines.threads.thread_count`; the numbers do not depend
    on it).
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
    rows, not_hurwitz, unevaluated, margins_note = drone_rows(spec, alpha0, ranks, margins, threads)
    conditions.append(closed_loop(rows, not_hurwitz, unevaluated, n))
    conditions.append(_spacing(spec))
    conditions += [Condition(*c) for c in filter_conditions(spec)]
    conditions += [Condition(*c) for c in show_conditions(spec)]
    conditions.append(_plant(spec))
    if spec.network is not None:
        conditions += network_conditions(spec, spec.network, phi, alpha0)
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
