"""``formflight check`` of the ``[network]`` table: the mode and send rate it needs, what it
does, joint connectivity of switched graphs, and the delay margin of the observer's
consensus loop."""

from __future__ import annotations

import math

import numpy as np

from ..errors import FormflightError, ScenarioError
from ..network import NetworkModel, graph_sequence, joint_reachability, message_bytes
from .bounds import network_error, switching_error
from .check_data import Condition, drones_text
from .delay_margin import (
    DENSE_MAX,
    ObserverLoop,
    delay_margin,
    observer_loop,
    tick_margin,
    tick_stable,
    transient_peak,
)
from .spec import ScenarioSpec


def _switching_windows(spec: ScenarioSpec, net: NetworkModel) -> Condition:
    """Joint connectivity: the union of the graphs active in each window has a spanning
    tree rooted at the leader (the usual sufficient condition under switching)."""
    sw = net.switching
    assert sw is not None
    n, duration = spec.n_drones, spec.settings.duration
    adjs = [(spec.graph.src, spec.graph.dst)]
    for g in sw.graphs:
        arr = np.asarray([(j, i) for j, i, _ in g], dtype=np.int64).reshape(-1, 2)
        adjs.append((arr[:, 0], arr[:, 1]))
    seq = graph_sequence(sw, duration)
    if sw.window is not None:
        window = sw.window
    elif sw.kind == "random":
        window = sw.dwell
    else:
        starts = [t for t, _ in seq] + [duration]
        window = (
            min(b - a for a, b in zip(starts, starts[1:]) if b > a) if len(seq) > 1 else duration
        )
    bad = joint_reachability(adjs, seq, window, duration, n)
    name = f"switching: union over each {window:g} s window has a spanning tree from the leader"
    if not bad:
        return Condition("sufficient", name, True, f"{len(seq)} graph periods over {duration:g} s")
    t0, drones = bad[0]
    detail = (
        f"{len(bad)} window(s) fail, the first from t = {t0:g} s: drone(s) "
        f"{drones_text(drones, n)} unreachable"
    )
    return Condition("sufficient", name, False, detail, drones)


#: The name of the delay-margin line of the report.
DELAY_MARGIN = "network: delay below the margin of the observer's consensus loop at alpha_0"
#: Largest ``N phi`` (states per axis) whose delay margin ``check`` sweeps on a cyclic graph.
DELAY_MARGIN_STATES = 160


def _seconds(x: float) -> str:
    return "inf" if math.isinf(x) else f"{x:.4g} s"


def _delay_margin(spec: ScenarioSpec, net: NetworkModel, alpha0: np.ndarray) -> Condition:
    """The delay margin of the observer's consensus loop at ``alpha_0``, linearised, on the
    scenario's graph (``scenario.delay_margin``): the continuous one (frequency sweep, the
    receiver's own value current) and the sampled engine's tick system for the configured
    hold strategy, scanned over every whole delay the configured delays (and send period)
    can give."""
    rate = spec.settings.rate_hz
    ratio = 1 if net.rate_hz is None else max(1, round(rate / net.rate_hz))
    pairs = [(net.loss, net.delay)] + [(lo, de) for _, _, lo, de in net.links]
    low = min(de.base for _, de in pairs)
    high = max(de.bound for _, de in pairs)
    d_lo = math.ceil(low * rate - 1e-9)
    d_hi = math.ceil(high * rate - 1e-9) + ratio - 1
    loop = observer_loop(alpha0, spec.graph, spec.mu_zeta)
    where = "scenario graph" + (" only (not the switched ones)" if net.switching else "")
    states = loop.n_drones * loop.phi
    if not loop.acyclic and states > DELAY_MARGIN_STATES:
        return Condition(
            "sufficient",
            DELAY_MARGIN,
            None,
            f"not computed: {states} states per axis on a graph with cycles "
            f"(at most {DELAY_MARGIN_STATES})",
        )
    tau = math.inf if loop.acyclic else delay_margin(*loop.continuous())
    tm = tick_margin(loop, 1.0 / rate, net.hold, d_hi)
    ticks = f"{d_lo}..{d_hi}" if d_lo != d_hi else f"{d_hi}"
    head = (
        f"linearised, {where}, constant delays; continuous margin (hold) tau* = "
        f"{_seconds(tau)}{' (acyclic graph: every delay)' if loop.acyclic else ''}; "
        f"tick system at {rate:g} Hz, hold {net.hold!r}, configured delays {ticks} ticks "
        f"(<= {high:g} s" + (f", send every {ratio} ticks" if ratio > 1 else "") + "): "
    )
    cross = ""
    if tm.crossing is not None and math.isfinite(tm.crossing) and tm.crossing > 0:
        c = tm.crossing
        cross = f"; first root on the unit circle at {c:.4g} ticks ({c / rate:.4g} s)"
    at = ""
    if not loop.acyclic and states * (d_hi + 1) <= 4 * DENSE_MAX:
        r = tick_stable(loop, 1.0 / rate, d_hi, net.hold)[1]
        at = f"; spectral radius at {d_hi} ticks {r:.6g}"
    if tm.first is not None:
        return Condition(
            "sufficient",
            DELAY_MARGIN,
            tm.first > d_hi,
            head + f"margin {tm.first} ticks ({tm.first / rate:g} s): the first unstable "
            f"delay{cross}{at}",
        )
    if tm.checked < d_hi:
        return Condition(
            "sufficient",
            DELAY_MARGIN,
            None,
            head + f"stable up to {tm.checked} ticks, not checked beyond{cross}{at}",
        )
    every = tm.crossing is not None and math.isinf(tm.crossing)
    return Condition(
        "sufficient",
        DELAY_MARGIN,
        True,
        head
        + ("stable for every delay" if every else f"stable up to {d_hi} ticks")
        + cross
        + at
        + _extrapolate_hint(loop, net.hold, 1.0 / rate, d_hi),
    )


#: ``hold = "extrapolate"`` is suggested only where its transient peak is at most this
#: many times the hold's (:func:`~formflight.scenario.delay_margin.transient_peak`).
PEAK_RATIO = 3.0


def _extrapolate_hint(loop: ObserverLoop, hold: str, dt: float, d_hi: int) -> str:
    """With ``hold = "hold"``: a suggestion of ``"extrapolate"`` where its tick system is
    stable for every configured delay *and* its transient peak at the largest delay is
    within :data:`PEAK_RATIO` of the hold's: near its margin extrapolation is stable but
    so badly damped that a unit estimate error peaks at 1e5-1e7 (the paper at 0.97-0.98 s:
    followed, a 3.6 m lag became 1e5-1e6 m excursions). Otherwise a word on why not."""
    if hold != "hold" or d_hi == 0:
        return ""
    alt = tick_margin(loop, dt, "extrapolate", d_hi)
    if alt.first is not None or alt.checked < d_hi:
        return ""
    mine, theirs = (
        transient_peak(loop, dt, d_hi, "hold"),
        transient_peak(loop, dt, d_hi, "extrapolate"),
    )
    if mine is None or theirs is None:
        return ""  # not weighed: no advice
    peaks = f"transient peak {theirs:.3g} against {mine:.3g} (a unit estimate error, linearised)"
    if theirs <= PEAK_RATIO * mine:
        return (
            "; hold = 'extrapolate' is stable for these delays too and cuts the lag they "
            f"cause, {peaks} (docs/network.md, Measured)"
        )
    return (
        f"; hold = 'extrapolate' would be stable too but badly damped at {d_hi} ticks, "
        f"{peaks} ({theirs / mine:.3g}x, over the {PEAK_RATIO:g}x advised): keep 'hold'"
    )


def network_conditions(
    spec: ScenarioSpec, net: NetworkModel, phi: int | None, alpha0: np.ndarray | None = None
) -> list[Condition]:
    """The ``[network]`` table: runnable in this mode, what it does, switching windows."""
    out = []
    try:  # a bound on the work below: refused (exit 2)
        switching_error(net, spec.settings)
    except ScenarioError as exc:
        raise ScenarioError(exc.field, exc.message, spec.source) from None
    try:
        network_error(net, spec.settings)
        out.append(Condition("standing", "network: sampled-data mode, send rate", True, "ok"))
    except FormflightError as exc:
        out.append(Condition("standing", "network: sampled-data mode, send rate", False, str(exc)))
    rate = net.rate_hz or spec.settings.rate_hz
    lo, de = net.loss, net.delay
    loss = f"loss {lo.mean(1.0 / rate):.3g} per message" + (" (bursts)" if lo.bursty else "")
    delay = f"delay {de.base:g} s" if de.bound == de.base else f"delay {de.base:g}..{de.bound:g} s"
    cost = "" if phi is None else f", {message_bytes(phi) * rate:g} B/s per drone at most"
    cuts = sum(d.to is not None for d in net.dropouts)
    drops = f", {len(net.dropouts)} dropout(s)" + (f" ({cuts} of one link)" if cuts else "")
    detail = (
        f"{loss}, {delay}, send rate {rate:g} Hz{cost}, hold {net.hold!r}, seed {net.seed}"
        f"{f', {len(net.links)} link override(s)' if net.links else ''}"
        f"{drops if net.dropouts else ''}"
        f"{', event-triggered' if net.trigger else ''}"
    )
    out.append(Condition("info", "network", True, detail))
    if net.switching is not None:
        out.append(_switching_windows(spec, net))
    delays = [net.delay] + [de for _, _, _, de in net.links]
    if alpha0 is not None and max(de.bound for de in delays) > 0.0:
        out.append(_delay_margin(spec, net, alpha0))
    return out
