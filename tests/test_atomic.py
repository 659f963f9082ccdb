"""One atomic write for every file formflight writes: fsync, then rename, then the folder."""

import os

import pytest

from formflight.results import output
from formflight.results.output import AtomicFile, OutputDir, default_mode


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


def test_output_dir_writes_atomically_and_never_over_a_foreign_file(tmp_path):
    out = OutputDir(tmp_path)
    out.write_text("summary.txt", "one\n")
    out.write_text("summary.txt", "two\n")  # its own file: replaced
    assert (tmp_path / "summary.txt").read_text() == "two\n"
    (tmp_path / "links.csv").write_text("the user's\n")
    with pytest.raises(output.OutputExistsError, match=r"links\.csv"):
        OutputDir(tmp_path).write_text("links.csv", "ours\n")
    OutputDir(tmp_path, force=True).write_text("links.csv", "ours\n")
    assert (tmp_path / "links.csv").read_text() == "ours\n"
    names = {p.name for p in tmp_path.iterdir()}
    assert names == {"summary.txt", "links.csv", output.MANIFEST}  # no temporary left
