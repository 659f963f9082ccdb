"""Summary numbers of a run, computed from the result dataset."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import xarray as xr


@dataclass(frozen=True)
class Summary:
    """Per-run figures; errors in m, times in s."""

    name: str
    peak_error: float  # max over t and i of |e_i(t)|
    final_error: float  # max_i |e_i(T)|
    settling_time: float  # first t after which max_i |e_i| stays below the band (nan: never)
    swing_max: float  # largest swing of an error component past zero after its first crossing
    swing_mean: float  # that swing averaged over all drones and axes
    nfev: int
    wall_time: float

    def as_dict(self) -> dict[str, float | int | str]:
        return asdict(self)


def error_norm(ds: xr.Dataset) -> np.ndarray:
    """``max_i |e_i(t)|``, shape (time,)."""
    return np.asarray(np.linalg.norm(ds["e"].values, axis=-1).max(axis=1))


def settling_time(ds: xr.Dataset, band: float = 0.1) -> float:
    """First sample time after which ``max_i |e_i|`` stays below ``band`` (m); nan if never."""
    en = error_norm(ds)
    outside = np.flatnonzero(en >= band)
    t = ds["time"].values
    if outside.size == 0:
        return float(t[0])
    k = outside[-1] + 1
    return float(t[k]) if k < t.size else float("nan")


def swings(ds: xr.Dataset) -> np.ndarray:
    """Oscillation amplitude per error component, shape (drone, axis), in m.

    The largest ``|e_ia(t)|`` after the component ``e_ia`` first changes sign: how far the
    error swings past zero once it has reached it. An error that decays without crossing
    zero scores 0.
    """
    e = ds["e"].values
    flat = e.reshape(e.shape[0], -1)  # (T, N*3)
    s = np.sign(flat)
    crossed = np.cumsum(np.abs(np.diff(s, axis=0)) > 1, axis=0) > 0  # after a sign flip
    after = np.where(crossed, np.abs(flat[1:]), 0.0)
    return np.asarray(after.max(axis=0, initial=0.0)).reshape(e.shape[1], e.shape[2])


def summarize(ds: xr.Dataset, band: float = 0.1) -> Summary:
    en = error_norm(ds)
    sw = swings(ds)
    return Summary(
        name=str(ds.attrs.get("scenario_name", "")),
        peak_error=float(en.max()),
        final_error=float(en[-1]),
        settling_time=settling_time(ds, band),
        swing_max=float(sw.max(initial=0.0)),
        swing_mean=float(sw.mean()),
        nfev=int(ds.attrs.get("nfev", 0)),
        wall_time=float(ds.attrs.get("wall_time_s", float("nan"))),
    )


def format_table(summaries: list[Summary], band: float = 0.1) -> str:
    """A plain-text table, one row per run."""
    head = (
        f"{'run':<22} {'peak |e| m':>11} {'final |e| m':>12} {f'settle<{band:g}m s':>14} "
        f"{'swing max m':>11} {'swing mean m':>12} {'RHS evals':>10} {'wall s':>8}"
    )
    rows = [head, "-" * len(head)]
    for s in summaries:
        settle = "never" if np.isnan(s.settling_time) else f"{s.settling_time:.2f}"
        rows.append(
            f"{s.name:<22} {s.peak_error:>11.4g} {s.final_error:>12.3e} {settle:>14} "
            f"{s.swing_max:>11.4g} {s.swing_mean:>12.4g} {s.nfev:>10d} {s.wall_time:>8.2f}"
        )
    return "\n".join(rows)
