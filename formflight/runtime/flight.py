"""A flight of ``formflight swarm`` from the launcher's side: one :class:`~.launcher.Launcher`
and, across machines, its rendezvous (:mod:`.rendezvous`): the recorder gathers every
launcher's logs into a :class:`~.report.SwarmRun`, a helper delivers its own (or keeps
them, :mod:`.kept`); the launcher's signals while it flies."""

from __future__ import annotations

import atexit
import logging
import signal
import threading
import time
from typing import Any

from ..scenario import Scenario
from .agent import swarm_plant_error
from .helper import Helper
from .kept import SCENARIO_JSON, KeptMeta, keep_meta
from .launcher import Launcher
from .lean import warm_lean
from .lockstep import warm_up_nodes
from .options import SwarmOptions, node_transport
from .readback import gather
from .rendezvous import Recorder, Rendezvous, format_routes
from .report import SwarmError, SwarmRun, swarm_run
from .sensing import swarm_filter_error
from .spec import node_names
from .summary import local_report

log = logging.getLogger(__name__)


def plant_budget_warning(sc: Scenario) -> str | None:
    """A warning when the plant process cannot step RotorPy's vehicles in real time: its
    work per tick (drones x physics steps x the measured cost of one) against the period."""
    if sc.vehicle is None:
        return None
    from ..plants import step_cost

    period = 1.0 / sc.simulation.rate_hz
    steps = sc.n_drones * sc.vehicle.substeps(period)
    need = steps * step_cost(sc.vehicle)
    if need <= 0.5 * period:
        return None
    return (
        f"warning: the plant process steps RotorPy {steps} times a tick ({sc.n_drones} drones "
        f"x {steps // sc.n_drones} physics steps), about {need * 1e3:.3g} ms here, against a "
        f"period of {period * 1e3:.3g} ms: it will fall behind real time and the drones will "
        "act on stale states; raise plant.physics_step, lower simulation.rate_hz or fly "
        "fewer drones (the sampled engine has no deadline: formflight run)"
    )


def run_swarm(sc: Scenario, key: bytes, key_source: str, opts: SwarmOptions) -> SwarmRun | str:
    """Fly ``sc`` with one process per node; gather everything into a :class:`SwarmRun`.

    Across machines (``opts.hosts``) only this launcher's nodes run here: the recorder
    (it runs the plant) collects the others' logs and returns the :class:`SwarmRun`; any
    other launcher delivers its logs to it and returns its nodes' statistics (text); a run
    with a fault raises :class:`SwarmError` there.
    """
    from ..engines import warm_up

    swarm_plant_error(sc)  # before any process starts
    swarm_filter_error(sc)
    warm_up()  # the drone processes then load the compiled law from the cache
    warm_up_nodes(sc)  # and the nodes' own kernels (with this scenario's types)
    plan = opts.hosts
    if node_transport(opts.transport, plan is not None) == "udp":
        warm_lean(sc)  # and their compiled period (kernels.lean), for every spawned node
    rv: Rendezvous | None = None
    if plan is not None:
        rv = Recorder(sc, key, plan) if plan.recorder else Helper(sc, key, plan, opts.ready_timeout)
    try:
        return _run_with(sc, key, key_source, opts, rv)
    finally:
        if rv is not None:
            rv.close()


def _run_with(
    sc: Scenario, key: bytes, key_source: str, opts: SwarmOptions, rv: Rendezvous | None
) -> SwarmRun | str:
    launcher = Launcher(sc, key, opts, rv)

    def on_term(signum: int, frame: Any) -> None:
        stop = KeyboardInterrupt(f"signal {signum}")
        stop.signum = signum  # type: ignore[attr-defined]  # the CLI names the signal
        raise stop

    old = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP)}
    in_main = threading.current_thread() is threading.main_thread()
    if in_main:
        for s in old:
            signal.signal(s, on_term)
    atexit.register(launcher.cleanup)
    start = time.perf_counter()
    try:
        try:
            _, spec = launcher.run()
        except BaseException as exc:
            if rv is not None:  # the other launchers stop too
                rv.abort(str(exc) or type(exc).__name__)
            if rv is not None and launcher.epoch is not None:
                _keep_after(launcher, exc)
            raise
        wall = time.perf_counter() - start
        if isinstance(rv, Helper):
            return _deliver(sc, launcher, rv)
        if isinstance(rv, Recorder):
            rv.collect(launcher.run_dir)
            launcher.events += rv.events
            launcher.failures += rv.failures
            launcher.events.sort(key=lambda e: e.t)
            if rv.missing_logs:
                _keep_recorded(sc, launcher, rv, key_source, wall)
        # every child has exited: the logs are complete
        logs = gather(sc, launcher.run_dir, spec)
    finally:
        launcher.cleanup()
        atexit.unregister(launcher.cleanup)
        if in_main:
            for s, h in old.items():
                signal.signal(s, h)
    run_dir = launcher.run_dir if launcher.keep_dir else None
    run = swarm_run(sc, spec, logs, launcher.events, launcher.failures, key_source, wall, run_dir)
    if isinstance(rv, Recorder) and rv.routes is not None:
        run.routing = _routing(sc, spec.swarm, rv)
    return run


def _routing(sc: Scenario, swarm: str, rv: Recorder) -> str | None:
    """What the routers showed each node declared (the summary's section)."""
    if rv.routes is None:
        return None
    return format_routes(sc, swarm, rv.routes, node_names(sc.n_drones))


def _deliver(sc: Scenario, launcher: Launcher, rv: Helper) -> str:
    """A helper after the flight: its logs to the recorder (kept here if they cannot get
    there); its nodes' statistics, or a :class:`SwarmError` naming the faults."""
    text = local_report(sc, launcher.run_dir, launcher.local.names())
    failures = launcher.failures + rv.failures
    launcher.keep_if_killed()  # with the flight's events
    try:
        rv.deliver(launcher.run_dir, launcher.events + rv.events, failures)
    except SwarmError as exc:
        kept = launcher.keep_logs([*failures, str(exc)], "the recorder never acknowledged them")
        raise SwarmError(
            "; ".join([*failures, str(exc)])
            + f"; this launcher's node logs are kept in {kept} (merge them into the "
            f"results with: formflight swarm-merge RESULTS {kept})\n{text}"
        ) from None
    launcher.janitor.keep(None)  # the recorder has them
    if failures:
        raise SwarmError(
            f"{len(failures)} fault(s) of this launcher or its nodes: "
            + "; ".join(failures)
            + f" (the logs went to the recorder)\n{text}"
        )
    return text


def _keep_after(launcher: Launcher, exc: BaseException) -> None:
    """A launcher across machines whose flight ended in an error (the plant died, the
    recorder gave up, Ctrl-C): its nodes stopped, their logs kept in the working folder; a
    :class:`SwarmError` says where."""
    launcher.stop_children()
    cause = str(exc) or type(exc).__name__
    kept = launcher.keep_logs([*launcher.failures, cause], f"the flight ended early: {cause}")
    faults = [f"{e.what} (t = {e.t:.2f} s)" for e in launcher.events if e.fault]
    where = "; ".join([*faults, f"this launcher's node logs are kept in {kept}"])
    if isinstance(exc, SwarmError):
        exc.args = (f"{exc}; {where}",)
    else:
        log.warning("%s", where)


def _keep_recorded(
    sc: Scenario, launcher: Launcher, rv: Recorder, key_source: str, wall: float
) -> None:
    """A recorder that lacks some launcher's logs keeps its own (with the run spec, the
    scenario and what it saw) for ``formflight swarm-merge``."""
    launcher.keep_dir = True
    faults = {m.fault() for m in rv.missing_logs}
    meta = KeptMeta(
        session=launcher.session,
        host=rv.plan.host,
        nodes=str(launcher.local),
        recorder=True,
        events=[(e.t, e.what, e.fault) for e in launcher.events if e.what not in faults],
        failures=[f for f in launcher.failures if f not in faults],
        key_source=key_source,
        wall=wall,
        routing=_routing(sc, launcher.swarm, rv),
        missing=list(rv.missing_logs),
        why="the logs of some launchers never arrived",
    )
    (launcher.run_dir / SCENARIO_JSON).write_text(sc.to_json())
    keep_meta(launcher.run_dir, meta)
