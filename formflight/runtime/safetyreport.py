"""What the drones' safety filters did, from their tick records, as the sampled engine's
result variables (:class:`formflight.engines.safety.SafetyRecord`): per sample
``filter_change``, ``filter_active``, ``filter_infeasible``; per drone ``filter_time``,
``filter_fallbacks``; the run's ``filter_*`` attributes; and what only a distributed run
has: the ticks a drone braked because its sensed message of the tick was missing
(``filter_sensed_missed``, counted among the infeasible ones too).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr

from ..engines.safety import barrier_params
from ..kernels.safety import FALLBACK, KEPT
from ..scenario.model import Scenario


@dataclass
class FilterLog:
    """The filter's work at ticks ``0 .. n_ticks - 1`` (those the plant applied), N drones.

    ``status`` (n_ticks, N) per tick (``KEPT`` where a drone did not tick: it was down or
    skipped the tick, and the plant held or zeroed its command), ``change`` (n_ticks, N)
    m/s^2, ``missed`` (n_ticks, N) braked for want of its sensed message, ``u_law``
    (n_ticks + 1, N, 3) the law's command (NaN where the drone did not tick), ``model_miss``
    (N,) each drone's fitted model's largest miss, m/s^2.
    """

    status: np.ndarray
    change: np.ndarray
    missed: np.ndarray
    u_law: np.ndarray
    model_miss: np.ndarray
    dt: float  # s

    @classmethod
    def from_records(
        cls, scenario: Scenario, records: dict[int, list[np.ndarray]], n_ticks: int
    ) -> FilterLog:
        """From each drone's tick records (``records[i]``: one array per process lifetime,
        :data:`~.records.SAFETY_FIELDS` among its fields)."""
        n = scenario.n_drones
        status = np.full((n_ticks, n), KEPT, dtype=np.int8)
        change = np.zeros((n_ticks, n))
        missed = np.zeros((n_ticks, n), dtype=bool)
        u_law = np.full((n_ticks + 1, n, 3), np.nan)
        model_miss = np.zeros(n)
        for i, parts in records.items():
            for rec in parts:
                rec = rec[(rec["tick"] >= 0) & (rec["tick"] <= n_ticks)]
                u_law[rec["tick"], i - 1] = rec["u_law"]
                model_miss[i - 1] = max(model_miss[i - 1], float(rec["model_miss"].max(initial=0)))
                rec = rec[rec["tick"] < n_ticks]
                tk = rec["tick"]
                status[tk, i - 1] = rec["filter_status"]
                change[tk, i - 1] = rec["filter_change"]
                missed[tk, i - 1] = rec["filter_missed"]
        return cls(status, change, missed, u_law, model_miss, 1.0 / scenario.simulation.rate_hz)

    def samples(self, sample_ticks: np.ndarray) -> dict[str, np.ndarray]:
        """The per-sample variables (S, N) at the ticks ``sample_ticks`` (S,): each over
        the ticks since the sample before, as the engine tallies them."""
        filtered = self.status != KEPT
        fell = self.status == FALLBACK
        S, n = len(sample_ticks), self.status.shape[1]
        out = {k: np.zeros((S, n)) for k in ("filter_change", "filter_active", "filter_infeasible")}
        prev = 0
        for s, k in enumerate(np.asarray(sample_ticks, dtype=int)):
            if k > prev:
                out["filter_change"][s] = self.change[prev:k].max(axis=0)
                out["filter_active"][s] = filtered[prev:k].sum(axis=0) / (k - prev)
                out["filter_infeasible"][s] = fell[prev:k].sum(axis=0)
            prev = max(prev, int(k))
        return out

    def law_commands(self, applied: np.ndarray, ticks: np.ndarray) -> np.ndarray:
        """``u`` at ``ticks`` as the engine records it: the law's command (before the
        filter); the plant's ``applied`` (T, N, 3) where the drone did not tick."""
        u = self.u_law[ticks]
        return np.where(np.isnan(u), applied[ticks], u)

    def results(
        self, scenario: Scenario, duration: float
    ) -> tuple[dict[str, tuple], dict[str, object]]:
        """The per-drone variables and the run's attributes (those of
        :meth:`~formflight.engines.safety.SafetyRecord.results`, plus the sensing misses)."""
        filtered = self.status != KEPT
        fell = self.status == FALLBACK
        steps = max(round(duration / self.dt), 1)
        fallbacks = fell.sum(axis=0).astype(np.int64)
        extra: dict[str, tuple] = {
            "filter_time": (
                ("drone",),
                filtered.sum(axis=0) / steps,
                {"long_name": "share of the time the safety filter changed the command",
                 "units": "1"},
            ),
            "filter_fallbacks": (
                ("drone",),
                fallbacks,
                {"long_name": "controller ticks on which no command kept every barrier "
                 "(the drone braked)", "units": "1"},
            ),
            "filter_sensed_missed": (
                ("drone",),
                self.missed.sum(axis=0).astype(np.int64),
                {"long_name": "controller ticks on which the drone's state or sensed message "
                 "of the tick had not arrived (it braked: counted in filter_fallbacks)",
                 "units": "1"},
            ),
        }  # fmt: skip
        prm = barrier_params(scenario)
        any_on = filtered.any(axis=1)
        attrs: dict[str, object] = {
            "filter": "barrier",
            "filter_active_s": int(any_on.sum()) * self.dt,
            "filter_max_change": float(self.change[any_on].max(initial=0.0)),
            "filter_infeasible_ticks": int(fallbacks.sum()),
            "filter_braking": prm.braking,
            "filter_sensing_radius": prm.sensing,
        }
        if scenario.vehicle is None:  # (a vehicle's filter predicts with its nominal model)
            attrs["filter_model_error"] = float(self.model_miss.max(initial=0.0))
        rows = np.flatnonzero(fell.any(axis=1))
        if rows.size:
            k = int(rows[0])
            drone = int(np.flatnonzero(fell[k])[0]) + 1
            attrs["filter_first_infeasible"] = f"drone {drone} at t = {k * self.dt:.3f} s"
        attrs["filter_sensed_missed_ticks"] = int(self.missed.sum())
        return extra, attrs


def with_filter(ds: xr.Dataset, flog: FilterLog, scenario: Scenario) -> xr.Dataset:
    """``ds`` with the filter's per-drone variables and attributes."""
    extra, attrs = flog.results(scenario, scenario.simulation.duration)
    ds = ds.assign(extra)
    ds.attrs.update(attrs)
    return ds


def filter_lines(ds: xr.Dataset, engine: xr.Dataset | None = None) -> list[str]:
    """The summary's lines on the filter: what it did, beside the engine's figures."""
    if "filter_time" not in ds:
        return []
    a = ds.attrs

    def figures(x: xr.Dataset) -> str:
        b = x.attrs
        return (
            f"active {b.get('filter_active_s', float('nan')):.2f} s, largest change "
            f"{b.get('filter_max_change', float('nan')):.3g} m/s^2, "
            f"{b.get('filter_infeasible_ticks', 0)} infeasible drone-ticks"
        )

    line = "safety filter (barrier, sensed by the plant process): " + figures(ds)
    if engine is not None and "filter_time" in engine:
        line += f"; engine: {figures(engine)}"
    missed = int(a.get("filter_sensed_missed_ticks", 0))
    out = [line]
    per = ", ".join(
        f"{i + 1}: {int(x)}" for i, x in enumerate(ds["filter_sensed_missed"].values) if x
    )
    out.append(
        f"state or sensed message of the tick missing or late: {missed} drone-ticks (a "
        "drone without it brakes; counted as infeasible)" + (f" -- per drone {per}" if per else "")
    )
    return out
