"""Kept logs and the launcher's janitor, without a flight: the kept folder's format is
read back as written and refused when it is not one; links found silent in flight are
named once and then counted; a janitor whose launcher vanished
(its pipe closed without ``done``) waits for the node processes, keeps the logs where it
was told, names the death as a fault and removes the run folder; told ``done`` it leaves
everything alone."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from formflight.runtime.janitor import Janitor
from formflight.runtime.kept import (
    META,
    KeptMeta,
    Missing,
    keep,
    kept_folder,
    log_files,
    read_meta,
)
from formflight.runtime.report import SwarmError
from formflight.runtime.silence import Silences
from formflight.runtime.spec import child_env

ROOT = str(Path(__file__).resolve().parent.parent)


def _run_dir(tmp: Path) -> Path:
    run = tmp / "formflight-swarm-test"
    run.mkdir()
    for name in ("drone-3.0.ticks", "drone-3.0.recv", "drone-3.0.json", "drone-4.1.log"):
        (run / name).write_bytes(name.encode() * 3)
    (run / "spec.json").write_text("{}")
    (run / "scenario.pkl").write_bytes(b"not a log")
    return run


def _meta(**kw: object) -> KeptMeta:
    base: dict[str, object] = {"session": 0x1234ABCD, "host": "b", "nodes": "3-4"}
    return KeptMeta(**{**base, **kw})  # type: ignore[arg-type]


def test_a_kept_folder_reads_back_as_written(tmp_path: Path) -> None:
    run = _run_dir(tmp_path)
    meta = _meta(
        events=[(1.5, "drone-3 silent", False), (2.0, "lost the recorder", True)],
        failures=["lost the recorder"],
        missing=[Missing("c", "5", 3.25)],
    )
    dest = keep(run, kept_folder(tmp_path, "b", meta.session), meta)
    assert dest.name == "formflight-swarm-logs-b-000000001234abcd"
    assert set(log_files(dest)) == {
        "drone-3.0.ticks",
        "drone-3.0.recv",
        "drone-3.0.json",
        "drone-4.1.log",
    }
    assert not (dest / "scenario.pkl").exists() and not (dest / "spec.json").exists()
    assert (dest / "drone-3.0.ticks").read_bytes() == (run / "drone-3.0.ticks").read_bytes()
    back = read_meta(dest)
    assert back == meta
    assert back.missing[0].fault().startswith("the logs of the launcher on c (5) never arrived")
    # kept again (a later, fuller copy of the same run): replaced; another run's: refused
    keep(run, dest, _meta(failures=["more"]))
    assert read_meta(dest).failures == ["more"]
    with pytest.raises(SwarmError, match="not this run's kept logs"):
        keep(run, dest, _meta(session=99))


@pytest.mark.parametrize(
    "content, match",
    [
        (None, "has no launcher.json"),
        ("{", "not a formflight kept-logs file"),
        (json.dumps({"format": 7, "session": 1, "host": "b", "nodes": "1"}), "not format 1"),
        (json.dumps({"format": 1, "session": "x", "host": "b", "nodes": "1"}), "session"),
        (json.dumps({"format": 1, "host": "b"}), "not a formflight kept-logs file"),
        ("[" * 100_000 + "]" * 100_000, "not a formflight kept-logs file"),
    ],
)
def test_a_folder_that_is_not_kept_logs_is_refused(
    tmp_path: Path, content: str | None, match: str
) -> None:
    if content is not None:
        (tmp_path / META).write_text(content)
    with pytest.raises(SwarmError, match=match):
        read_meta(tmp_path)


def _node(seconds: float) -> subprocess.Popen[bytes]:
    """A stand-in node process, reaped as soon as it ends (as init reaps an orphan)."""
    proc = subprocess.Popen([sys.executable, "-c", f"import time; time.sleep({seconds})"])
    threading.Thread(target=proc.wait, daemon=True).start()
    return proc


def _wait_gone(proc: subprocess.Popen[str] | None, timeout: float) -> None:
    assert proc is not None
    proc.wait(timeout)


def test_a_janitor_keeps_the_logs_of_a_launcher_that_vanished(tmp_path: Path) -> None:
    run = _run_dir(tmp_path)
    dest = tmp_path / "kept"
    janitor = Janitor(run, child_env(os.environ, b"\x01" * 32, ROOT))
    node = _node(1.5)
    janitor.node(node.pid)
    janitor.epoch(time.time() - 4.0)
    janitor.keep(dest, _meta().to_dict())
    proc = janitor.proc
    assert proc is not None and proc.stdin is not None
    closed = time.monotonic()
    proc.stdin.close()  # as the kernel does when the launcher dies
    _wait_gone(proc, 30.0)
    assert proc.returncode == 0
    assert node.poll() is not None  # it waited for the node to end first
    assert time.monotonic() - closed > 1.0
    assert not run.exists()
    meta = read_meta(dest)
    assert set(log_files(dest)) >= {"drone-3.0.ticks", "drone-4.1.log"}
    (t, what, fault), *_ = meta.events
    assert fault and 3.5 < t < 60.0, meta.events
    assert "ended at t =" in what and "without cleaning up" in what
    assert meta.failures == [what]


def test_a_janitor_told_done_leaves_the_folder_and_one_told_nothing_removes_it(
    tmp_path: Path,
) -> None:
    run = _run_dir(tmp_path)
    env = child_env(os.environ, b"\x01" * 32, ROOT)
    janitor = Janitor(run, env)
    janitor.keep(tmp_path / "kept", _meta().to_dict())
    janitor.done()
    assert janitor.proc is None
    assert run.is_dir() and not (tmp_path / "kept").exists()
    # no keep asked (or asked, then withdrawn): the folder just goes
    janitor = Janitor(run, env)
    janitor.keep(tmp_path / "kept", _meta().to_dict())
    janitor.keep(None)
    proc = janitor.proc
    assert proc is not None and proc.stdin is not None
    proc.stdin.close()
    _wait_gone(proc, 30.0)
    assert not run.exists() and not (tmp_path / "kept").exists()


def test_silent_links_are_named_once_then_counted() -> None:
    s = Silences(dt=0.01, stale_after=20)
    assert s.heard(5, "LINK 400 3 1") is not None  # the first silence: named at once
    ev = s.links[(3, 5)]
    assert ev.since == pytest.approx(4.0)
    assert s.heard(5, "LINK 450 3 0") is None  # heard again
    assert s.heard(5, "LINK 500 3 1") is None  # silent again: counted, not named again
    assert s.heard(5, "LINK 700 0 1") is not None  # another link (the leader's)
    assert s.heard(5, "LINK garbage") is None
    first = Silences(dt=0.01, stale_after=20).heard(5, "LINK 400 3 1")
    assert first is not None and first.t == pytest.approx(4.0) and not first.fault
    assert first.what.startswith("link 3->5 silent: nothing heard for 0.2 s (since t = 3.80 s)")
    (lead, again) = s.close(10.0)  # by sender: the leader (0) first
    assert again.what == "link 3->5 fell silent 2 time(s), 5.50 s in all (still silent at the end)"
    assert lead.what.startswith("link leader->5 fell silent 1 time(s), 3.00 s")


def test_a_killed_incarnations_last_receipts_are_unknown_not_lost() -> None:
    """A drone killed outright (no metadata file) logged its receipts up to its last block:
    the ticks after it are left out of its links' windows (unknown), a completed one's
    whole lifetime counts."""
    from formflight.runtime.linkcount import _receipts_window
    from formflight.runtime.nodes import RECEIPT_BLOCK

    logs: Any = SimpleNamespace(meta={"drone-2.0": {"completed": True}, "drone-2.1": {}})
    last = 3 * RECEIPT_BLOCK + 17
    assert _receipts_window(logs, "drone-2.0", 5, last) == (5, last)
    assert _receipts_window(logs, "drone-2.1", 5, last) == (5, 3 * RECEIPT_BLOCK - 1)
    assert _receipts_window(logs, "drone-2.1", 5, 3 * RECEIPT_BLOCK) == (5, 3 * RECEIPT_BLOCK - 1)


def test_swarm_merge_refuses_what_it_cannot_merge_with_one_line(tmp_path: Path) -> None:
    """Results without kept logs, a --keep-logs copy, a helper's folder given as results:
    one line each and exit 2, before any work."""
    from click.testing import CliRunner

    from formflight.cli.main import main

    run = _run_dir(tmp_path)
    helper = keep(run, tmp_path / "helper", _meta())
    (tmp_path / "plain").mkdir()
    (tmp_path / "copied" / "logs").mkdir(parents=True)
    (tmp_path / "as-results").mkdir()
    keep(run, tmp_path / "as-results" / "logs", _meta())
    for results, says in (
        (tmp_path / "plain", "has no logs/ folder"),
        (tmp_path / "copied", "that run lacked no launcher's logs"),
        (tmp_path / "as-results", "holds a helper's logs, not the recorder's results"),
    ):
        r = CliRunner().invoke(main, ["swarm-merge", str(results), str(helper)])
        assert r.exit_code == 2, r.output
        assert says in r.output and len(r.output.strip().splitlines()) == 1, r.output
