"""The safety filter inside the sampled engine: what it changes each tick, over threads,
and what a run records of it (per sample, per drone, the run's figures)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from ..gains import GainSolver
from ..kernels.safety_condition import condition_range
from ..plants.command_limit import vehicle_reach
from ..safety import FALLBACK, KEPT, BarrierParams, SafetyFilter
from ..safety.conditioning import condition_model
from ..safety.estimate import ModelEstimate
from ..scenario.model import Scenario
from .sensing import StateLinks
from .threads import over_ranges, ranges, thread_count


def barrier_params(scenario: Scenario) -> BarrierParams:
    """The scenario's ``[safety]`` filter resolved against its radius, limits, nominal
    model and controller period."""
    spec = scenario.safety.filter
    assert spec is not None
    act = scenario.actuation
    return BarrierParams.resolve(
        spec, scenario.safety.radius, scenario.plant.E_nom, scenario.plant.Gamma_nom,
        act.u_max, act.kind == "norm", 1.0 / scenario.simulation.rate_hz,
        vehicle_reach(scenario.vehicle),
    )  # fmt: skip


def linked_limit(prm: BarrierParams) -> BarrierParams:
    """``prm`` for drones that hear each other over links: every drone's command is kept
    within what the others assume of it, ``|Gamma_nom u| <= neighbour_accel`` (a norm
    limit where it had none; an axis limit of a third of it, by the norm, where it had
    one), besides its own limit."""
    gain = np.linalg.norm(prm.G_nom, ord=2, axis=(1, 2))
    cap = prm.neighbour_accel / np.where(gain > 0.0, gain, 1.0)
    if not prm.norm_limit:
        cap = cap / np.sqrt(3.0)
    norm = prm.norm_limit or not np.isfinite(prm.u_max).any()
    return replace(prm, u_max=np.ascontiguousarray(np.minimum(prm.u_max, cap)), norm_limit=norm)


class SafetyRecord:
    """The run's :class:`~formflight.safety.SafetyFilter` (the gains' backend: compiled
    unless ``riccati = "reference"``) and its tallies."""

    def __init__(self, scenario: Scenario, gains: GainSolver, dt: float) -> None:
        compiled = gains.pick(lambda g: False, lambda g: True)
        prm = barrier_params(scenario)
        spec = scenario.safety.filter
        linked = spec is not None and spec.neighbours == "links"
        if linked:
            prm = linked_limit(prm)
        self.filter = SafetyFilter(prm, compiled=compiled)
        n = scenario.n_drones
        self.dt = dt
        self.threads = thread_count()
        self.parts = ranges(n, self.threads)
        self.peak = np.zeros(n)  # since the last sample
        self.active = np.zeros(n, dtype=np.int64)
        self.fell = np.zeros(n, dtype=np.int64)  # infeasible ticks since the last sample
        self.ticks = 0
        self.active_total = np.zeros(n, dtype=np.int64)  # over the run
        self.fallbacks = np.zeros(n, dtype=np.int64)
        self.any_active_ticks = 0
        self.largest = 0.0
        self.first_fallback: tuple[float, int] | None = None  # (t, drone)
        #: each drone's velocity and applied command at the last tick (its fitted model)
        self.v_before: np.ndarray | None = None
        self.u_before = np.zeros((n, 3))
        prm = self.filter.params
        self.estimate = ModelEstimate(prm.E_nom, prm.G_nom, dt, compiled, self._over)
        self.actuation = scenario.actuation
        #: a vehicle's acceleration follows its command through its attitude loop (a lag
        #: of a tenth of a second): a static fit learns a vanishing input gain from it, so
        #: vehicles keep their nominal model (plants.nominal_model)
        self.fitted = scenario.vehicle is None
        #: neighbours = "links": their states come over the [network] links
        self.links = StateLinks(scenario, prm) if linked else None
        self.k = 0  # the tick
        self.compiled = compiled
        #: the law's internal model conditioned while filtered (safety.conditioning)
        self.conditioned = spec is not None and spec.conditioning == "back_calculation"

    def _over(self, work: Callable[[int, int], None], n: int) -> None:
        over_ranges(work, self.parts, self.threads)

    def apply(
        self, p: np.ndarray, v: np.ndarray, u: np.ndarray, t: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(u_applied (N, 3), filtered (N,) bool)`` at the tick at ``t`` s."""
        if self.v_before is not None and self.fitted:
            self.estimate.update(v, self.v_before, self.u_before)
        received = None
        if self.links is not None:
            start, nbr = self.filter.candidates(np.ascontiguousarray(p, dtype=float))
            received = self.links.update(self.k, p, v, start, nbr)
        self.k += 1
        # (compiled: only the models the filter reads, the rest keep the law's command)
        need = self.filter.needs(p, received is not None, self._over) if self.compiled else None
        out = self.filter.apply(p, v, u, self.estimate.model(need), self._over, received)
        self.v_before = v.copy()
        self.u_before = self.actuation.saturate(out.u)[0]  # what the plant applies
        filtered = out.status != KEPT
        fell = out.status == FALLBACK
        np.maximum(self.peak, out.change, out=self.peak)
        self.active += filtered
        self.active_total += filtered
        self.ticks += 1
        if filtered.any():
            self.any_active_ticks += 1
            self.largest = max(self.largest, float(out.change.max()))
        if fell.any():
            self.fallbacks += fell
            self.fell += fell
            if self.first_fallback is None:
                self.first_fallback = (t, int(np.flatnonzero(fell)[0]) + 1)
        return out.u, filtered

    def condition(
        self, z: np.ndarray, K: np.ndarray, law: np.ndarray, applied: np.ndarray,
        which: np.ndarray,
    ) -> None:  # fmt: skip
        """With ``conditioning = "back_calculation"``, condition the internal models ``z``
        (N, 3, phi+1) in place after the tick's integration: the drones in ``which`` (N,)
        bool whose ``applied`` command (N, 3) m/s^2 the filter held back from the law's
        ``law`` (:func:`~formflight.safety.conditioning.condition_model`; compiled over
        the threads' ranges, bit for bit as one range); otherwise nothing."""
        if not self.conditioned or not which.any():
            return
        gap = applied - law
        if not self.compiled:
            condition_model(z, K, gap, which, law)
            return
        kc, gc, lc = (np.ascontiguousarray(x, dtype=float) for x in (K, gap, law))
        wc = np.ascontiguousarray(which, dtype=np.bool_)
        assert z.flags.c_contiguous
        self._over(lambda lo, hi: condition_range(z, kc, gc, wc, lc, lo, hi), z.shape[0])

    def sample(self) -> dict[str, np.ndarray]:
        """This sample's ``results.dataset.FILTER_VARIABLES``; the tallies start again."""
        out = {
            "filter_change": self.peak.copy(),
            "filter_active": self.active / max(self.ticks, 1),
            "filter_infeasible": self.fell.copy(),
        }
        self.peak[:] = 0.0
        self.active[:] = 0
        self.fell[:] = 0
        self.ticks = 0
        return out

    def results(self, duration: float) -> tuple[dict[str, tuple], dict[str, object]]:
        """Per-drone variables and the run's attributes."""
        steps = max(round(duration / self.dt), 1)
        extra: dict[str, tuple] = {
            "filter_time": (
                ("drone",),
                self.active_total / steps,
                {"long_name": "share of the time the safety filter changed the command",
                 "units": "1"},
            ),
            "filter_fallbacks": (
                ("drone",),
                self.fallbacks.copy(),
                {"long_name": "controller ticks on which no command kept every barrier "
                 "(the drone braked)", "units": "1"},
            ),
        }  # fmt: skip
        prm = self.filter.params
        attrs: dict[str, object] = {
            "filter": "barrier",
            "filter_active_s": self.any_active_ticks * self.dt,
            "filter_max_change": self.largest,
            "filter_infeasible_ticks": int(self.fallbacks.sum()),
            "filter_braking": prm.braking,
            "filter_sensing_radius": prm.sensing,
        }
        if self.links is not None:
            attrs.update(self.links.attrs())
        if self.fitted:  # (a vehicle's filter predicts with its nominal model)
            attrs["filter_model_error"] = self.estimate.largest_miss
        if self.first_fallback is not None:
            attrs["filter_first_infeasible"] = (
                f"drone {self.first_fallback[1]} at t = {self.first_fallback[0]:.3f} s"
            )
        return extra, attrs
