"""``formflight swarm`` end to end: real processes over Zenoh on loopback.

Short flights at 50 Hz (the box has two cores): a drone killed and restarted mid-flight,
Ctrl-C, and a crash of the launcher. After each, no node process may remain and nothing
may be left in /dev/shm. The assertions read the times the launcher reports (kill,
restart, rejoin) instead of assuming them, and wait on conditions with generous timeouts,
so that they hold on a loaded two-core machine.
"""

import csv
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from formflight.results.output import load_dataset

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def node_processes() -> dict[int, int]:
    """pid -> parent pid of every formflight node process on the machine."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes()
            stat = (d / "stat").read_text()
        except OSError:
            continue
        if b"formflight.runtime.child" in cmd:
            out[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    return out


def shm() -> set[str]:
    """Zenoh's shared-memory segments (``*.zenoh``; other programs' files do not count)."""
    return {f for f in os.listdir("/dev/shm") if f.endswith(".zenoh")}


def wait_gone(pids, timeout=20.0) -> set[int]:
    end = time.monotonic() + timeout
    left = set(pids)
    while left and time.monotonic() < end:
        left = {p for p in left if Path(f"/proc/{p}").exists() and not _zombie(p)}
        time.sleep(0.1)
    return left


def _zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("swarm")
    before_shm, before_nodes = shm(), set(node_processes())
    cmd = [
        sys.executable,
        "-m",
        "formflight",
        "swarm",
        "paper",
        "--no-fork-server",  # the node processes are found as the launcher's children
        "--duration",
        "6",
        "--rate",
        "50",
        "--kill",
        "2@1.5",
        "--restart-after",
        "1",
        "--replay",
        "--keep-logs",
        "--no-progress",
        "--out",
        str(out),
    ]
    res = subprocess.run(cmd, cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=240)
    return res, out, before_shm, before_nodes


def test_kept_logs_are_inside_out(killed_run):
    res, out, _, _ = killed_run
    logs = out / "logs"
    assert f"kept the node processes' logs in {logs}" in res.stderr
    names = {p.name for p in logs.iterdir()}
    assert {"drone-1.0.log", "plant.0.log", "leader.0.log"} <= names
    assert "drone-2.1.log" in names  # the restarted incarnation's too
    assert f"raw logs kept in {logs}" in (out / "summary.txt").read_text()


def test_each_node_logs_where_its_start_up_went(killed_run):
    _, out, _, _ = killed_run
    logs = out / "logs"
    for name in ("leader.0", "plant.0", "drone-1.0", "drone-2.1"):
        assert (
            "s after spawn (interpreter, imports), session open in"
            in (logs / f"{name}.log").read_text()
        ), name
        steps = json.loads((logs / f"{name}.json").read_text())["startup_s"]
        assert set(steps) == {"spawn", "session", "node", "links"}
        assert all(0 <= v < 240 for v in steps.values()), steps


def test_a_node_process_imports_none_of_the_launchers_libraries():
    """Nor the safety filter's (scipy's optimize and spatial: ~0.5 s), loaded only when a
    scenario flies the filter."""
    code = (
        "import sys, formflight.runtime.child\n"
        "print(sorted(m for m in ('xarray', 'pandas', 'matplotlib', 'dask', 'tqdm', 'click',"
        " 'scipy.optimize', 'formflight.runtime.sensing') if m in sys.modules))"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_killed_drone_is_survived_reported_and_rejoins(killed_run):
    res, out, _, _ = killed_run
    assert res.returncode == 0, res.stderr[-3000:]
    summary = (out / "summary.txt").read_text()
    assert summary.strip() == res.stdout.strip()
    assert re.search(r"drone-2 killed \(SIGKILL, injected\)", summary)
    assert re.search(r"drone-2 restarted \(incarnation 1", summary)
    assert re.search(r"drone-2 \(restart 1\) rejoined", summary)
    assert "UNEXPECTED" not in summary
    # every incarnation flew the compiled period (runtime.lean); the killed one wrote no
    # metadata to say so
    loops = (
        "5 compiled (runtime.lean), 0 Python (runtime.loops), 1 not known (killed before its end)"
    )
    assert f"drone processes' loops: {loops}" in summary
    ds = load_dataset(out / "swarm.nc")
    assert ds.attrs["mode"] == "distributed"
    assert ds.attrs["drone_loops"] == loops
    t = ds["time"].values
    alpha = ds["alpha"].values
    others = [0, 2, 3, 4]  # drones 1, 3, 4, 5 were never down
    assert np.isfinite(alpha[:, others]).all()
    assert np.isfinite(ds["p"].values).all() and np.isfinite(ds["e"].values).all()
    events = {what: at for at, what, *_ in json.loads(ds.attrs["events"])}
    killed = next(at for what, at in events.items() if "sent SIGKILL" in what)
    rejoined = next(at for what, at in events.items() if "rejoined" in what)
    assert killed >= 1.5 and rejoined > killed + 1.0
    assert np.isnan(alpha[(t > killed + 0.1) & (t < killed + 1.0), 1]).all()  # down ...
    assert np.isfinite(alpha[t > rejoined + 0.2, 1]).all()  # ... and back
    assert not ds["skipped"].values[np.isnan(alpha[..., 0])].any()
    # its out-links were named silent in flight, within --stale-after (0.2 s) and a period
    # or two of the kill
    for link in ("2->3", "2->4"):
        silent = next(at for what, at in events.items() if what.startswith(f"link {link} silent"))
        assert killed < silent < killed + 0.8, (link, silent, killed)
    # drone 1 does not depend on drone 2: it kept converging
    e1 = np.linalg.norm(ds["e"].values[:, 0], axis=-1)
    assert e1[-1] < 0.5 * e1[0]
    for f in ("errors.png", "errors.pdf", "paths.png", "paths.pdf", "links.csv"):
        assert (out / f).stat().st_size > 0


def test_link_statistics(killed_run):
    res, out, _, _ = killed_run
    rows = {r["link"]: r for r in csv.DictReader((out / "links.csv").open())}
    graph = ["leader->1", "1->2", "1->3", "2->3", "2->4", "3->5"]
    assert set(graph) <= set(rows)
    for link in graph:  # every graph message carries phi + 3 = 7 numbers, 124 bytes
        assert int(rows[link]["numbers"]) == 7
        assert int(rows[link]["bytes"]) == 124
        assert int(rows[link]["received"]) > 0
    assert int(rows["plant->1"]["numbers"]) == 6 and int(rows["1->plant"]["numbers"]) == 3
    # drone 2's out-neighbours held it and flagged it stale while it was down
    assert int(rows["2->3"]["stale_ticks"]) > 0 and int(rows["2->4"]["stale_ticks"]) > 0
    # (drone 1 is never down; a loaded box may delay it a few ticks, not a second)
    assert int(rows["1->3"]["stale_ticks"]) < int(rows["2->3"]["stale_ticks"])
    assert int(rows["2->3"]["sent"]) < int(rows["1->3"]["sent"])
    for r in rows.values():
        assert float(r["lat_p50_ms"]) < 200.0
    summary = res.stdout
    assert "communication per drone" in summary and "full-info" in summary


def test_difference_from_the_engine_is_the_message_timing(killed_run):
    """The one-process replay, fed exactly the messages each node used, is the run."""
    res, _, _, _ = killed_run
    line = next(s for s in res.stdout.splitlines() if "p_distributed - p_replay" in s)
    diffs = [float(x) for x in re.findall(r"\d: ([0-9.e+-]+)", line)]
    assert len(diffs) == 5 and max(diffs) <= 1e-9
    assert "p_distributed - p_engine" in res.stdout


def test_no_orphans_and_nothing_in_dev_shm(killed_run):
    _, _, before_shm, before_nodes = killed_run
    assert wait_gone(set(node_processes()) - before_nodes, timeout=20) == set()
    assert shm() - before_shm == set()


KEY_HEX = "5e" * 32


def check_child_environment(pid: int) -> None:
    """A node process has the key nowhere in its environment or on its command line, and
    only the variables :func:`formflight.runtime.spec.child_env` lets through."""
    from formflight.runtime.spec import CHILD_ENV_NAMES, CHILD_ENV_PREFIXES, CHILD_ENV_SET

    environ = Path(f"/proc/{pid}/environ").read_bytes()
    cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    for blob in (environ, cmdline):
        assert KEY_HEX.encode() not in blob.lower()
        assert bytes.fromhex(KEY_HEX) not in blob
    names = {v.split(b"=", 1)[0].decode() for v in environ.split(b"\0") if v}
    allowed = CHILD_ENV_NAMES | CHILD_ENV_SET
    assert {n for n in names if n not in allowed and not n.startswith(CHILD_ENV_PREFIXES)} == set()
    assert "MY_SWARM_KEY" not in names and "PYTHONPATH" in names


def _start(tmp_path):
    before_shm, before_nodes = shm(), set(node_processes())
    # the launcher's run folder in a temporary folder of this test's own (not /tmp, where
    # other runs on the machine make theirs)
    tmp = Path(tempfile.mkdtemp(prefix="formflight-test-"))
    cmd = [sys.executable, "-m", "formflight", "swarm", "paper", "--duration", "60"]
    cmd += ["--no-fork-server"]  # the node processes are found as the launcher's children
    cmd += ["--rate", "50", "--no-progress", "--no-compare", "--out", str(tmp_path)]
    cmd += ["--key-env", "MY_SWARM_KEY"]
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        # a variable the allowlist would pass, holding the key: dropped all the same
        env={
            **ENV,
            "MY_SWARM_KEY": KEY_HEX,
            "NUMBA_NOT_A_SETTING": KEY_HEX.upper(),
            "TMPDIR": str(tmp),
        },
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # as in a terminal: pytest may itself run with SIGINT ignored (a background job)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    end = time.monotonic() + 90
    kids: set[int] = set()
    while time.monotonic() < end and proc.poll() is None:
        kids = {p for p, pp in node_processes().items() if pp == proc.pid}
        mine = set(tmp.glob("formflight-swarm-*"))
        if len(kids) == 7 and any((d / "drone-5.0.ticks").exists() for d in mine):
            break
        time.sleep(0.2)
    assert len(kids) == 7, "the swarm did not start"
    for pid in kids:  # the key travels through a pipe: not in any environment or argv
        check_child_environment(pid)
    time.sleep(1.0)
    return proc, kids, before_shm, before_nodes, mine


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "SIGTERM"])
def test_ctrl_c_stops_every_child(tmp_path, sig):
    proc, kids, before_shm, before_nodes, run_dirs = _start(tmp_path)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, err[-2000:]
    assert f"stopped by {signal.Signals(sig).name}; nothing was written" in err
    assert "Traceback" not in err
    assert wait_gone(kids) == set()
    assert wait_gone(set(node_processes()) - before_nodes) == set()
    assert shm() - before_shm == set()
    assert list(tmp_path.iterdir()) == []  # no file, no staging folder left
    assert not any(d.exists() for d in run_dirs)


def test_launcher_crash_stops_every_child(tmp_path):
    proc, kids, before_shm, before_nodes, run_dirs = _start(tmp_path)
    proc.kill()  # no cleanup code runs in the launcher
    proc.communicate(timeout=10)
    assert wait_gone(kids, timeout=20) == set()  # each child noticed on its own
    assert wait_gone(set(node_processes()) - before_nodes) == set()
    assert shm() - before_shm == set()
    end = time.monotonic() + 20  # the run folder went too
    while any(d.exists() for d in run_dirs) and time.monotonic() < end:
        time.sleep(0.1)
    assert run_dirs and not any(d.exists() for d in run_dirs)


def test_key_sources_and_precedence(tmp_path, monkeypatch):
    from formflight.errors import ScenarioError
    from formflight.runtime import KEY_ENV, resolve_key

    monkeypatch.delenv(KEY_ENV, raising=False)
    key, where = resolve_key(None, None)
    assert len(key) == 32 and "generated" in where
    assert resolve_key(None, None)[0] != key  # a fresh key per run
    monkeypatch.setenv(KEY_ENV, "ab" * 16)
    assert resolve_key(None, None) == (bytes.fromhex("ab" * 16), f"environment ${KEY_ENV}")
    toml = tmp_path / "s.toml"
    toml.write_text('[swarm]\nkey = "' + "cd" * 20 + '"\n')
    assert resolve_key(None, toml)[0] == bytes.fromhex("cd" * 20)
    toml.write_text('[swarm]\nkey_env = "OTHER_KEY"\n')
    monkeypatch.setenv("OTHER_KEY", "ef" * 16)
    assert resolve_key(None, toml)[0] == bytes.fromhex("ef" * 16)
    monkeypatch.setenv("MINE", "01" * 16)
    assert resolve_key("MINE", toml)[0] == bytes.fromhex("01" * 16)  # the option wins
    for bad in ("", "xyz", "ab" * 8 + "c", "ab" * 15):
        monkeypatch.setenv("MINE", bad)
        with pytest.raises(ScenarioError):
            resolve_key("MINE", None)


def test_scenario_argument(tmp_path):
    from click.testing import CliRunner

    from formflight import runtime
    from formflight.cli import main
    from formflight.errors import ScenarioError

    sc, path = runtime.resolve_scenario("paper:3")
    assert path is None and sc.gains.kappa[0] == 2.0
    res = CliRunner().invoke(main, ["swarm", "no/such/file.toml", "--no-progress"])
    assert res.exit_code == 2 and "no such file" in res.output
    res = CliRunner().invoke(main, ["swarm", "paper", "--kill", "9@1"])
    assert res.exit_code == 2 and "out of range" in res.output

    examples = Path(__file__).resolve().parents[1] / "examples"
    from_file, where = runtime.resolve_scenario(str(examples / "paper.toml"))
    assert where == examples / "paper.toml" and from_file.n_drones == 5
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 1\n")
    with pytest.raises(ScenarioError):  # a file goes through the scenario-file checks
        runtime.resolve_scenario(str(bad))
    s = runtime.swarm_settings(sc, 3.0, 50.0).simulation
    assert (s.mode, s.rate_hz, s.duration) == ("sampled", 50.0, 3.0)
    assert round(s.sample_interval * 50, 9) == round(s.sample_interval * 50)


def test_the_summary_says_what_wall_time_holds(killed_run):
    res = killed_run[0]
    note = re.search(
        r"wall s of the distributed run: ([\d.]+) = ([\d.]+) s of flight in real time "
        r"\+ ([\d.]+) s starting its 7 processes",
        res.stdout,
    )
    assert note, res.stdout[-3000:]
    wall, flight, rest = map(float, note.groups())
    assert flight == 6.0 and abs(wall - flight - rest) < 0.02
    assert "the lockstep replay is not timed (0)" in res.stdout


def test_zero_after_and_its_old_name(tmp_path):
    """--zero-after S (the plant's hold of a silent drone's control) was --hold, which
    clashed with [network] hold: the old name still works, with a notice."""
    from click.testing import CliRunner

    from formflight.cli import main

    run = CliRunner()
    res = run.invoke(main, ["swarm", "paper", "--zero-after", "0", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "--zero-after: must be > 0 s" in res.output
    res = run.invoke(main, ["swarm", "paper", "--hold", "0", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "--zero-after: must be > 0 s" in res.output
    assert "--hold S is now --zero-after S" in res.output
    res = run.invoke(main, ["swarm", "paper", "--hold", "1", "--zero-after", "1"])
    assert res.exit_code == 2 and "give only --zero-after" in res.output
    assert "--hold" not in run.invoke(main, ["swarm", "--help"]).output
