"""``formflight serve`` (``cli.server``, ``cli.client``), a real server on a Unix socket of
the test's own: a served command writes the files, output and exit status of a command run
by itself; signals reach it; a command of other numerics, or not served, runs by itself."""

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from formflight.results.output import load_dataset

ROOT = Path(__file__).resolve().parents[1]
PAPER = str(ROOT / "examples" / "paper.toml")
READY = re.compile(r"ready in [\d.]+ s, serving .* on (\S+) ")


def _env(runtime: Path, **more: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "FORMFLIGHT_SERVER"}
    return {**env, "XDG_RUNTIME_DIR": str(runtime), "MPLBACKEND": "Agg", **more}


def _wait_for(log: Path, pattern: str, timeout: float = 240.0) -> re.Match[str]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = re.search(pattern, log.read_text())
        if found:
            return found
        time.sleep(0.05)
    raise AssertionError(f"no {pattern!r} in the server's log:\n{log.read_text()}")


@pytest.fixture(scope="module")
def served():
    """A server of this module's own (its runtime folder), its log and its environment."""
    runtime = Path(tempfile.mkdtemp(prefix="ff-", dir="/tmp"))  # (a socket's path is short)
    log = runtime / "server.log"
    env = _env(runtime)
    with log.open("w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "formflight", "serve", "--idle", "600"],
            env=env, stdout=subprocess.DEVNULL, stderr=err,
        )  # fmt: skip
    try:
        socket_path = Path(_wait_for(log, READY.pattern).group(1))
        yield env, log, socket_path
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 0
    assert not socket_path.exists()  # removed as it ended
    assert "stopped" in log.read_text()
    shutil.rmtree(runtime)


def ff(env, *args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "formflight", *args],
        env=env, capture_output=True, text=True, timeout=300, cwd=cwd,
    )  # fmt: skip


def _served_lines(log: Path) -> list[str]:
    return re.findall(r"process \d+: formflight (.*) -> exit status (-?\d+)", log.read_text())


def test_a_served_run_writes_what_a_run_of_its_own_writes(served, tmp_path):
    env, log, socket_path = served
    assert oct(socket_path.stat().st_mode & 0o777) == "0o600"
    args = ["run", PAPER, "--mode", "sampled", "--duration", "3", "--no-progress"]
    before = len(_served_lines(log))
    mine = ff(env, *args, "--out", str(tmp_path / "served"))
    alone = ff({**env, "FORMFLIGHT_SERVER": "0"}, *args, "--out", str(tmp_path / "alone"))
    assert mine.returncode == alone.returncode, mine.stderr
    lines = _served_lines(log)
    assert len(lines) == before + 1 and lines[-1][0].startswith("run ")  # served, once
    assert int(lines[-1][1]) == mine.returncode
    assert mine.stderr.replace("/served/", "/alone/") == alone.stderr  # the "wrote" lines
    header = [line for line in mine.stdout.splitlines() if "wall s" not in line]
    assert [re.sub(r"\s+\S+$", "", x) for x in header] == [
        re.sub(r"\s+\S+$", "", x) for x in alone.stdout.splitlines() if "wall s" not in x
    ]  # the table, its wall times aside
    a, b = (load_dataset(tmp_path / d / "paper.nc") for d in ("served", "alone"))
    assert set(a.variables) == set(b.variables)
    for name in a.variables:
        assert a[name].values.tobytes() == b[name].values.tobytes(), name
    for figure in ("errors.png", "paths.png"):
        assert (tmp_path / "served" / figure).read_bytes() == (
            tmp_path / "alone" / figure
        ).read_bytes()


def test_exit_statuses_and_errors_are_the_command_s(served, tmp_path):
    env, log, _ = served
    missing = str(tmp_path / "no-such.toml")
    for args in (["check", missing], ["check", PAPER], ["-q", "check", PAPER]):
        mine, alone = ff(env, *args), ff({**env, "FORMFLIGHT_SERVER": "0"}, *args)
        assert (mine.returncode, mine.stdout, mine.stderr) == (
            alone.returncode,
            alone.stdout,
            alone.stderr,
        )
    assert [line[0] for line in _served_lines(log)][-3:] == [
        f"check {tmp_path / 'no-such.toml'}",
        f"check {PAPER}",
        f"-q check {PAPER}",
    ]


def test_ctrl_c_stops_the_served_command_as_its_own(served, tmp_path):
    """SIGINT to the caller reaches the command's process: one line, exit 130, no files."""
    env, log, _ = served
    out = tmp_path / "out"
    before = log.read_text().count("formflight run")
    proc = subprocess.Popen(
        [sys.executable, "-m", "formflight", "run", PAPER, "--mode", "sampled",
         "--duration", "100000", "--out", str(out), "--no-progress"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while log.read_text().count("formflight run") == before and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(2.0)  # into its flight
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert not out.exists() or not any(out.glob("*.nc"))
    assert _served_lines(log)[-1][1] == "130"


def test_a_caller_that_goes_away_hangs_up_its_command(served, tmp_path):
    env, log, _ = served
    proc = subprocess.Popen(
        [sys.executable, "-m", "formflight", "run", PAPER, "--mode", "sampled",
         "--duration", "100000", "--out", str(tmp_path / "out"), "--no-progress"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    pid = int(_wait_for(log, rf"process (\d+): formflight run {re.escape(PAPER)} .*100000 .*"
                        rf"{re.escape(str(tmp_path))}/out --no-progress\n").group(1))  # fmt: skip
    time.sleep(1.0)
    proc.kill()  # SIGKILL: nothing passed on
    proc.wait()
    _wait_for(log, rf"process {pid}: its caller has gone; sent SIGHUP")
    status = _wait_for(log, rf"process {pid}: formflight .* -> exit status (-?\d+)", 60)
    assert int(status.group(1)) == 128 + signal.SIGHUP  # stopped as by a closed terminal


def test_other_numerics_or_commands_run_by_themselves(served, tmp_path):
    """A variable that selects numerics (NPY_*) gives another identity: no server of its
    own, the command runs in its process; ``init`` is not served at all."""
    env, log, _ = served
    before = len(_served_lines(log))
    other = ff({**env, "NPY_FORMFLIGHT_TEST": "1"}, "check", PAPER)
    assert other.returncode == 0
    made = ff(env, "init", str(tmp_path / "mine.toml"))
    assert made.returncode == 0 and (tmp_path / "mine.toml").exists()
    assert len(_served_lines(log)) == before


def test_one_server_per_identity_and_an_idle_one_ends(served, tmp_path):
    env, _, socket_path = served
    second = ff(env, "serve", "--idle", "1")
    assert second.returncode == 2 and "already serves" in second.stderr
    deep = tmp_path / ("x" * 100)
    deep.mkdir(mode=0o700)
    too_long = ff(_env(deep), "serve", "--idle", "1")
    assert too_long.returncode == 2 and "set XDG_RUNTIME_DIR to a shorter folder" in too_long.stderr
    assert "warming" not in too_long.stderr  # refused before any work
    runtime = Path(tempfile.mkdtemp(prefix="ff-", dir="/tmp"))  # (a socket's path is short)
    try:
        short = ff(_env(runtime), "serve", "--idle", "1")
        assert short.returncode == 0, short.stderr
        assert "stopped" in short.stderr and not any(runtime.glob("formflight/*.sock"))
    finally:
        shutil.rmtree(runtime)
    shared = tmp_path / "shared"
    (shared / "formflight").mkdir(parents=True, mode=0o777)
    (shared / "formflight").chmod(0o777)
    refused = ff(_env(shared), "serve", "--idle", "1")
    assert refused.returncode == 2 and "only you may enter" in refused.stderr
    assert socket_path.exists()  # the first one untouched


def test_a_malformed_request_is_refused_and_leaks_nothing(served):
    """Garbage on the socket (not an object, too long, no descriptors): the server logs
    it, closes what came with it and goes on serving."""
    import socket as _socket

    from formflight.cli import client

    env, log, socket_path = served
    pid = int(re.search(r"formflight server (\d+) ", log.read_text()).group(1))
    before = len(os.listdir(f"/proc/{pid}/fd"))
    for body in (b"[]", b"{", b"\xff" * 8):
        with _socket.socket(_socket.AF_UNIX, _socket.SOCK_STREAM) as s:
            s.connect(str(socket_path))
            r, w = os.pipe()
            framed = len(body).to_bytes(4, "big") + body
            _socket.send_fds(s, [framed], [r, w, w])
            os.close(r)
            os.close(w)
            s.settimeout(30)
            assert client.receive(s)[0] in (None, {"refused": "an incomplete request"})
    time.sleep(0.5)
    assert len(os.listdir(f"/proc/{pid}/fd")) == before
    assert ff(env, "check", PAPER).returncode == 0  # still serving
    assert _served_lines(log)[-1][0] == f"check {PAPER}"


def test_a_file_name_of_any_bytes_is_the_command_s(served, tmp_path):
    env, _, _ = served
    odd = os.fsdecode(os.fsencode(str(tmp_path)) + b"/p\xff.toml")
    Path(odd).write_bytes(Path(PAPER).read_bytes())

    def raw(env, *args):
        cmd = [sys.executable, "-m", "formflight", *args]
        done = subprocess.run(cmd, env=env, capture_output=True, timeout=300)
        return done.returncode, done.stdout, done.stderr

    for args in (["check", odd], ["check", odd + "-missing"]):
        mine, alone = raw(env, *args), raw({**env, "FORMFLIGHT_SERVER": "0"}, *args)
        assert mine == alone and mine[0] in (0, 2)
