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

from ..core.controller import closed_loop_matrix
from ..core.leader import DECAY_TOL, minimal_polynomial
from ..errors import FormflightError
from ..gains import GainSolver
from .files import ScenarioSpec

#: Largest uncertainty scaling the margin search tries.
MARGIN_CAP = 1e3
#: Number of geometric scan points between 1e-3 and the cap.
MARGIN_SCAN = 160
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


def _is_hurwitz(M: np.ndarray) -> tuple[bool, float]:
    eig = np.linalg.eigvals(M)
    top = float(eig.real.max())
    return top < -HURWITZ_TOL * max(1.0, float(np.abs(M).max())), top


def _hurwitz_batch(Ms: np.ndarray) -> np.ndarray:
    eig = np.linalg.eigvals(Ms)
    scale = np.maximum(1.0, np.abs(Ms).max(axis=(-2, -1)))
    return np.asarray(eig.real.max(axis=-1) < -HURWITZ_TOL * scale)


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
    failure is found up to ``cap``.
    """

    def ok(ts: np.ndarray) -> np.ndarray:
        E = E_nom + ts[:, None, None] * dE
        G = Gamma_nom + ts[:, None, None] * dGamma
        return _hurwitz_batch(closed_loop_matrix(K, alpha0, E, G))

    if not ok(np.zeros(1))[0]:
        return 0.0
    if not (np.any(dE) or np.any(dGamma)):
        return math.inf
    ts = np.concatenate([np.geomspace(1e-3, cap, scan), [1.0]])
    ts.sort()
    good = ok(ts)
    if good.all():
        return cap
    k = int(np.argmin(good))
    lo, hi = (ts[k - 1] if k else 0.0), ts[k]
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if ok(np.array([mid]))[0]:
            lo = mid
        else:
            hi = mid
    return float(lo)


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


def check(spec: ScenarioSpec, margins: bool = True) -> CheckReport:
    """Evaluate every condition of the paper for a parsed scenario file."""
    n = spec.n_drones
    A = spec.adjacency
    conditions: list[Condition] = []

    # -- Assumption 1 -----------------------------------------------------------------------
    unreachable = spec.unreachable()
    Ad = A[1:, 1:]
    H = np.diag(Ad.sum(axis=1)) - Ad + np.diag(A[1:, 0])
    min_re_H = float(np.linalg.eigvals(H).real.min())
    if unreachable:
        conditions.append(
            Condition(
                "standing",
                "Assumption 1: spanning tree rooted at the leader",
                False,
                f"{_drones_text(unreachable, n)} "
                f"cannot be reached from node 0 (min Re eig(H) = {min_re_H:.4g})",
                unreachable,
            )
        )
    else:
        hearing = [int(i) + 1 for i in np.flatnonzero(A[1:, 0])]
        conditions.append(
            Condition(
                "standing",
                "Assumption 1: spanning tree rooted at the leader",
                True,
                f"all {n} drones reachable from node 0 (leader heard by "
                f"{_drones_text(hearing, n)}); "
                f"min Re eig(H) = {min_re_H:.4g}",
            )
        )

    # -- the leader -------------------------------------------------------------------------
    eig_S0 = np.linalg.eigvals(spec.S0)
    scale = max(1.0, float(np.abs(eig_S0).max(initial=0.0)))
    max_re_S0 = float(eig_S0.real.max())
    if abs(max_re_S0) <= DECAY_TOL * scale:
        max_re_S0 = 0.0
    decaying = spec.decaying_modes()
    conditions.append(
        Condition(
            "standing",
            "leader modes: every eigenvalue of S0 has Re >= 0",
            not decaying.size,
            (f"decaying modes {', '.join(f'{z:.4g}' for z in decaying)}; " if decaying.size else "")
            + f"eig(S0) = {_modes_text(eig_S0)}",
        )
    )
    alpha0: np.ndarray | None
    try:
        alpha0 = spec.leader().alpha0 if not decaying.size else minimal_polynomial(spec.S0)
    except FormflightError:
        alpha0 = None
    phi = None if alpha0 is None else int(alpha0.shape[0])
    q = int(spec.S0.shape[0])
    if alpha0 is not None:
        from ..core.leader_spec import signal_degree

        note = ""
        sig = signal_degree(spec.leader()) if not decaying.size else phi
        if sig is not None and phi is not None and 0 < sig < phi:
            note = (
                f"; the path itself needs only degree {sig}: a smaller S0 would send "
                f"{phi - sig} fewer numbers per message"
            )
        conditions.append(
            Condition(
                "info",
                "leader minimal polynomial",
                True,
                f"{_poly_text(alpha0)} (phi = {phi}, q = {q} states), alpha_0 = "
                f"({', '.join(f'{a:.6g}' for a in alpha0)}){note}",
            )
        )

    # -- rank(Gamma_i^o) --------------------------------------------------------------------
    sv = np.linalg.svd(spec.Gamma_nom, compute_uv=False)
    ranks = [int(np.sum(s > 1e-9 * max(s[0], 1e-300))) for s in sv]
    deficient = spec.rank_deficient()
    conditions.append(
        Condition(
            "standing",
            "rank(Gamma_i^o) = 3 for every drone",
            not deficient,
            (f"rank < 3 for {_drones_text(deficient, n)}; " if deficient else "")
            + f"smallest singular value {sv[:, -1].min():.4g} "
            f"(drone {int(sv[:, -1].argmin()) + 1})",
            deficient,
        )
    )

    # -- Lemma 1 ----------------------------------------------------------------------------
    if min_re_H > 1e-12:
        bound_a = max_re_S0 / min_re_H
        bound_z = 1.0 / min_re_H
        bad_a = [i + 1 for i in range(n) if not spec.mu_alpha[i] > bound_a]
        bad_z = [i + 1 for i in range(n) if not spec.mu_zeta[i] > bound_z]
        conditions.append(
            Condition(
                "sufficient",
                "Lemma 1: mu_alpha > max Re eig(S0) / min Re eig(H)",
                not bad_a,
                f"min mu_alpha = {spec.mu_alpha.min():.4g} vs {max_re_S0:.4g} / {min_re_H:.4g} = "
                f"{bound_a:.4g}" + (f"; fails for {_drones_text(bad_a, n)}" if bad_a else ""),
                bad_a,
            )
        )
        conditions.append(
            Condition(
                "sufficient",
                "Lemma 1: mu_zeta > 1 / min Re eig(H)",
                not bad_z,
                f"min mu_zeta = {spec.mu_zeta.min():.4g} vs 1 / {min_re_H:.4g} = {bound_z:.4g}"
                + (f"; fails for {_drones_text(bad_z, n)}" if bad_z else ""),
                bad_z,
            )
        )
    else:
        for name in (
            "Lemma 1: mu_alpha > max Re eig(S0) / min Re eig(H)",
            "Lemma 1: mu_zeta > 1 / min Re eig(H)",
        ):
            conditions.append(
                Condition(
                    "sufficient",
                    name,
                    None,
                    f"not evaluated: min Re eig(H) = {min_re_H:.4g} (Assumption 1 fails)",
                )
            )

    # -- closed loop per drone --------------------------------------------------------------
    kappa_low = [i + 1 for i in range(n) if spec.kappa[i] < 0.5]
    conditions.append(
        Condition(
            "info",
            "kappa_i >= 1/2 (nominal closed loop Hurwitz by the paper's Lemma 2.12)",
            not kappa_low,
            "holds for every drone"
            if not kappa_low
            else f"kappa < 1/2 for {_drones_text(kappa_low, n)}; see the nominal column",
            kappa_low,
        )
    )
    E_true = spec.E_nom + spec.dE
    G_true = spec.Gamma_nom + spec.dGamma
    rows: list[DroneRow] = []
    not_hurwitz: list[int] = []
    unevaluated: list[int] = []
    for i in range(n):
        max_nom = max_true = margin = None
        if alpha0 is not None and (i + 1) not in deficient:
            try:
                _, K = GainSolver(spec.E_nom[i], spec.Gamma_nom[i], spec.kappa[i], "fast")(alpha0)
                _, max_nom = _is_hurwitz(
                    closed_loop_matrix(K, alpha0, spec.E_nom[i], spec.Gamma_nom[i])
                )
                ok_true, max_true = _is_hurwitz(closed_loop_matrix(K, alpha0, E_true[i], G_true[i]))
                if not ok_true:
                    not_hurwitz.append(i + 1)
                if margins:
                    margin = robustness_margin(
                        K, alpha0, spec.E_nom[i], spec.Gamma_nom[i], spec.dE[i], spec.dGamma[i]
                    )
            except (FormflightError, np.linalg.LinAlgError, ArithmeticError, ValueError):
                unevaluated.append(i + 1)
        else:
            unevaluated.append(i + 1)
        nbrs = [int(j) for j in np.flatnonzero(A[i + 1, 1:]) + 1]
        rows.append(
            DroneRow(
                i + 1,
                nbrs,
                float(A[i + 1, 0]),
                ranks[i],
                float(spec.mu_alpha[i]),
                float(spec.mu_zeta[i]),
                float(spec.kappa[i]),
                max_nom,
                max_true,
                margin,
            )
        )
    name = "closed loop at alpha_0 Hurwitz with the true E_i, Gamma_i"
    if unevaluated:
        conditions.append(
            Condition(
                "sufficient",
                name,
                None if not not_hurwitz else False,
                f"not evaluated for {_drones_text(unevaluated, n)}"
                + (f"; not Hurwitz for {_drones_text(not_hurwitz, n)}" if not_hurwitz else ""),
                not_hurwitz + unevaluated,
            )
        )
    else:
        worst = max(rows, key=lambda r: r.max_re_true or -math.inf)
        conditions.append(
            Condition(
                "sufficient",
                name,
                not not_hurwitz,
                (
                    f"NOT Hurwitz for {_drones_text(not_hurwitz, n)}; "
                    if not_hurwitz
                    else f"Hurwitz for all {n} drones; "
                )
                + f"largest Re eig {worst.max_re_true:.4g} (drone {worst.drone})",
                not_hurwitz,
            )
        )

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
    )


# ---------------------------------------------------------------------------------------


def _mark(ok: bool | None) -> str:
    return {True: "ok  ", False: "FAIL", None: "n/a "}[ok]


def _margin_text(m: float | None) -> str:
    if m is None:
        return "-"
    if math.isinf(m):
        return "no unc."
    if m >= MARGIN_CAP:
        return f">={MARGIN_CAP:g}"
    return f"{m:.4g}"


def _re_text(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"


def format_report(report: CheckReport, max_rows: int = 60) -> str:
    """The report as plain text."""
    where = f" ({report.source})" if report.source else ""
    lines = [
        f"check {report.name}{where}: {report.n_drones} drones, phi = {report.phi}, q = {report.q}",
        "",
        "Standing assumptions (a violation makes the file invalid: exit 2)",
    ]
    for grade, title in (
        ("standing", None),
        (
            "sufficient",
            "Sufficient conditions of the paper (a failure: exit 1; a run is still possible)",
        ),
        ("info", "Notes"),
    ):
        if title:
            lines += ["", title]
        for c in report.conditions:
            if c.grade == grade:
                mark = _mark(c.ok) if grade != "info" else ("    " if c.ok else "note")
                lines.append(f"  [{mark}] {c.name}")
                lines.append(f"         {c.detail}")
    lines += [
        "",
        "Per drone: max Re eig of the closed loop at alpha_0 with the nominal and the true",
        "plant; margin = the largest s such that it stays Hurwitz with t*dE_i, t*dGamma_i for",
        f"every 0 <= t <= s (the true plant is s = 1; capped at {MARGIN_CAP:g})",
    ]
    head = (
        f"  {'drone':>5} {'hears (drones)':<14} {'a_i0':>5} {'rank':>4} {'mu_alpha':>9} "
        f"{'mu_zeta':>8} {'kappa':>6} {'maxRe nom':>10} {'maxRe true':>10} {'margin':>8}"
    )
    lines += [head, "  " + "-" * (len(head) - 2)]
    shown = (
        report.drones
        if len(report.drones) <= max_rows
        else (report.drones[: max_rows // 2] + report.drones[-max_rows // 2 :])
    )
    for k, r in enumerate(shown):
        if len(report.drones) > max_rows and k == max_rows // 2:
            lines.append(f"  ... {len(report.drones) - max_rows} more drones ...")
        hears = ",".join(map(str, r.in_neighbours)) or "-"
        if len(hears) > 14:
            hears = hears[:11] + "..."
        flag = " <" if (r.max_re_true is not None and r.max_re_true >= 0) else ""
        lines.append(
            f"  {r.drone:>5} {hears:<14} {r.leader_weight:>5.3g} {r.rank_gamma:>4} "
            f"{r.mu_alpha:>9.4g} {r.mu_zeta:>8.4g} {r.kappa:>6.4g} "
            f"{_re_text(r.max_re_nominal):>10} {_re_text(r.max_re_true):>10} "
            f"{_margin_text(r.margin):>8}{flag}"
        )
    lines += ["", "Communication per message"]
    if report.numbers_per_message is not None:
        lines.append(
            f"  each drone sends phi + 3 = {report.numbers_per_message} numbers (alpha_i and "
            f"phat_i);\n  a full-information adaptive observer would send q^2 + 3q + q = "
            f"{report.full_information_numbers}\n  (estimates of S0, W0 and the leader state)"
        )
    else:
        lines.append("  not evaluated (the leader is invalid)")
    status = report.status
    verdict = {
        0: "all conditions hold (exit 0)",
        1: "valid, but a sufficient condition fails (exit 1): "
        + "; ".join(c.name for c in report.failures("sufficient")),
        2: "INVALID: a standing assumption fails (exit 2): "
        + "; ".join(c.name for c in report.failures("standing")),
    }[status]
    lines += ["", f"Result: {verdict}"]
    return "\n".join(lines)
