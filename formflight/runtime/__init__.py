"""The distributed swarm: one OS process per drone, the leader and the plant, over Zenoh.

From the wire up: ``messages`` (the authenticated wire format and the per-receiver gate),
``transport`` (in-process bus, Zenoh), ``agent`` (a drone's controller, the leader, the
plant model: no transport), ``records`` (the binary logs), ``nodes`` (the agents wired to
a transport and a log), ``lockstep`` (all nodes in one process: reference and replay),
``spec`` (what the launcher and its children share), ``child`` (a node process against
the wall clock), ``options`` and ``process`` (the launcher's inputs and its handle on a
child), ``launcher`` (``formflight swarm``), ``report`` and ``linkstats`` (the logs turned
into results); across machines ``hosts`` (which nodes this launcher runs, the routers) and
``rendezvous`` (the launchers' start barrier and log collection over the Zenoh routers).
"""

from typing import TYPE_CHECKING

from ..lazy import lazy_attributes

if TYPE_CHECKING:
    from .hosts import plan_hosts as plan_hosts
    from .hosts import scenario_source as scenario_source
    from .inputs import free_ports as free_ports
    from .inputs import load_swarm_table as load_swarm_table
    from .inputs import resolve_key as resolve_key
    from .inputs import resolve_scenario as resolve_scenario
    from .lockstep import Incarnation as Incarnation
    from .lockstep import Timing as Timing
    from .lockstep import run_lockstep as run_lockstep
    from .options import SwarmOptions as SwarmOptions
    from .options import node_transport as node_transport
    from .options import parse_kill as parse_kill
    from .options import swarm_settings as swarm_settings
    from .outputs import write_swarm_outputs as write_swarm_outputs
    from .spec import KEY_ENV as KEY_ENV

#: imported on first use: a node process (``runtime.child``) imports this package first
#: and needs none of the launcher's libraries (xarray, the report, the figures)
_LAZY = {
    "plan_hosts": ".hosts",
    "scenario_source": ".hosts",
    "free_ports": ".inputs",
    "load_swarm_table": ".inputs",
    "resolve_key": ".inputs",
    "resolve_scenario": ".inputs",
    "write_swarm_outputs": ".outputs",
    "Incarnation": ".lockstep",
    "Timing": ".lockstep",
    "run_lockstep": ".lockstep",
    "SwarmOptions": ".options",
    "parse_kill": ".options",
    "node_transport": ".options",
    "swarm_settings": ".options",
    "KEY_ENV": ".spec",
}

__getattr__ = lazy_attributes(__name__, _LAZY, globals())
