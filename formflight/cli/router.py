"""``formflight router``: a Zenoh router for a swarm across machines."""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path
from typing import Any

import click

from .exits import friendly


@click.command("router")
@click.option(
    "--listen",
    "listen",
    multiple=True,
    metavar="tcp/HOST:PORT",
    help="Endpoint to listen on (repeatable) [default: tcp/0.0.0.0:7447].",
)
@click.option(
    "--connect",
    "connect",
    multiple=True,
    metavar="tcp/HOST:PORT",
    help="Another router to link with (repeatable): the swarm's routers form one network.",
)
@click.option(
    "--key-env",
    default=None,
    metavar="VAR",
    help="Read the swarm key (hex) from $VAR [default: the scenario file's [swarm] "
    "key_env/key with --scenario, else $FORMFLIGHT_SWARM_KEY]: only clients holding it "
    "are accepted.",
)
@click.option(
    "--scenario",
    "scenario",
    default=None,
    metavar="FILE",
    help="Take the swarm key the way 'formflight swarm FILE' does.",
)
@click.option(
    "--open",
    "open_",
    is_flag=True,
    help="Without a key: accept every client (the messages are still authenticated by "
    "the nodes, but anyone who reaches the port can join the router).",
)
@click.option(
    "--print-dictionary",
    is_flag=True,
    help="Print the user:password line a zenohd router needs in its "
    "transport/auth/usrpwd/dictionary_file for this key, and exit.",
)
@friendly
def router_cmd(
    listen: tuple[str, ...],
    connect: tuple[str, ...],
    key_env: str | None,
    scenario: str | None,
    open_: bool,
    print_dictionary: bool,
) -> None:
    """Run a Zenoh router for 'formflight swarm --router' until Ctrl-C or SIGTERM.

    Every node and launcher of a swarm across machines is a Zenoh client of a router;
    clients must authenticate with the credentials derived from the swarm key (Zenoh
    user/password; a client without them is refused at the handshake). The router's
    admin space is readable by its clients: the launcher that runs the plant checks there
    that every node subscribes only to its neighbours' keys. An existing zenohd works as
    well (see docs/swarm.md).
    """
    from ..errors import ScenarioError
    from ..runtime import KEY_ENV, resolve_key
    from ..runtime.hosts import parse_endpoint
    from ..runtime.transport import open_session, router_config, router_credentials

    eps = [parse_endpoint(e, "--listen") for e in listen] or ["tcp/0.0.0.0:7447"]
    links = [parse_endpoint(e, "--connect") for e in connect]
    has_key = bool(key_env or scenario or os.environ.get(KEY_ENV))
    if not has_key and not open_:
        raise ScenarioError(
            "--key-env",
            f"give the swarm key (--key-env VAR, --scenario FILE or ${KEY_ENV}) so that only "
            "the swarm's nodes are accepted, or --open to accept every client",
        )
    creds = None
    if has_key:
        key, _ = resolve_key(key_env, Path(scenario) if scenario else None)
        creds = router_credentials(key)
    if print_dictionary:
        if creds is None:
            raise ScenarioError("--print-dictionary", "needs the swarm key")
        click.echo(":".join(creds))
        return
    session = open_session(
        lambda d: router_config(eps, links, d, creds), None if creds is None else ":".join(creds)
    )
    stop = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        auth = "clients authenticated by the swarm key" if creds else "OPEN: every client"
        click.echo(f"formflight router {session.info.zid()} listening on {', '.join(eps)} ({auth})")
        for e in links:
            click.echo(f"  linking with the router at {e}")
        click.echo("Ctrl-C to stop", err=True)
        while not stop.wait(0.5):
            pass
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        session.close()
    click.echo("router stopped", err=True)
