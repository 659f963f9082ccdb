"""``formflight swarm``: fly a scenario truly distributed (:mod:`formflight.runtime`)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, cast

import click

from ..errors import ScenarioError
from .exits import exit_if_unsafe, friendly, stoppable
from .options import FORCE_HELP, filter_options, filter_overrides, safety_option

log = logging.getLogger(__name__)
#: Seconds the plant holds a silent drone's last control by default (``--zero-after``).
ZERO_AFTER = 0.2


def _zero_after(zero_after: float | None, old_hold: float | None) -> float:
    """The seconds of ``--zero-after``, or of ``--hold``, its name before it (with a
    deprecation notice: ``[network] hold`` is another thing, how a lost message is
    replaced)."""
    if old_hold is None:
        return ZERO_AFTER if zero_after is None else zero_after
    if zero_after is not None:
        raise ScenarioError("--hold", "is the old name of --zero-after; give only --zero-after")
    log.warning("--hold S is now --zero-after S (the same seconds); --hold will go away")
    return old_hold


@click.command()
@click.argument("file", metavar="FILE")
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Output folder [default: results/swarm].",
)
@click.option(
    "--duration", type=float, default=None, help="Flight time in s [default: the scenario's]."
)
@click.option(
    "--rate", type=float, default=None, help="Controller rate in Hz [default: the scenario's, 100]."
)
@click.option(
    "--key-env",
    default=None,
    metavar="VAR",
    help="Read the swarm key (hex, >= 16 bytes) from $VAR [default: the scenario file's "
    "[swarm] key_env/key, else $FORMFLIGHT_SWARM_KEY, else a fresh random key].",
)
@click.option(
    "--kill",
    "kills",
    multiple=True,
    metavar="DRONE@T",
    help="Fault injection: SIGKILL drone DRONE's process T s into the flight (repeatable).",
)
@click.option(
    "--restart-after",
    type=float,
    default=None,
    metavar="S",
    help="Restart each killed drone process S s after its kill (it rejoins the swarm).",
)
@click.option(
    "--stale-after",
    type=float,
    default=0.2,
    show_default=True,
    help="Seconds of silence after which a neighbour is flagged stale (its last value is held).",
)
@click.option(
    "--zero-after",
    type=float,
    default=None,
    metavar="S",
    help="Seconds the plant holds a silent drone's last control; then it commands zero "
    f"[default: {ZERO_AFTER}].",
)
@click.option("--hold", "old_hold", type=float, default=None, hidden=True)  # before --zero-after
@click.option(
    "--compare/--no-compare",
    default=True,
    show_default=True,
    help="Also run the sampled-data engine on the same scenario and report the difference.",
)
@click.option(
    "--replay",
    is_flag=True,
    help="Also replay the run in one process with the inputs every node used (shows that "
    "the difference from the engine is the message timing and nothing else).",
)
@click.option(
    "--router",
    "routers",
    multiple=True,
    metavar="tcp/HOST:PORT",
    help="Across machines: connect the nodes as Zenoh clients to this router (repeatable) "
    "[default: the scenario file's [swarm] routers; none: every node on this machine].",
)
@click.option(
    "--nodes",
    default=None,
    metavar="LIST",
    help="Across machines: the nodes this launcher runs, e.g. 'leader,plant,1-10' or '11-20' "
    "(the one with 'plant' writes the results) [default: the [[swarm.hosts]] entry of --host "
    "or of this machine's name].",
)
@click.option(
    "--host",
    default=None,
    metavar="NAME",
    help="Across machines: run the nodes of the scenario file's [[swarm.hosts]] entry NAME.",
)
@safety_option
@filter_options
@click.option(
    "--keep-logs",
    is_flag=True,
    help="Keep the raw per-process logs in DIR/logs (with --force an earlier DIR/logs is "
    "replaced).",
)
@click.option(
    "--fork-server/--no-fork-server",
    default=True,
    show_default=True,
    help="Fork the node processes from one warm interpreter (imports and kernels loaded "
    "once: every node ready in milliseconds); --no-fork-server starts each one (a Python "
    "interpreter with its imports per node, seconds each).",
)
@click.option(
    "--transport",
    type=click.Choice(["auto", "udp", "zenoh"]),
    default="auto",
    show_default=True,
    help="How the nodes' messages travel: UDP datagrams on loopback (no transport threads: "
    "the lean drone process; one machine only) or Eclipse Zenoh (peers on loopback, or "
    "clients of routers across machines); auto: UDP on one machine, Zenoh across machines.",
)
@click.option("--force", is_flag=True, help=FORCE_HELP)
@click.option("--no-progress", is_flag=True, help="Hide the progress bar.")
@stoppable
@friendly
def swarm(
    file: str,
    out: Path | None,
    duration: float | None,
    rate: float | None,
    key_env: str | None,
    kills: tuple[str, ...],
    restart_after: float | None,
    stale_after: float,
    zero_after: float | None,
    old_hold: float | None,
    compare: bool,
    replay: bool,
    routers: tuple[str, ...],
    nodes: str | None,
    host: str | None,
    safety_radius: float | None,
    keep_logs: bool,
    fork_server: bool,
    transport: str,
    force: bool,
    no_progress: bool,
    **filter_flags: Any,
) -> None:
    """Fly FILE truly distributed: the leader, a plant and one OS process per drone.

    FILE is a scenario file or the built-in preset 'paper' / 'paper:N' (gain set N).
    Every node runs at the controller rate against the wall clock and talks over UDP
    datagrams on loopback (each drone hears only its in-neighbours' keys), or with
    --transport zenoh over Eclipse Zenoh (peer mode, explicit 127.0.0.1 endpoints); every
    message carries an HMAC-SHA256 tag under the swarm key.
    The plant process integrates the drones' true dynamics. With the safety filter
    ([safety] filter = "barrier" or --safety-filter barrier) the plant also sends each
    drone the states of the drones within its sensing radius, and each drone filters its
    own command before sending it (one that misses that message for a tick brakes).
    Writes DIR/swarm.nc (the same
    dataset as 'formflight run'), DIR/errors.{png,pdf}, DIR/paths.{png,pdf}, DIR/links.csv
    (per-link message statistics) and DIR/summary.txt, and prints the summary. Exit
    status 3 when two drones came closer than the safety radius, 4 when the tracking
    error did not converge (the files are written either way).

    Across machines (--router, --nodes/--host): each launcher runs its share of the nodes
    as clients of the Zenoh routers (start one with 'formflight router'); every launcher
    waits until all nodes are up; the one that runs the plant writes the results, the
    others print their nodes' statistics.
    """
    from .. import runtime as ln

    hold = _zero_after(zero_after, old_hold)
    sc, path = ln.resolve_scenario(file)
    sc = ln.swarm_settings(sc, duration, rate, safety_radius, filter_overrides(filter_flags))
    key, key_source = ln.resolve_key(key_env, path)
    parsed_kills = [ln.parse_kill(k, sc.n_drones) for k in kills]
    table = ln.load_swarm_table(path)
    plan = ln.plan_hosts(
        sc,
        table,
        ln.scenario_source(file, path),
        routers,
        nodes,
        host,
        [k.drone for k in parsed_kills],
        (stale_after, hold),
    )
    opts = ln.SwarmOptions(
        stale_after=stale_after,
        hold=hold,
        kills=parsed_kills,
        restart_after=restart_after,
        progress=not no_progress,
        keep_logs=keep_logs,
        hosts=plan,
        fork_server=fork_server,
        transport=cast(Any, transport),
    )
    ln.node_transport(transport, plan is not None)  # udp across machines: refused now
    if restart_after is not None and not (restart_after >= 0):
        raise ScenarioError("--restart-after", "must be >= 0 s")
    if restart_after is not None and not kills:
        raise ScenarioError("--restart-after", "restarts killed drones; add --kill DRONE@T")
    for name, value in (("--stale-after", stale_after), ("--zero-after", hold)):
        if not value > 0:
            raise ScenarioError(name, "must be > 0 s")
    warnings, diverged = ln.write_swarm_outputs(
        sc, key, key_source, opts, out or Path("results/swarm"), force, compare, replay
    )
    exit_if_unsafe(warnings, diverged)


@click.command()
@click.argument("results", metavar="RESULTS", type=click.Path(path_type=Path))
@click.argument("kept", metavar="KEPT...", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--compare", is_flag=True, help="Also run the sampled-data engine and compare.")
@click.option("--replay", is_flag=True, help="Also replay the run in lockstep and compare.")
@click.option("--no-progress", is_flag=True, help="Hide the progress notices.")
@stoppable
@friendly
def swarm_merge(
    results: Path, kept: tuple[Path, ...], compare: bool, replay: bool, no_progress: bool
) -> None:
    """Merge the node logs a launcher kept into the swarm results that lack them.

    RESULTS is the --out folder of the launcher that ran the plant; when some launcher's
    logs never reached it, it kept its own in RESULTS/logs. Each KEPT folder is a
    launcher's formflight-swarm-logs-HOST-SESSION (named in its error). The results
    (swarm.nc, figures, links.csv, summary.txt) are written again from all the logs, as
    if they had arrived in time; the flight's faults stay in the summary.
    """
    from ..runtime.merge import merge_logs
    from ..runtime.report import SwarmError

    try:
        merge_logs(results, list(kept), compare, replay, not no_progress)
    except SwarmError as exc:
        raise ScenarioError("swarm-merge", str(exc)) from None
