"""A swarm across machines: a Zenoh router, launchers that each run part of the nodes.

End to end on loopback: ``formflight router`` (or two routers linked by ``--connect``, each
launcher on its own) and two launcher process trees (one with the leader, the plant and
drones 1-2 via ``[[swarm.hosts]]``/``--host``, one with drones 3-5 via ``--nodes``) fly
the paper's five drones for 3 s at 50 Hz; the recorder's result is the sampled engine's
flight (exact when no message missed its deadline and no drone skipped a tick, as in
tests/test_swarm_plant.py; its one-process replay is exact whatever the timing), and the
routers' admin space shows every node declared only its own keys (checked here against
the graph, independently of the launcher's own check). Bad input is refused before any
process starts. The inputs, the launchers' messages, the routes check and the log
bundles are also tested on their own.
"""

import csv
import hashlib
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner, Result

from formflight.cli.main import main
from formflight.engines.sampled import simulate_sampled
from formflight.errors import ScenarioError
from formflight.results.output import load_dataset
from formflight.runtime.helper import Helper
from formflight.runtime.hosts import (
    NodeSet,
    check_partition,
    parse_endpoint,
    parse_nodes,
    plan_hosts,
)
from formflight.runtime.options import swarm_settings
from formflight.runtime.rendezvous import (
    Recorder,
    Routes,
    bundle,
    check_routes,
    rendezvous_name,
    seal,
    unbundle,
    unseal,
)
from formflight.runtime.report import SwarmError
from formflight.runtime.spec import node_keys
from formflight.runtime.transport import (
    ZenohTransport,
    open_session,
    router_config,
    router_credentials,
)
from formflight.scenario import SwarmKey, load_scenario, load_swarm_key, paper_scenario

ROOT = Path(__file__).resolve().parent.parent
KEY_HEX = "c3" * 32
ENV = {
    **os.environ,
    "PYTHONPATH": str(ROOT),
    "FORMFLIGHT_SWARM_KEY": KEY_HEX,
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
}
EXACT = 1e-9  # m: every input on time, the same arithmetic up to rounding
SWARM = "00000000000000aa"


def node_processes() -> set[int]:
    """The pids of the node processes of this checkout (the launcher puts it first on their
    PYTHONPATH; other checkouts' tests on the machine do not count)."""
    out = set()
    mine = f"PYTHONPATH={ROOT}".encode()
    for d in Path("/proc").iterdir():
        try:
            if not d.name.isdigit():
                continue
            if b"formflight.runtime.child" not in (d / "cmdline").read_bytes():
                continue
            if any(v.startswith(mine) for v in (d / "environ").read_bytes().split(b"\0")):
                out.add(int(d.name))
        except OSError:
            continue
    return out


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def scenario_file(tmp_path: Path, port: int, hosts: str) -> Path:
    text = (ROOT / "examples" / "paper.toml").read_text()
    f = tmp_path / "hosts.toml"
    f.write_text(f'{text}\n[swarm]\nrouters = ["tcp/127.0.0.1:{port}"]\n{hosts}')
    return f


HOSTS = '[[swarm.hosts]]\nname = "a"\nnodes = "leader,plant,1-2"\n'
HOSTS += '[[swarm.hosts]]\nname = "b"\nnodes = "3-5"\n'


# ---------------------------------------------------------------------------------------
# Inputs


def test_nodes_and_endpoints():
    ns = parse_nodes("leader, plant,1-3,5", 6, "--nodes")
    assert ns == NodeSet(True, True, frozenset({1, 2, 3, 5}))
    assert str(ns) == "leader,plant,1-3,5"
    assert ns.names() == ["leader", "plant", "drone-1", "drone-2", "drone-3", "drone-5"]
    for bad, says in (
        ("1-7", "1..6"),
        ("3-1", "low to high"),
        ("1,1", "twice"),
        ("pilot", "drone numbers"),
        ("", "empty"),
    ):
        with pytest.raises(ScenarioError, match=says) as e:
            parse_nodes(bad, 6, "--nodes")
        assert e.value.field == "--nodes"
    assert parse_endpoint(" tcp/10.0.0.1:7447 ", "--router") == "tcp/10.0.0.1:7447"
    assert parse_endpoint("tcp/pi-a.local:7447", "--router") == "tcp/pi-a.local:7447"
    assert parse_endpoint("tcp/[::1]:7447", "--router") == "tcp/[::1]:7447"
    for bad in ("10.0.0.1:7447", "udp/1.2.3.4:1", "tcp/host", "tcp/host:99999", "tcp/a b:1"):
        with pytest.raises(ScenarioError, match=r"tcp/HOST:PORT|1\.\.65535"):
            parse_endpoint(bad, "swarm.routers[0]")


def test_partition_of_the_hosts_table():
    ok = check_partition([("a", "leader,plant,1-2"), ("b", "3-5")], 5)
    assert ok["b"] == NodeSet(drones=frozenset({3, 4, 5}))
    with pytest.raises(ScenarioError, match="drone-2 also on host 'a'") as e:
        check_partition([("a", "leader,plant,1-2"), ("b", "2-5")], 5)
    assert e.value.field == "swarm.hosts[1].nodes"
    with pytest.raises(ScenarioError, match="no host runs plant, drone-5") as e:
        check_partition([("a", "leader,1-2"), ("b", "3-4")], 5)
    assert e.value.field == "swarm.hosts"
    with pytest.raises(ScenarioError, match="two hosts") as e:
        check_partition([("a", "leader,plant,1-2"), ("a", "3-5")], 5)
    assert e.value.field == "swarm.hosts[1].name"


def test_plan_of_one_launcher():
    sc = paper_scenario(1)
    hosts = (("a", "leader,plant,1-2"), ("b", "3-5"))
    table = SwarmKey(routers=("tcp/10.0.0.1:7447",), hosts=hosts)
    assert plan_hosts(sc, SwarmKey(), "paper", (), None, None) is None  # all on this machine
    p = plan_hosts(sc, table, "paper", (), None, "b")
    assert p is not None and p.routers == ("tcp/10.0.0.1:7447",) and not p.recorder
    assert p.local == NodeSet(drones=frozenset({3, 4, 5}))
    q = plan_hosts(sc, table, "paper", ("tcp/127.0.0.1:1",), "leader,plant,1-2", None)
    assert q is not None and q.recorder and q.routers == ("tcp/127.0.0.1:1",)
    assert q.plan == p.plan  # the same scenario and settings: the same plan
    assert plan_hosts(sc, table, "other", (), None, "b").plan != p.plan
    assert plan_hosts(sc, table, "paper", (), None, "b", settings=(0.3,)).plan != p.plan
    with pytest.raises(ScenarioError, match="runs on another launcher") as e:
        plan_hosts(sc, table, "paper", (), None, "b", killed=[1])
    assert e.value.field == "--kill"
    with pytest.raises(ScenarioError, match="not in") as e:
        plan_hosts(sc, table, "paper", (), None, "c")
    with pytest.raises(ScenarioError, match="--router") as e:
        plan_hosts(sc, SwarmKey(), "paper", (), "1-2", None)
    assert e.value.field == "--nodes"


def test_swarm_table_in_the_file(tmp_path):
    f = scenario_file(tmp_path, 7447, HOSTS)
    t = load_swarm_key(f)
    assert t.routers == ("tcp/127.0.0.1:7447",)
    assert t.hosts == (("a", "leader,plant,1-2"), ("b", "3-5"))
    bad = scenario_file(tmp_path, 7447, '[[swarm.hosts]]\nname = "a"\n')
    with pytest.raises(ScenarioError, match="nodes"):
        load_swarm_key(bad)


# ---------------------------------------------------------------------------------------
# The launchers' messages, the routes check, the log bundles


def test_launcher_messages_are_authenticated():
    key = bytes.fromhex(KEY_HEX)
    m = seal(key, {"kind": "start", "session": 7, "epoch": 1.5}, b"body")
    assert unseal(key, m) == ({"kind": "start", "session": 7, "epoch": 1.5}, b"body")
    assert unseal(bytes(32), m) is None  # another key
    for i in (0, 33, 40, len(m) - 1):  # any flipped byte: tag, length, header, body
        t = bytearray(m)
        t[i] ^= 1
        assert unseal(key, bytes(t)) is None
    assert unseal(key, m[:20]) is None
    assert rendezvous_name(key) != rendezvous_name(bytes(32))
    assert KEY_HEX[:16] not in rendezvous_name(key)


def test_routes_check_flags_a_non_neighbour():
    sc = paper_scenario(1)
    names = NodeSet.everything(5).names()
    own = Routes(readable=True)
    for name in names:
        role, _, i = name.partition("-")
        subs, pubs = node_keys(sc, SWARM, role, int(i) if i else None)
        own.subscribes[name], own.publishes[name] = set(subs), set(pubs)
    assert check_routes(sc, SWARM, own, names) == ([], [])
    # drone 5 hears only drone 3 in the paper's graph: drone 1's key is not its business
    own.subscribes["drone-5"].add(f"formflight/{SWARM}/drone/1")
    own.publishes["drone-4"].add(f"formflight/{SWARM}/state/4")
    own.strangers["f00d"] = {f"formflight/{SWARM}/drone/2"}
    own.subscribes["drone-2"].discard(f"formflight/{SWARM}/drone/1")
    bad, missing = check_routes(sc, SWARM, own, names)
    assert any("drone-5 subscribed to" in b and b.endswith("neighbours' keys") for b in bad)
    assert any("drone-4 declared a publisher on" in b for b in bad)
    assert any("f00d" in b for b in bad) and len(bad) == 3
    assert missing == [f"drone-2: formflight/{SWARM}/drone/1"]


def test_log_bundles_carry_only_the_helpers_logs(tmp_path):
    src, dst = tmp_path / "src", tmp_path / "dst"
    src.mkdir()
    dst.mkdir()
    for name in ("drone-3.0.ticks", "drone-3.0.json", "drone-4.1.recv", "plant.0.ticks"):
        (src / name).write_bytes(hashlib.sha256(name.encode()).digest() * 3)
    (src / "spec.json").write_text("{}")
    mine = NodeSet(drones=frozenset({3, 4}))
    data = bundle(src, mine)
    written = sorted(unbundle(data, dst, mine))
    assert written == ["drone-3.0.json", "drone-3.0.ticks", "drone-4.1.recv"]
    assert (dst / "drone-4.1.recv").read_bytes() == (src / "drone-4.1.recv").read_bytes()
    with pytest.raises(SwarmError, match="not a log of its nodes"):
        unbundle(data, dst, NodeSet(drones=frozenset({3})))  # drone 4's logs are not its
    evil = b"".join(
        [len(b"../x.0.log").to_bytes(2, "little"), b"../x.0.log", (1).to_bytes(8, "little"), b"x"]
    )
    with pytest.raises(SwarmError):
        unbundle(evil, dst, mine)
    assert not (tmp_path / "x.0.log").exists()


# ---------------------------------------------------------------------------------------
# Bad input on the command line: refused before anything starts


def _cli(*args: str, key: str | None = KEY_HEX) -> Result:
    """``formflight ARGS`` in this process (no interpreter start): exit code, stdout, stderr."""
    return CliRunner(env={"FORMFLIGHT_SWARM_KEY": key}).invoke(main, list(args))


def _swarm(*args: str) -> Result:
    return _cli("swarm", "--no-fork-server", *args)  # nodes found by their command line


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--router", "tcp/127.0.0.1:notaport", "--nodes", "1-2"], "--router: .*tcp/HOST:PORT"),
        (["--router", "tcp/127.0.0.1:7447", "--nodes", "1-9"], "--nodes: 1-9: drones are"),
        (["--nodes", "1-2"], "--nodes: runs part of a swarm across machines"),
        (["--router", "tcp/127.0.0.1:7447", "--nodes", "3-5", "--kill", "1@1"], "--kill: drone 1"),
    ],
)
def test_bad_command_lines(tmp_path, args, says):
    before = node_processes()
    res = _swarm("paper", "--duration", "1", "--out", str(tmp_path / "o"), *args)
    assert res.exit_code == 2, res.stderr
    assert re.search(says, res.stderr), res.stderr
    assert "flying" not in res.stderr and not (tmp_path / "o").exists()
    assert node_processes() <= before  # nothing was started


def test_bad_hosts_tables(tmp_path):
    overlap = '[[swarm.hosts]]\nname = "a"\nnodes = "leader,plant,1-3"\n'
    overlap += '[[swarm.hosts]]\nname = "b"\nnodes = "3-5"\n'
    res = _swarm(str(scenario_file(tmp_path, 7447, overlap)), "--host", "b")
    assert res.exit_code == 2
    assert "swarm.hosts[1].nodes: drone-3 also on host 'a'" in res.stderr, res.stderr
    missing = '[[swarm.hosts]]\nname = "a"\nnodes = "leader,1-3"\n'
    res = _swarm(str(scenario_file(tmp_path, 7447, missing)), "--host", "a")
    assert res.exit_code == 2 and "no host runs plant, drone-4, drone-5" in res.stderr


def test_bad_router_in_the_file(tmp_path):
    f = scenario_file(tmp_path, 7447, HOSTS)
    f.write_text(f.read_text().replace('"tcp/127.0.0.1:7447"', '"10.0.0.1:7447"'))
    res = _swarm(str(f), "--host", "b")
    assert res.exit_code == 2 and "swarm.routers[0]: '10.0.0.1:7447'" in res.stderr, res.stderr


def test_router_admits_only_the_swarms_clients():
    """A real router in this process: a client with the key's credentials gets a session,
    one with another key's is refused at the handshake."""
    port = free_port()
    key = bytes.fromhex(KEY_HEX)
    creds = router_credentials(key)
    router = open_session(
        lambda d: router_config([f"tcp/127.0.0.1:{port}"], (), d, creds), ":".join(creds)
    )
    try:
        ok = ZenohTransport(None, routers=[f"tcp/127.0.0.1:{port}"], credentials=creds)
        assert ok.peers() == 1
        ok.close()
        with pytest.raises(Exception, match="Unable to connect"):
            ZenohTransport(
                None, routers=[f"tcp/127.0.0.1:{port}"], credentials=router_credentials(bytes(32))
            )
    finally:
        router.close()


def test_rendezvous_welcomes_refuses_and_aborts():
    """The recorder and helpers over a real router (in this process): a helper is welcomed
    into the recorder's session; one that claims another's nodes or flies another plan is
    refused with the reason; a helper's abort before the start stops the recorder."""
    port = free_port()
    key = bytes.fromhex(KEY_HEX)
    creds = router_credentials(key)
    router = open_session(
        lambda d: router_config([f"tcp/127.0.0.1:{port}"], (), d, creds), ":".join(creds)
    )
    sc = paper_scenario(1)
    table = SwarmKey(routers=(f"tcp/127.0.0.1:{port}",))

    def plan(nodes, source="paper"):
        return plan_hosts(sc, table, source, (), nodes, None)

    rec = Recorder(sc, key, plan("leader,plant,1-2"))
    stop = threading.Event()
    errors = []

    def serve():
        while not stop.is_set():
            try:
                rec.poll(None)
            except SwarmError as exc:
                errors.append(str(exc))
                return
            time.sleep(0.02)

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    helpers = []
    try:
        ok = Helper(sc, key, plan("3-4"), timeout=20)
        helpers.append(ok)
        assert ok.session == rec.session
        assert rec.missing() == ["drone-5"]
        with pytest.raises(SwarmError, match="drone-2, drone-4 already run by"):
            helpers.append(Helper(sc, key, plan("2,4-5"), timeout=20))
        with pytest.raises(SwarmError, match="another plan"):
            helpers.append(Helper(sc, key, plan("5", source="other"), timeout=20))
        with pytest.raises(SwarmError, match="no Zenoh router reachable"):  # another key
            helpers.append(Helper(sc, bytes(32), plan("5"), timeout=5))
        ok.abort("stopped by SIGINT")
        server.join(10)
        assert errors and "gave up: stopped by SIGINT" in errors[0]
    finally:
        stop.set()
        rec.close()
        for h in helpers:
            h.close()
        router.close()


def test_router_command_needs_a_key():
    res = _cli("router", "--listen", "tcp/127.0.0.1:1", key=None)
    assert res.exit_code == 2 and "--open" in res.stderr, res.stderr
    res = _cli("router", "--print-dictionary")
    assert res.exit_code == 0
    assert res.stdout.strip() == ":".join(router_credentials(bytes.fromhex(KEY_HEX)))
    assert KEY_HEX not in res.stdout


def test_unreachable_router_is_a_clear_error(tmp_path):
    port = free_port()  # nobody listens there
    res = _swarm("paper", "--duration", "1", "--router", f"tcp/127.0.0.1:{port}", "--nodes", "3-5")
    assert res.exit_code != 0
    assert "no Zenoh router reachable" in res.stderr, res.stderr


# ---------------------------------------------------------------------------------------
# End to end: a router and two launchers


def start_router(port: int, *link: int) -> subprocess.Popen:
    """``formflight router`` on ``port``, linked to the routers on ``link``, once listening."""
    cmd = [sys.executable, "-m", "formflight", "router", "--listen", f"tcp/127.0.0.1:{port}"]
    for other in link:
        cmd += ["--connect", f"tcp/127.0.0.1:{other}"]
    router = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV
    )
    assert router.stdout is not None and "listening on" in router.stdout.readline()
    return router


@pytest.fixture(scope="module", params=["one router", "two linked routers"])
def flight(request, tmp_path_factory):
    """Launcher a (leader, plant, drones 1-2; the routers of the file's [swarm] table) and
    launcher b (drones 3-5, ``--router``): on one router, or each on its own router with
    the two linked (``formflight router --connect``), as on two sites."""
    tmp = tmp_path_factory.mktemp("hosts")
    port = free_port()
    f = scenario_file(tmp, port, HOSTS)
    out = tmp / "out"
    before = node_processes()
    routers = [start_router(port)]
    b_router: list[str] = []  # launcher b: the file's router, or its own
    common = ["--duration", "3", "--rate", "50", "--no-progress", "--no-fork-server"]
    try:
        if request.param == "two linked routers":
            b_port = free_port()
            routers.append(start_router(b_port, port))
            b_router = ["--router", f"tcp/127.0.0.1:{b_port}"]
        cmd = [sys.executable, "-m", "formflight", "swarm", str(f), *common]
        a = subprocess.Popen(
            [*cmd, "--host", "a", "--out", str(out), "--replay"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=ENV,
            start_new_session=True,
        )
        b = subprocess.Popen(
            [*cmd, *b_router, "--nodes", "3-5"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=ENV,
            start_new_session=True,
        )
        a_out, a_err = a.communicate(timeout=300)
        b_out, b_err = b.communicate(timeout=120)
    finally:
        for router in routers:
            router.terminate()
        for router in routers:
            router.wait(10)
    return f, out, (a.returncode, a_out, a_err), (b.returncode, b_out, b_err), routers, before


def test_two_launchers_fly_the_engines_flight(flight):
    f, out, (arc, a_out, a_err), (brc, b_out, b_err), _, _ = flight
    assert arc == 0, a_err[-3000:]
    assert brc == 0, b_err[-3000:]
    ds = load_dataset(out / "swarm.nc")
    sc = swarm_settings(load_scenario(f), 3, 50)
    eng = simulate_sampled(sc)
    d = float(np.nanmax(np.linalg.norm(ds["p"].values - eng["p"].values, axis=-1)))
    with open(out / "links.csv") as fh:
        misses = sum(int(r["deadline_misses"]) for r in csv.DictReader(fh))
    if misses == 0 and not ds["skipped"].values.any():  # every input on time, every tick
        assert d < EXACT, d
    else:  # a loaded box: late messages change what was used (one tick old each), a little
        assert d < 5.0, (d, misses)
    # whatever the timing, the run is the law applied to what each node used: the
    # one-process replay with the recorded inputs is the flight bit for bit
    text = (out / "summary.txt").read_text()
    (line,) = [x for x in text.splitlines() if "|p_distributed - p_replay|" in x]
    assert [float(v) for v in re.findall(r"\d+: ([0-9.e+-]+)", line)] == [0.0] * 5, line
    # every drone's alpha and phat came back from the other launcher's logs
    assert np.isfinite(ds["alpha"].values).all() and np.isfinite(ds["p_hat"].values).all()
    assert "launcher on " in a_out and "joined with 3-5" in a_out
    assert "logs of the launcher on " in a_out and "(3-5) received" in a_out
    # the other launcher printed its own nodes' statistics, not the results
    assert "this launcher's nodes (3-5)" in b_out
    assert all(f"drone-{i} " in b_out for i in (3, 4, 5)) and "drone-1 " not in b_out
    assert "the launcher that runs the plant writes the results" in b_err


def test_no_node_declared_a_non_neighbours_keys(flight):
    """The routers' view (in the summary) against the graph, computed here."""
    out = flight[1]
    sc = paper_scenario(1)
    A = sc.graph.adjacency
    text = (out / "summary.txt").read_text()
    assert "(all within its own keys)" in text and "VIOLATION" not in text
    seen = {}
    line = re.compile(r"^  (leader|plant|drone-\d)\s+subscribes (.*); publishes (.*)$", re.M)
    for m in line.finditer(text):
        seen[m.group(1)] = (set(m.group(2).split()) - {"-"}, set(m.group(3).split()))
    assert len(seen) == 7
    for i in range(1, 6):
        want = {f"drone/{j}" for j in range(1, 6) if A[i, j]} | {f"state/{i}"}
        if A[i, 0]:
            want.add("leader")
        assert seen[f"drone-{i}"][0] == want, (i, seen[f"drone-{i}"])
        assert seen[f"drone-{i}"][1] <= {f"control/{i}", f"drone/{i}"}
    assert seen["leader"] == (set(), {"leader"})
    assert seen["plant"][0] == {f"control/{i}" for i in range(1, 6)}


def test_router_stops_on_sigterm_and_no_node_is_left(flight):
    routers, before = flight[-2], flight[-1]
    assert [router.returncode for router in routers] == [0] * len(routers)
    end = time.monotonic() + 20.0
    while node_processes() - before and time.monotonic() < end:
        time.sleep(0.1)
    assert node_processes() - before == set()
