"""Figures of a campaign, drawn from its dataset (``sweep.nc``) alone.

Keys varied over one value only are fixed: the title names them, the figure is over the
others. A variable with the same value at every point and sample (the messages sent at a
fixed rate, no time at a limit) gets no panel: a line under the title gives its value.
One key: a panel per figure variable against the key; with ``sample`` the median
over the samples, a 10-90 % band and the samples as faint dots. Two keys: a heat map per
variable (median over the samples), failed points marked with x. More keys: lines against
the first key, one per combination of the others (at most :data:`MAX_LINES`). No key left
(one point) with ``sample``: each variable's distribution over the samples (histograms).
With ``sample`` an extra panel: the success probability (status ok and ``tail_error``
below ``tol``) with 95 % Wilson score intervals (one key, more keys, no key) or as a heat
map (two keys), beside the share of samples for which ``formflight check``'s conditions
hold (``check_status`` 0), the guarantee the theory gives.

matplotlib is imported when a figure is drawn, and only its object API is used (no
``pyplot``): the user's backend is never switched and no figure is left registered.
"""

from __future__ import annotations

import itertools
import math
import textwrap
import warnings
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr

from .point import CHECK_FIGURES, FIGURES, OK

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: the variables drawn, in panel order (``final_error`` is left to the dataset)
PLOTTED = (
    "peak_error",
    "tail_error",
    "settling_time",
    "min_separation",
    "saturation",
    "messages_per_s",
    "delivered_per_s",
    "filter_active",
    "filter_infeasible",
    "margin",
)
LABELS = {
    "peak_error": "peak tracking error |e|",
    "tail_error": "tail tracking error |e|",
    "settling_time": "settling time",
    "min_separation": "minimum separation",
    "saturation": "time at a limit",
    "messages_per_s": "messages sent per drone",
    "delivered_per_s": "messages delivered per drone",
    "filter_active": "safety filter active",
    "filter_infeasible": "infeasible drone-ticks (filter)",
    "margin": "robustness margin (check)",
}
#: variables drawn on a log axis when all their finite values are > 0
LOG_Y = frozenset({"peak_error", "tail_error", "margin"})
#: a horizontal reference line per variable: (value, label)
REFERENCE = {"margin": (1.0, "the true plant (t = 1)")}
#: lines of a figure of more than two keys; the other combinations are left out
MAX_LINES = 8
#: panels per row
COLUMNS = 3


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion ``successes / n``.

    ``z = 1.96``: the 95 % interval. It lies in [0, 1] and contains ``successes / n``.
    """
    if n < 1:
        raise ValueError(f"n = {n}: the interval needs at least one trial")
    if not 0 <= successes <= n:
        raise ValueError(f"successes = {successes} is not in [0, n = {n}]")
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, min(p, centre - half))  # exact at the ends,
    hi = 1.0 if successes == n else min(1.0, max(p, centre + half))  # whatever the rounding
    return lo, hi


def _quiet(fn: Any, *args: Any, **kwargs: Any) -> Any:
    """``fn`` with numpy's all-nan-slice warnings silenced (a point failed in every sample)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return fn(*args, **kwargs)


#: dimensionless figures that count something (not a share)
COUNTS = frozenset({"filter_infeasible"})


def _unit(ds: xr.Dataset, var: str) -> str:
    u = str(ds[var].attrs.get("units", FIGURES.get(var, ("1",))[0]))
    if u == "1":
        return "count" if var in COUNTS else "share"
    return u


def _label(ds: xr.Dataset, var: str) -> str:
    if var == "margin":  # a factor on the drawn uncertainty, not a share
        return "margin: uncertainty scale t"
    return f"{LABELS.get(var, var)} ({_unit(ds, var)})"


def _text(v: Any) -> str:
    return f"{v:.3g}" if isinstance(v, (float, np.floating)) else str(v)


def _geometric(x: np.ndarray) -> bool:
    """Three or more values evenly spaced in log scale (a ``log:a:b:n`` range), not in
    linear scale."""
    if x.size < 3 or np.any(x <= 0):
        return False
    ratios = x[1:] / x[:-1]
    steps = np.diff(x)
    return bool(np.ptp(ratios) < 1e-6 * ratios.max() and np.ptp(steps) > 1e-6 * np.abs(steps).max())


def _axis(values: np.ndarray) -> tuple[np.ndarray, bool, list[str] | None]:
    """Positions of a key's values on an axis, whether it is logarithmic, and tick labels
    (for values that are not numbers)."""
    if values.dtype.kind in "iuf":
        x = values.astype(float)
        log = bool(np.all(x > 0) and (x.max() > 20 * x.min() or _geometric(x)))
        return x, log, None
    return np.arange(len(values), dtype=float), False, [_text(v) for v in values]


def linked(ds: xr.Dataset, key: str) -> list[str]:
    """The keys linked to ``key``: the other coordinates along its dimension."""
    return [str(c) for c in ds.coords if c != key and ds[c].dims == (key,)]


def _set_x(ax: Axes, ds: xr.Dataset, key: str) -> np.ndarray:
    """Put ``key``'s values on the x axis: one tick per value (at most 10), the values of
    its linked keys under them."""
    from matplotlib.ticker import NullFormatter

    values = ds[key].values
    x, log, _ = _axis(values)
    if log:
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
    others = linked(ds, key)
    step = max(1, math.ceil(len(values) / 10))
    pos = np.arange(0, len(values), step)
    labels = ["\n".join(_text(ds[k].values[i]) for k in (key, *others)) for i in pos]
    ax.set_xticks(x[pos], labels, fontsize=7)
    ax.set_xlabel(" / ".join((key, *others)))
    return x


def _log_ok(data: np.ndarray) -> bool:
    """Whether ``data`` is drawn on a log scale: all its finite values positive, and
    spanning more than a factor of ten (a narrower range reads better in linear)."""
    finite = data[np.isfinite(data)]
    return finite.size > 0 and bool(np.all(finite > 0)) and finite.max() > 10 * finite.min()


def _success(ds: xr.Dataset, tol: float) -> xr.DataArray:
    """Per point and sample: status ok and tail_error below ``tol``."""
    tail = ds["tail_error"].fillna(np.inf)
    return (ds["status"] == OK) & (tail < tol)


def _guaranteed(ds: xr.Dataset) -> xr.DataArray | None:
    """Per point and sample: ``formflight check``'s conditions hold; None when the
    dataset does not have them for every point."""
    if "check_status" not in ds or not np.isfinite(ds["check_status"].values).all():
        return None
    return ds["check_status"] == 0


def _share_line(ax: Axes, x: np.ndarray, hits: np.ndarray, n: int, **style: Any) -> None:
    """``hits / n`` against ``x`` with 95 % Wilson intervals."""
    p = hits / n
    lo, hi = np.array([wilson_interval(int(k), n) for k in hits]).T
    ax.errorbar(x, p, yerr=[p - lo, hi - p], ms=3, capsize=3, lw=1.2, **style)


def _combinations(ds: xr.Dataset, others: list[str]) -> tuple[list[dict[str, int]], int]:
    """Index selections of the keys after the first, at most :data:`MAX_LINES`; and the
    number of all combinations."""
    combos = [
        dict(zip(others, idx)) for idx in itertools.product(*(range(ds.sizes[k]) for k in others))
    ]
    return combos[:MAX_LINES], len(combos)


def _combo_label(ds: xr.Dataset, sel: dict[str, int]) -> str:
    return ", ".join(f"{k}={_text(ds[k].values[i])}" for k, i in sel.items())


def _lines(ax: Axes, ds: xr.Dataset, var: str, keys: list[str], colors: Any) -> None:
    """``var`` against the first key; one line per combination of the others."""
    key, others = keys[0], keys[1:]
    x = _set_x(ax, ds, key)
    combos, total = _combinations(ds, others)
    sampled = "sample" in ds.dims
    for c, sel in enumerate(combos):
        da = ds[var].isel(sel).transpose(key, ...)
        y = da.values  # (key,) or (key, sample)
        color = colors(c % 10)
        label = _combo_label(ds, sel) or None
        if sampled:
            med = _quiet(np.nanmedian, y, axis=1)
            if not others:
                lo, hi = _quiet(np.nanpercentile, y, [10, 90], axis=1)
                ax.fill_between(x, lo, hi, color=color, alpha=0.25, lw=0, label="10-90 %")
                xs = np.repeat(x[:, None], y.shape[1], axis=1)
                ax.plot(xs.ravel(), y.ravel(), ".", color=color, alpha=0.3, ms=3,
                        label="samples")  # fmt: skip
                label = "median"
            ax.plot(x, med, "-o", color=color, ms=3, lw=1.4, label=label)
        else:
            ax.plot(x, y, "-o", color=color, ms=3, lw=1.4, label=label)
        failed = (ds["status"].isel(sel).transpose(key, ...).values != OK).reshape(len(x), -1)
        if var not in CHECK_FIGURES and failed.all(axis=1).any():
            ax.plot(x[failed.all(axis=1)], np.zeros(failed.all(axis=1).sum()), "x",
                    color="k", transform=ax.get_xaxis_transform(),
                    label="failed" if c == 0 else None, clip_on=False)  # fmt: skip
    if var in REFERENCE:
        ax.axhline(REFERENCE[var][0], color="0.3", ls="--", lw=1, label=REFERENCE[var][1])
    if var in LOG_Y and _log_ok(ds[var].values):
        ax.set_yscale("log")
    ax.set_ylabel(_label(ds, var))
    title = LABELS.get(var, var)
    if sampled:
        title += f", median of {ds.sizes['sample']} samples"
    if total > len(combos):
        title += f"\n(first {len(combos)} of {total} combinations drawn, the rest left out)"
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    if others or sampled or ax.get_legend_handles_labels()[1]:
        ax.legend(fontsize=6, loc="best")


def _success_lines(ax: Axes, ds: xr.Dataset, keys: list[str], tol: float, colors: Any) -> None:
    key, others = keys[0], keys[1:]
    x = _set_x(ax, ds, key)
    ok = _success(ds, tol)
    n = ds.sizes["sample"]
    combos, total = _combinations(ds, others)
    for c, sel in enumerate(combos):
        s = ok.isel(sel).transpose(key, "sample").values.sum(axis=1)
        label = _combo_label(ds, sel) or ("flown: converged" if not others else None)
        _share_line(ax, x, s, n, fmt="-o", color=colors(c % 10), label=label)
    guaranteed = _guaranteed(ds)
    if guaranteed is not None and not others:
        g = guaranteed.transpose(key, "sample").values.sum(axis=1)
        # a little to the right, so that equal shares stay visible side by side
        shift = x * 1.04 if ax.get_xscale() == "log" else x + 0.02 * np.ptp(x)
        _share_line(ax, shift, g, n, fmt="--s", color="0.35", mfc="none",
                    label="check: conditions hold")  # fmt: skip
    ax.set_ylim(-0.03, 1.03)
    ax.set_ylabel("success probability (share)")
    title = f"success: ok and tail |e| < {tol:g} m\n95 % Wilson intervals, {n} samples"
    if total > len(combos):
        title += f" (first {len(combos)} of {total} combinations)"
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[1]:
        ax.legend(fontsize=6, loc="best")


def _histogram(ax: Axes, ds: xr.Dataset, var: str) -> None:
    """The distribution of ``var`` over the samples of a single point."""
    y = ds[var].values.ravel()
    finite = y[np.isfinite(y)]
    log = var in LOG_Y and _log_ok(finite)
    bins: Any = 20
    if log and finite.max() > finite.min():
        bins = np.geomspace(finite.min(), finite.max(), 21)
        ax.set_xscale("log")
    ax.hist(finite, bins=bins, color="tab:blue", alpha=0.8)
    if var in REFERENCE:
        ax.axvline(REFERENCE[var][0], color="0.3", ls="--", lw=1, label=REFERENCE[var][1])
        ax.legend(fontsize=6, loc="best")
    left = y.size - finite.size
    title = f"{LABELS.get(var, var)}, {finite.size} samples"
    if left:
        title += f" ({left} without a value)"
    ax.set_title(title, fontsize=9)
    ax.set_xlabel(_label(ds, var))
    ax.set_ylabel("samples")
    ax.grid(alpha=0.3)


def _success_bars(ax: Axes, ds: xr.Dataset, tol: float) -> None:
    """The success probability of a single point (and check's guarantee), with 95 % Wilson
    intervals."""
    n = ds.sizes["sample"]
    bars = [("flown: converged", int(_success(ds, tol).values.sum()), "tab:blue")]
    guaranteed = _guaranteed(ds)
    if guaranteed is not None:
        bars.append(("check: conditions hold", int(guaranteed.values.sum()), "0.35"))
    for i, (_, hits, color) in enumerate(bars):
        _share_line(ax, np.array([float(i)]), np.array([hits]), n, fmt="o", color=color)
    ax.set_xticks(np.arange(len(bars), dtype=float), [b[0] for b in bars])
    ax.set_xlim(-0.6, len(bars) - 0.4)
    ax.set_ylim(-0.03, 1.03)
    ax.set_ylabel("probability (share)")
    ax.set_title(f"success: ok and tail |e| < {tol:g} m\n95 % Wilson intervals, {n} samples",
                 fontsize=9)  # fmt: skip
    ax.grid(alpha=0.3)


def _ticks(ax: Axes, which: str, values: np.ndarray) -> None:
    step = max(1, math.ceil(len(values) / 10))
    pos = np.arange(0, len(values), step)
    labels = [_text(values[i]) for i in pos]
    (ax.set_xticks if which == "x" else ax.set_yticks)(pos, labels)


def _heatmap(
    fig: Figure,
    ax: Axes,
    ds: xr.Dataset,
    data: np.ndarray,
    keys: list[str],
    failed: np.ndarray,
    label: str,
    title: str,
    log: bool = False,
    unit_range: bool = False,
) -> None:
    """``data`` (first key, second key) as an image, the first key along x."""
    from matplotlib.colors import LogNorm, Normalize

    from ..results.plotting import palette

    finite = data[np.isfinite(data)]
    if unit_range:
        norm: Normalize = Normalize(0.0, 1.0)
    elif log:
        norm = LogNorm(finite.min(), finite.max())
    else:
        norm = Normalize(finite.min(), finite.max()) if finite.size else Normalize(0, 1)
    im = ax.imshow(
        np.ma.masked_invalid(data.T), origin="lower", aspect="auto", cmap="viridis", norm=norm,
        interpolation="nearest",
    )  # fmt: skip
    k0, k1 = keys
    _ticks(ax, "x", ds[k0].values)
    _ticks(ax, "y", ds[k1].values)
    ax.set_xlabel(" / ".join((k0, *linked(ds, k0))))
    ax.set_ylabel(" / ".join((k1, *linked(ds, k1))))
    i, j = np.nonzero(failed)
    if i.size:
        ax.plot(i, j, "x", color=palette(5), ms=8, mew=2, ls="none", label="failed")
        ax.legend(fontsize=6, loc="upper right")
        title += "\nx: a failed point" + (" (a sample or more)" if "sample" in ds.dims else "")
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, label=label)


def drawable(ds: xr.Dataset) -> bool:
    """Whether :func:`plot_sweep` has something to draw: a point with a finite figure, and
    a key with more than one value or Monte Carlo samples."""
    keys = [str(d) for d in ds["status"].dims if d != "sample"]
    if not keys:
        return False
    varied = any(ds.sizes[k] > 1 for k in keys) or "sample" in ds.dims
    return varied and any(v in ds and np.isfinite(ds[v].values).any() for v in PLOTTED)


def _fixed_text(ds: xr.Dataset, fixed: list[str]) -> str:
    return ", ".join(f"{k} = {_text(ds[k].values[0])}" for k in fixed)


def plot_sweep(ds: xr.Dataset, tol: float = 0.1) -> Figure:
    """The campaign's figure (module docstring) from its dataset; ``tol`` (m): the
    tail-error bound of a successful sample."""
    from matplotlib.figure import Figure

    from ..results.plotting import palette

    all_keys = [str(d) for d in ds["status"].dims if d != "sample"]
    if not all_keys:
        raise ValueError("a campaign figure needs at least one varied key")
    sampled = "sample" in ds.dims
    fixed = [k for k in all_keys if ds.sizes[k] == 1]
    keys = [k for k in all_keys if ds.sizes[k] > 1]
    if not keys and not sampled:
        raise ValueError("a single point without samples: there is nothing to draw it against")
    fixed_text = _fixed_text(ds, fixed)
    ds = ds.isel({k: 0 for k in fixed}) if fixed else ds
    ds = ds.assign(margin=ds["margin"].where(np.isfinite(ds["margin"]))) if "margin" in ds else ds
    variables = [v for v in PLOTTED if v in ds and np.isfinite(ds[v].values).any()]
    if not variables:
        raise ValueError("no point of the campaign has a finite figure (every point failed)")
    constant = [v for v in variables if _constant(ds[v].values)]
    if len(constant) < len(variables):  # draw only what varies, when something does
        variables = [v for v in variables if v not in constant]
    else:
        constant = []
    guaranteed = _guaranteed(ds) if sampled else None
    panels: list[str] = variables + (["success"] if sampled else [])
    if len(keys) == 2 and guaranteed is not None:
        panels.append("guaranteed")
    ncols = min(COLUMNS, len(panels))
    nrows = math.ceil(len(panels) / ncols)
    fig = Figure(figsize=(4.8 * ncols, 3.8 * nrows), layout="constrained")
    grid = fig.add_gridspec(nrows, ncols)
    colors = palette  # Okabe-Ito, as every figure of formflight
    failed = ds["status"] != OK
    if sampled:
        failed = failed.any("sample")
    for n, var in enumerate(panels):
        ax = fig.add_subplot(grid[n // ncols, n % ncols])
        if not keys:
            if var == "success":
                _success_bars(ax, ds, tol)
            else:
                _histogram(ax, ds, var)
        elif len(keys) == 2:
            if var in ("success", "guaranteed"):
                if var == "success":
                    p = _success(ds, tol).mean("sample").transpose(*keys).values
                    what = f"success probability: ok and tail |e| < {tol:g} m"
                else:
                    assert guaranteed is not None
                    p = guaranteed.mean("sample").transpose(*keys).values
                    what = "share of samples where check's conditions hold"
                title = f"{what}\n{ds.sizes['sample']} samples"
                _heatmap(fig, ax, ds, p, keys, np.zeros_like(p, bool),
                         "probability (share)", title, unit_range=True)  # fmt: skip
            else:
                da = ds[var]
                if sampled:
                    da = _quiet(da.median, "sample")
                data = da.transpose(*keys).values
                title = LABELS.get(var, var)
                if sampled:
                    title += f", median of {ds.sizes['sample']} samples"
                marks = failed.transpose(*keys).values & (var not in CHECK_FIGURES)
                _heatmap(fig, ax, ds, data, keys, marks,
                         _label(ds, var), title,
                         log=var in LOG_Y and _log_ok(data))  # fmt: skip
        elif var == "success":
            _success_lines(ax, ds, keys, tol, colors)
        else:
            _lines(ax, ds, var, keys, colors)
    what = " x ".join(" / ".join((k, *linked(ds, k))) for k in keys) if keys else "one point"
    if sampled:
        what += f", {ds.sizes['sample']} samples per point"
    if fixed:
        what += f" ({fixed_text})"
    title = f"Campaign over {what}"
    if constant:
        same = ", ".join(
            f"{LABELS.get(v, v)} {_text(_value(ds[v].values))}"
            + ("" if v in CHECK_FIGURES else f" {_unit(ds, v)}")  # the margin: a factor
            for v in constant
        )
        width = int(fig.get_figwidth() * 9)  # characters of 12 pt on a line
        title += "\n" + textwrap.fill(f"the same at every point: {same}", width)
    fig.suptitle(title)
    return fig


def _value(data: np.ndarray) -> float:
    """The one finite value of a constant variable."""
    return float(data[np.isfinite(data)].flat[0])


def _constant(data: np.ndarray) -> bool:
    """Whether the finite values of ``data`` are all equal (to rounding: 1e-9 relative)."""
    finite = data[np.isfinite(data)]
    return bool(np.ptp(finite) <= 1e-9 * max(np.abs(finite).max(), 1e-300))
