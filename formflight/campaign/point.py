"""One point of a campaign: build its scenario, simulate it, reduce the run to figures.

This is what a worker runs. The figures come from the same code as ``formflight run``'s
summary (:func:`~formflight.results.metrics.summarize`,
:func:`~formflight.results.metrics.tail_error`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from distributed.diagnostics.plugin import WorkerPlugin

from ..engines import simulate
from ..errors import RiccatiError, ScenarioError, SimulationError
from ..results.metrics import summarize, tail_error
from ..results.output import dataset_bytes
from ..scenario import ScenarioSpec, parse_document
from ..scenario.checks import check
from ..scenario.files import bundled

#: the figures of a point, in the order of the result dataset; name -> (units, description)
FIGURES: dict[str, tuple[str, str]] = {
    "peak_error": ("m", "max over t and i of |e_i(t)|"),
    "tail_error": ("m", "RMS of max_i |e_i| over the last fifth of the run"),
    "final_error": ("m", "max_i |e_i(T)|"),
    "settling_time": ("s", "first t after which max_i |e_i| stays below 0.1 m (nan: never)"),
    "min_separation": ("m", "smallest distance between two drones"),
    "saturation": ("1", "largest share of the time a drone spent at a limit (nan: no limits)"),
    "messages_per_s": ("1/s", "messages sent per second per drone (nan: no network model)"),
    "delivered_per_s": (
        "1/s",
        "messages delivered per second per drone: those sent times the share that arrived "
        "(nan: no network model)",
    ),
    "filter_active": (
        "s",
        "time during which the safety filter changed some drone's command (nan: no filter)",
    ),
    "filter_infeasible": (
        "1",
        "drone-ticks on which no command kept every barrier and the drone braked (nan: no filter)",
    ),
    "margin": (
        "1",
        "smallest robustness margin of formflight check over the drones: the loop at alpha_0 "
        "stays Hurwitz with t*dE_i, t*dGamma_i for all t up to it (the true plant is t = 1; "
        "inf: no uncertainty; nan: not computed)",
    ),
    "check_status": (
        "1",
        "formflight check's status: 0 every condition of the paper holds (convergence "
        "guaranteed), 1 a sufficient condition fails",
    ),
}
#: the figures a point has before it is flown (from ``formflight check``)
CHECK_FIGURES = ("margin", "check_status")
OK, FAILED, CRASHED = 0, 1, 2
#: ok: flown; failed: the flight or its scenario failed (numerically, or a value the
#: campaign's spot check let through), a result of the point; crashed: the point raised
#: something else or killed its worker (Dask's ``allowed-failures`` times): a fault
STATUS_NAMES = ("ok", "failed", "crashed")


def figures_of(ds: Any) -> dict[str, float]:
    """The figures of a result dataset."""
    s = summarize(ds)
    return {
        "peak_error": s.peak_error,
        "tail_error": tail_error(ds),
        "final_error": s.final_error,
        "settling_time": s.settling_time,
        "min_separation": s.closest.distance,
        "saturation": s.saturation,
        "messages_per_s": s.messages_per_s,
        "delivered_per_s": s.messages_per_s * s.delivered,
        "filter_active": s.filter_active,
        "filter_infeasible": s.filter_infeasible,
    }


def check_figures(spec: ScenarioSpec) -> dict[str, float]:
    """``margin`` and ``check_status`` of a point (:data:`FIGURES`), from
    :func:`~formflight.scenario.checks.check` with its default work bound."""
    report = check(spec)
    margins = [r.margin for r in report.drones]
    known = [m for m in margins if m is not None]
    margin = float(min(known, default=math.inf)) if len(known) == len(margins) else math.nan
    return {"margin": margin, "check_status": float(report.status)}


_NUMERICAL = (SimulationError, RiccatiError, np.linalg.LinAlgError, ArithmeticError)


def failed_record(status: str, reason: str) -> dict[str, Any]:
    """The record of a point that has no figures: ``status`` (:data:`STATUS_NAMES`) and
    why."""
    record: dict[str, Any] = dict.fromkeys(FIGURES, math.nan)
    record.update(status=status, reason=reason)
    return record


def _reason(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def run_point(
    doc: dict[str, Any],
    source: str | None,
    name: str,
    keep_run: bool,
    files: dict[str, bytes] | None = None,
) -> tuple[dict[str, Any], bytes | None]:
    """Check and simulate ``doc`` (its files from ``files``, name -> bytes, never from
    the worker's disk); its record (figures, status, reason) and, with ``keep_run``, the
    run's dataset as netCDF bytes. Nothing a point does is raised: a numerical failure
    or a refused value is ``failed``, anything else ``crashed``, each with its reason."""
    try:
        with bundled(files or {}):
            spec = parse_document(doc, source, name)
            scenario = spec.scenario()
    except ScenarioError as exc:
        return failed_record("failed", _reason(exc)), None
    except Exception as exc:  # a fault of the point, not of the campaign: recorded
        return failed_record("crashed", _reason(exc)), None
    record: dict[str, Any] = dict.fromkeys(FIGURES, math.nan)
    try:
        record.update(check_figures(spec))
    except _NUMERICAL:
        pass  # the conditions could not be evaluated: nan, and the flight still runs
    except Exception as exc:
        return failed_record("crashed", f"formflight check: {_reason(exc)}"), None
    try:
        ds = simulate(scenario)
        record.update(figures_of(ds), status="ok", reason="")
        return record, (netcdf_bytes(ds) if keep_run else None)
    except _NUMERICAL as exc:
        record.update(status="failed", reason=_reason(exc))
    except Exception as exc:
        record.update(status="crashed", reason=_reason(exc))
    return record, None


@contextmanager
def no_dask_locks() -> Iterator[None]:
    """xarray writes netCDF with a ``distributed`` lock named by its target whenever a
    Dask client is current (in a worker, or beside the user's client), which fails for an
    in-memory target; the results here are in memory, so no lock is needed."""
    import dask

    with dask.config.set(scheduler="synchronous"):
        yield


def netcdf_bytes(ds: Any) -> bytes:
    """``ds`` as netCDF (h5netcdf), in memory, as every result file is stored."""
    with no_dask_locks():
        return dataset_bytes(ds)


class WarmUp(WorkerPlugin):
    """A Dask worker plugin: compile (or load from numba's cache) the kernels once per
    worker, when it joins, instead of in its first point; and keep the worker's runs on one
    thread (``FORMFLIGHT_THREADS=1`` unless the worker's environment says otherwise)."""

    name = "formflight-warm-up"

    def setup(self, worker: Any) -> None:
        import os

        from ..engines import warm_up
        from ..engines.threads import THREADS_ENV

        # a worker is one process of one thread among others on its machine: its runs
        # take one thread each (engines.threads), not every CPU
        os.environ.setdefault(THREADS_ENV, "1")
        warm_up()
