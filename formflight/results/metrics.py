"""Summary numbers of a run, computed from the result dataset."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import tables
from .separation import Closest

if TYPE_CHECKING:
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
    work: int  # continuous: right-hand-side evaluations; sampled: drone gain refreshes
    wall_time: float
    closest: Closest = field(
        default_factory=Closest.none
    )  # the closest approach of two drones (m, s)
    # with a [network] table: messages and bytes sent per second per drone, and the share
    # of messages delivered (nan: no network model)
    messages_per_s: float = float("nan")
    bytes_per_s: float = float("nan")
    delivered: float = float("nan")
    # with actuator limits or RotorPy vehicles: the largest fraction of the time a drone
    # spent at a limit, and the RMS of max_i |e_i| over the last fifth of the run (m)
    saturation: float = float("nan")
    tail_error: float = float("nan")
    # with the safety filter: the time any drone's command was changed (s), the largest
    # change (m/s^2) and the drone-ticks on which no command kept every barrier
    filter_active: float = float("nan")
    filter_change: float = float("nan")
    filter_infeasible: float = float("nan")


#: numbers the per-sample metrics work on at a time: their temporaries stay small enough
#: to be reused, where whole-run temporaries of a large swarm are fresh memory each time
#: (10,000 drones x 1,001 samples: 240 MB a temporary, its pages faulted in again)
BLOCK = 1 << 16


def lengths(v: np.ndarray) -> np.ndarray:
    """``|v|`` over the last axis of ``v`` (..., 3): ``np.linalg.norm(v, axis=-1)`` bit for
    bit (the same squares summed in the same order, then the root), :data:`BLOCK` rows of
    ``v`` at a time, without its strided reduction."""
    v = np.asarray(v, dtype=float)
    out = np.empty(v.shape[:-1])
    rows, flat = v.reshape(-1, 3), out.reshape(-1)
    for lo in range(0, flat.size, BLOCK):
        x, y, z = (rows[lo : lo + BLOCK, a] for a in range(3))
        r = flat[lo : lo + BLOCK]
        np.multiply(x, x, out=r)
        r += y * y
        r += z * z
        np.sqrt(r, out=r)
    return out


def error_norm(ds: xr.Dataset) -> np.ndarray:
    """``max_i |e_i(t)|``, shape (time,)."""
    e = ds["e"].values
    en = np.empty(e.shape[0])
    step = max(1, BLOCK // max(1, e.shape[1]))
    for lo in range(0, e.shape[0], step):
        en[lo : lo + step] = lengths(e[lo : lo + step]).max(axis=1)
    return en


def settling_time(ds: xr.Dataset, band: float = 0.1, en: np.ndarray | None = None) -> float:
    """First sample time after which ``max_i |e_i|`` stays below ``band`` (m); nan if never.
    ``en``: :func:`error_norm` of ``ds`` when it is known."""
    en = error_norm(ds) if en is None else en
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
    out = np.zeros(flat.shape[1])
    step = max(1, BLOCK // max(1, flat.shape[0]))
    for lo in range(0, flat.shape[1], step):  # a block of components at a time
        f = flat[:, lo : lo + step]
        s = np.sign(f)
        crossed = np.logical_or.accumulate(np.abs(np.diff(s, axis=0)) > 1, axis=0)  # flipped
        after = np.where(crossed, np.abs(f[1:]), 0.0)
        out[lo : lo + step] = after.max(axis=0, initial=0.0)
    return out.reshape(e.shape[1], e.shape[2])


def tail_error(ds: xr.Dataset, fraction: float = 0.2) -> float:
    """RMS over the last ``fraction`` of the samples of ``max_i |e_i(t)|``, in m."""
    en = error_norm(ds)
    k = max(1, round(fraction * en.size))
    return float(np.sqrt(np.mean(en[-k:] ** 2)))


#: A run whose tail error is this many times the error it started with diverged.
DIVERGED_GROWTH = 10.0


def convergence_warning(ds: xr.Dataset, band: float = 0.1) -> str | None:
    """The one-line warning when the tracking error of ``ds`` did not converge, else None.

    The rule: the law drives every ``e_i`` to zero, so a run whose error over its last
    fifth (:func:`tail_error`, the RMS of ``max_i |e_i|``) ends above both the settling
    band (``band``, m) and :data:`DIVERGED_GROWTH` times the error it started with
    (``max_i |e_i(0)|``) went the wrong way: it diverged. A transient may grow a few-fold
    first (drones near their places while the leader accelerates from rest: a short run
    of ``examples/grid-50.toml`` ends 6x above its start), so growth alone is not enough;
    a short run still converging and a run left in a bounded lag band (stale links) are
    not flagged; a non-finite error is; so is a tail larger than the formation itself is
    across (:func:`formation_size`) and than the error at the start that is still
    growing (:func:`growing`: a slow drift,
    24.6 -> 214 m over 40 s, grows less than tenfold). A filtered run whose filter holds
    drones short of their slots at the end (:func:`held_apart`: a deadlock) is flagged the
    same way, the drones named.
    """
    en = error_norm(ds)
    if en.size == 0:
        return None
    tail, start = tail_error(ds), float(en[0])
    name = ds.attrs.get("scenario_name", "")
    across = formation_size(ds)
    if np.isfinite(tail) and tail > max(band, across, start) and growing(en):
        return (
            f"warning: {name}: the tracking error did not converge: max_i |e_i| is {tail:.4g} m "
            f"(RMS over the last fifth of the run), more than the formation is across "
            f"({across:.4g} m) and than at the start ({start:.4g} m), and still growing; see "
            "`formflight check` (the results were written)"
        )
    if np.isfinite(tail) and not tail > max(band, DIVERGED_GROWTH * start):
        held = held_apart(ds, band)
        if held.size == 0:
            return None
        its, their = ("its slot", "its command") if held.size == 1 else ("their slots", "theirs")
        return (
            f"warning: {name}: the safety filter held {_drones(ds, held)} short of {its} "
            f"over the last fifth of the run (a deadlock, or a swing at the filter's bounds: "
            f"|e_i| stayed above {band:g} m and did not shrink while the filter changed "
            f"{their}); the results were written"
        )
    return (
        f"warning: {name}: the tracking error did not converge: max_i |e_i| is {tail:.4g} m "
        f"(RMS over the last fifth of the run) against {start:.4g} m at the start, peak "
        f"{float(np.nanmax(en)):.4g} m; see `formflight check` (the results were written)"
    )


def formation_size(ds: xr.Dataset) -> float:
    """m: the largest distance between two slots of the run's formation (its
    ``formation_offset``; ``inf`` without one, so that no error exceeds it)."""
    if "formation_offset" not in ds:
        return float("inf")
    f = np.asarray(ds["formation_offset"].values, dtype=float).reshape(-1, 3)
    centre = f.mean(axis=0)
    return float(2.0 * np.linalg.norm(f - centre, axis=1).max(initial=0.0))


#: How much larger (RMS) the error of the last fifth must be than that of the fifth
#: before it for the run to count as still growing.
STILL_GROWING = 1.05


def growing(en: np.ndarray, fraction: float = 0.2) -> bool:
    """Whether ``en`` (time,) (:func:`error_norm`) was :data:`STILL_GROWING` times larger
    (RMS) over the last ``fraction`` of the samples than over the ``fraction`` before it."""
    k = max(1, round(fraction * en.size))
    if en.size < 2 * k:
        return False
    last, before = en[-k:], en[-2 * k : -k]
    return bool(np.sqrt(np.mean(last**2)) > STILL_GROWING * np.sqrt(np.mean(before**2)))


#: Of the samples in the last fifth of a filtered run: the share on which the filter must
#: have acted on a drone, and how little its error may shrink, for it to count as held.
HELD_ACTIVE, HELD_SHRINK = 0.5, 0.9


def held_apart(ds: xr.Dataset, band: float = 0.1, fraction: float = 0.2) -> np.ndarray:
    """Indices (0-based) of the drones the safety filter holds short of their slots at the
    end of a filtered run (none without the filter): over the last ``fraction`` of the
    samples each one's ``|e_i|`` stays above ``band`` m and its RMS over the second half
    of them is above :data:`HELD_SHRINK` times that over the first (held still, or
    swinging at the filter's bounds without closing in), while the filter changed its
    command on at least :data:`HELD_ACTIVE` of the ticks."""
    if "filter_active" not in ds:
        return np.zeros(0, dtype=np.int64)
    en = lengths(ds["e"].values)  # (time, drone)
    k = max(2, round(fraction * en.shape[0]))
    if en.shape[0] < k:
        return np.zeros(0, dtype=np.int64)
    last = en[-k:]
    active = np.asarray(ds["filter_active"].values)[-k:].mean(axis=0)
    half = k // 2  # RMS of the window's halves: a drone swinging at the filter's bounds
    early, late = (np.sqrt(np.mean(x**2, axis=0)) for x in (last[:half], last[half:]))
    held = (last.min(axis=0) > band) & (late >= HELD_SHRINK * early)
    return np.flatnonzero(held & (active >= HELD_ACTIVE))


def _drones(ds: xr.Dataset, index: np.ndarray, most: int = 8) -> str:
    """``drones 7, 16 (|e| 1.2, 0.9 m)``: the first ``most`` by id, then a count."""
    ids = np.asarray(ds["drone"].values)[index] if "drone" in ds.coords else index + 1
    e = np.linalg.norm(ds["e"].values[-1], axis=-1)[index]
    shown = ", ".join(str(int(i)) for i in ids[:most])
    errs = ", ".join(f"{x:.2g}" for x in e[:most])
    more = f" and {index.size - most} more" if index.size > most else ""
    word = "drone" if index.size == 1 else "drones"
    return f"{word} {shown}{more} (|e| {errs} m at the end)"


def summarize(ds: xr.Dataset, band: float = 0.1) -> Summary:
    en = error_norm(ds)
    sw = swings(ds)
    return Summary(
        name=str(ds.attrs.get("scenario_name", "")),
        peak_error=float(en.max()),
        final_error=float(en[-1]),
        settling_time=settling_time(ds, band, en),
        swing_max=float(sw.max(initial=0.0)),
        swing_mean=float(sw.mean()),
        work=int(ds.attrs.get("gain_refreshes", ds.attrs.get("nfev", 0))),
        wall_time=float(ds.attrs.get("wall_time_s", float("nan"))),
        closest=Closest.from_dataset(ds),
        messages_per_s=_attr(ds, "network_messages_per_s_per_drone"),
        bytes_per_s=_attr(ds, "network_bytes_per_s_per_drone"),
        delivered=_attr(ds, "network_delivered_ratio"),
        saturation=_attr(ds, "saturation_max"),
        tail_error=tail_error(ds) if "saturation_max" in ds.attrs else float("nan"),
        filter_active=_attr(ds, "filter_active_s"),
        filter_change=_attr(ds, "filter_max_change"),
        filter_infeasible=_attr(ds, "filter_infeasible_ticks"),
    )


def _attr(ds: xr.Dataset, name: str) -> float:
    return float(ds.attrs.get(name, float("nan")))


def format_table(summaries: list[Summary], band: float = 0.1) -> str:
    """A plain-text table, one row per run."""
    columns = [
        ("run", "<22"),
        ("peak |e| m", ">11.4g"),
        ("final |e| m", ">12.3e"),
        (f"settle<{band:g}m s", ">14"),
        ("swing max m", ">11.4g"),
        ("swing mean m", ">12.4g"),
        ("min sep m", ">9.4g"),
        ("pair @ t s", ">12"),
        ("work", ">10d"),
        ("wall s", ">8.2f"),
    ]
    rows: list[tuple[Any, ...]] = [
        (
            s.name,
            s.peak_error,
            s.final_error,
            "never" if np.isnan(s.settling_time) else f"{s.settling_time:.2f}",
            s.swing_max,
            s.swing_mean,
            s.closest.distance,
            _pair_at(s.closest),
            s.work,
            s.wall_time,
        )
        for s in summaries
    ]
    note = (
        "\nwork: right-hand-side evaluations (continuous mode) or drone gain refreshes "
        "(sampled); swing: largest |e| of a component after it first crosses zero; "
        "min sep: smallest distance between two drones, the pair and when"
    )
    for present, fields, cols, text in _OPTIONAL_COLUMNS:
        if any(not np.isnan(getattr(s, present)) for s in summaries):
            columns += cols
            rows = [
                (*row, *(None if np.isnan(x := getattr(s, f)) else x for f in fields))
                for row, s in zip(rows, summaries)
            ]
            note += text
    return tables.format_table(columns, rows) + note


#: The column groups a table gets when any run has them: the Summary field that is nan
#: where a run has none, the fields shown, the columns, the note's text.
_OPTIONAL_COLUMNS: list[tuple[str, tuple[str, ...], list[tuple[str, str]], str]] = [
    (  # the communication cost
        "messages_per_s",
        ("messages_per_s", "bytes_per_s", "delivered"),
        [("msg/s/drone", ">11.4g"), ("B/s/drone", ">10.4g"), ("delivered", ">9.1%")],
        "; msg/s, B/s: sent per drone (network model); delivered: share that arrived",
    ),
    (  # actuator limits, vehicles
        "saturation",
        ("tail_error", "saturation"),
        [("tail |e| m", ">10.3g"), ("sat", ">6.1%")],
        "; tail |e|: RMS of max_i |e_i| over the last fifth of the run; sat: the largest "
        "share of the time a drone spent at an actuator limit",
    ),
    (  # the safety filter
        "filter_active",
        ("filter_active", "filter_change", "filter_infeasible"),
        [("filter s", ">8.2f"), ("max du", ">8.3g"), ("infeasible", ">10.0f")],
        "; filter s: time the safety filter changed a command; max du: its largest "
        "change, m/s^2; infeasible: drone-ticks no command kept every barrier",
    ),
]


def _pair_at(c: Closest) -> str:
    """``3-4 @ 0.25`` (the drones of the closest approach and its time in s), or ``-``."""
    if np.isnan(c.distance):
        return "-"
    return f"{c.pair[0]}-{c.pair[1]} @ {c.time:.2f}"
