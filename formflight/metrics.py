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
    oscillation: float  # largest swing of an error component past zero after its first crossing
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


def oscillation_amplitude(ds: xr.Dataset) -> float:
    """Largest ``|e_ia(t)|`` after the component ``e_ia`` first changes sign (m).

    Measures how far the errors swing past zero once they reach it; an error that decays
    without crossing zero contributes nothing.
    """
    e = ds["e"].values.reshape(ds.sizes["time"], -1)  # (T, N*3)
    s = np.sign(e)
    crossed = np.cumsum(np.abs(np.diff(s, axis=0)) > 1, axis=0) > 0  # after a sign flip
    after = np.where(crossed, np.abs(e[1:]), 0.0)
    return float(after.max(initial=0.0))


def summarize(ds: xr.Dataset, band: float = 0.1) -> Summary:
    en = error_norm(ds)
    return Summary(
        name=str(ds.attrs.get("scenario_name", "")),
        peak_error=float(en.max()),
        final_error=float(en[-1]),
        settling_time=settling_time(ds, band),
        oscillation=oscillation_amplitude(ds),
        nfev=int(ds.attrs.get("nfev", 0)),
        wall_time=float(ds.attrs.get("wall_time_s", float("nan"))),
    )


def format_table(summaries: list[Summary], band: float = 0.1) -> str:
    """A plain-text table, one row per run."""
    head = (
        f"{'run':<22} {'peak |e| m':>11} {'final |e| m':>12} {f'settle<{band:g}m s':>14} "
        f"{'oscill. m':>10} {'RHS evals':>10} {'wall s':>8}"
    )
    rows = [head, "-" * len(head)]
    for s in summaries:
        settle = "never" if np.isnan(s.settling_time) else f"{s.settling_time:.2f}"
        rows.append(
            f"{s.name:<22} {s.peak_error:>11.4g} {s.final_error:>12.3e} {settle:>14} "
            f"{s.oscillation:>10.4g} {s.nfev:>10d} {s.wall_time:>8.2f}"
        )
    return "\n".join(rows)
