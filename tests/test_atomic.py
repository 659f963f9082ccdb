"""One atomic write for every file formflight writes: fsync, then rename, then the folder."""

import hashlib
import json
import os
import signal
import socket
import subprocess

import pytest

from formflight.results import output
from formflight.results.output import MANIFEST, AtomicFile, OutputDir, default_mode


def test_commit_flushes_before_the_rename_and_the_folder_after(tmp_path, monkeypatch):
    calls = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        calls.append(("fsync", os.path.realpath(f"/proc/self/fd/{fd}")))
        real_fsync(fd)

    def replace(a, b):
        calls.append(("replace", str(b)))
        real_replace(a, b)

    monkeypatch.setattr(output.os, "fsync", fsync)
    monkeypatch.setattr(output.os, "replace", replace)
    target = tmp_path / "a.txt"
    with AtomicFile(target) as tmp:
        assert tmp.parent == tmp_path and tmp != target
        tmp.write_text("new")
    assert target.read_text() == "new"
    assert [c[0] for c in calls] == ["fsync", "replace", "fsync"]
    assert calls[0][1] == str(tmp) and calls[2][1] == str(tmp_path)
    assert target.stat().st_mode & 0o777 == default_mode()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_an_error_leaves_the_target_and_no_temporary_file(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), AtomicFile(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("writer failed")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def assert_ours(folder, names):
    """``names`` in ``folder`` are refused as formflight's earlier results (not foreign)."""
    with pytest.raises(output.OutputExistsError) as err:
        OutputDir(folder).check(names)
    assert f"results of an earlier run ({', '.join(names)})" in str(err.value)
    assert "did not write" not in str(err.value)


def test_output_dir_writes_atomically_and_never_over_a_file(tmp_path):
    out = OutputDir(tmp_path)
    out.write_text("summary.txt", "one\n")
    with pytest.raises(output.OutputExistsError, match="earlier run"):
        out.write_text("summary.txt", "two\n")  # its own earlier file: kept
    OutputDir(tmp_path, force=True).write_text("summary.txt", "two\n")
    assert (tmp_path / "summary.txt").read_text() == "two\n"
    (tmp_path / "links.csv").write_text("the user's\n")
    with pytest.raises(output.OutputExistsError, match=r"links\.csv"):
        OutputDir(tmp_path).write_text("links.csv", "ours\n")
    OutputDir(tmp_path, force=True).write_text("links.csv", "ours\n")
    assert (tmp_path / "links.csv").read_text() == "ours\n"
    names = {p.name for p in tmp_path.iterdir()}
    assert names == {"summary.txt", "links.csv", output.MANIFEST}  # no temporary left


def _previous_run(folder):
    out = OutputDir(folder)
    with out.transaction(["a.txt", "b.txt"]):
        out.write_text("a.txt", "old a\n")
        out.write_text("b.txt", "old b\n")
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def test_a_transaction_shows_nothing_until_its_end_then_everything(tmp_path):
    before = _previous_run(tmp_path)
    out = OutputDir(tmp_path, force=True)
    with out.transaction(["a.txt", "b.txt", "c.txt"]) as tx:
        for name in ("a.txt", "b.txt", "c.txt"):
            out.write_text(name, f"new {name}\n")
        assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before
    assert tx.committed == [tmp_path / n for n in ("a.txt", "b.txt", "c.txt")]
    assert (tmp_path / "c.txt").read_text() == "new c.txt\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == [MANIFEST, "a.txt", "b.txt", "c.txt"]
    assert_ours(tmp_path, ["a.txt", "b.txt", "c.txt"])  # all recorded as ours


@pytest.mark.parametrize("error", [KeyboardInterrupt, OSError])
def test_an_interrupted_transaction_leaves_the_folder_as_it_was(tmp_path, error):
    before = _previous_run(tmp_path)
    out = OutputDir(tmp_path, force=True)
    with pytest.raises((KeyboardInterrupt, OSError)), out.transaction(["a.txt"]):
        out.write_text("a.txt", "new\n")
        raise error()
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_a_new_folder_is_removed_again_when_the_run_fails(tmp_path):
    out = OutputDir(tmp_path / "x" / "y")
    with pytest.raises(KeyboardInterrupt), out.transaction(["a.txt"]):
        out.write_text("a.txt", "new\n")
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_a_rename_failing_half_way_through_the_commit_is_undone(tmp_path, monkeypatch):
    # the one fault not made for real: a file system failing between two renames
    before = _previous_run(tmp_path)
    real_replace, calls = os.replace, []

    def replace(a, b):
        calls.append(b)
        if len(calls) == 3:  # the manifest and a.txt are in place, b.txt fails
            raise OSError(5, "Input/output error")
        real_replace(a, b)

    out = OutputDir(tmp_path, force=True)
    monkeypatch.setattr(output.os, "replace", replace)
    with pytest.raises(output.OutputError, match="Input/output error; nothing was written"):
        with out.transaction(["a.txt", "b.txt"]):
            out.write_text("a.txt", "new a\n")
            out.write_text("b.txt", "new b\n")
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_the_transitional_manifest_accepts_old_and_new(tmp_path):
    """A crash between the commit's renames leaves old or new files: both are ours."""
    _previous_run(tmp_path)
    out = OutputDir(tmp_path)
    new = hashlib.sha256(b"new a\n").hexdigest()
    (tmp_path / MANIFEST).write_text(json.dumps(out.manifest_with({"a.txt": new}, keep_old=True)))
    assert_ours(tmp_path, ["a.txt"])  # the old a.txt
    (tmp_path / "a.txt").write_text("new a\n")
    assert_ours(tmp_path, ["a.txt"])  # the new one


def test_a_dead_runs_staging_folder_is_swept(tmp_path):
    host = socket.gethostname().replace("-", "_")[:40]
    dead = _dead_pid()
    stale = tmp_path / f"{output.STAGING_PREFIX}{host}-{dead}-abc"
    stale.mkdir()
    (stale / "x.nc").write_text("half")
    live = tmp_path / f"{output.STAGING_PREFIX}{host}-{os.getpid()}-abc"
    live.mkdir()
    out = OutputDir(tmp_path)
    out.write_text("a.txt", "a\n")
    assert not stale.exists() and live.exists()


def _dead_pid() -> int:
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


def test_signals_wait_for_the_end_of_a_commit():
    got = []
    old = signal.signal(signal.SIGTERM, lambda s, f: got.append(s))
    try:
        with output.deferred_signals():
            signal.raise_signal(signal.SIGTERM)
            assert got == []
        assert got == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, old)
