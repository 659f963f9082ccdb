"""The data of a ``formflight check`` report (its conditions, its per-drone rows) and the
words it names drones, modes and polynomials with."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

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


def poly_text(alpha: np.ndarray) -> str:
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


def modes_text(eig: np.ndarray) -> str:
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


def drones_text(drones: list[int], n: int) -> str:
    if len(drones) == n and n > 1:
        return f"every drone ({n})"
    word = "drone" if len(drones) == 1 else "drones"
    if len(drones) > 12:
        return f"{word} {', '.join(map(str, drones[:10]))}, ... ({len(drones)} drones)"
    return f"{word} {', '.join(map(str, drones))}"
