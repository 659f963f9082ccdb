"""The plain-text report of ``formflight check`` (:func:`format_report`)."""

from __future__ import annotations

import math

from ..tables import format_table
from .checks import MARGIN_CAP, CheckReport, DroneRow

_COLUMNS = (
    ("drone", ">5"),
    ("hears (drones)", "<14"),
    ("a_i0", ">5.3g"),
    ("rank", ">4"),
    ("mu_alpha", ">9.4g"),
    ("mu_zeta", ">8.4g"),
    ("kappa", ">6.4g"),
    ("maxRe nom", ">10"),
    ("maxRe true", ">10"),
    ("margin", ">8"),
)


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


def _drone_table(drones: list[DroneRow], max_rows: int) -> str:
    """The per-drone table; the middle rows are left out beyond ``max_rows`` drones, and a
    drone whose true loop is not Hurwitz is flagged with ``<``."""
    cut = len(drones) > max_rows
    shown = drones[: max_rows // 2] + drones[-max_rows // 2 :] if cut else drones
    cells = []
    for r in shown:
        hears = ",".join(map(str, r.in_neighbours)) or "-"
        if len(hears) > 14:
            hears = hears[:11] + "..."
        cells.append(
            (
                r.drone,
                hears,
                r.leader_weight,
                r.rank_gamma,
                r.mu_alpha,
                r.mu_zeta,
                r.kappa,
                _re_text(r.max_re_nominal),
                _re_text(r.max_re_true),
                _margin_text(r.margin),
            )
        )
    lines = format_table(_COLUMNS, cells, indent="  ").split("\n")
    for k, r in enumerate(shown):
        if r.max_re_true is not None and r.max_re_true >= 0:
            lines[2 + k] += " <"
    if cut:
        lines.insert(2 + max_rows // 2, f"  ... {len(drones) - max_rows} more drones ...")
    return "\n".join(lines)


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
                lines += [f"         {part}" for part in c.detail.split("\n")]
    lines += [
        "",
        "Per drone: max Re eig of the closed loop at alpha_0 with the nominal and the true",
        "plant; margin = the largest s such that it stays Hurwitz with t*dE_i, t*dGamma_i for",
        f"every 0 <= t <= s (the true plant is s = 1; capped at {MARGIN_CAP:g})",
    ]
    if report.margins_note:
        lines.append(f"(margins {report.margins_note})")
    lines.append(_drone_table(report.drones, max_rows))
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
