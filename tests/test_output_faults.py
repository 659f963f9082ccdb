"""Output faults, made for real: a read-only folder, a full disk, SIGTERM and ctrl-c mid-run.

Each leaves the output folder exactly as it was (byte for byte, no hidden staging folder or
``.part`` file), prints one line and exits non-zero, never with a traceback or a crash.
A read-only folder and a full disk need root's ``mount`` (a tmpfs, remounted read-only or
tiny) or, for the read-only case, a non-root user (``chmod``); otherwise they skip.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from formflight.errors import OutputExistsError
from formflight.results.output import MANIFEST, STAGING_PREFIX, OutputDir

QUICK = ["paper", "--gain-set", "2", "--duration", "2"]
QUICK_SAMPLED = [*QUICK[:-1], "4", "--mode", "sampled", "--rate", "40"]
# a run of minutes: the signal always comes while it simulates
LONG = [
    *["paper", "--gain-set", "2", "--mode", "sampled", "--duration", "100000"],
    *["--sample-interval", "10"],
]


def ff(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "formflight", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def snapshot(folder: Path) -> dict[str, bytes] | None:
    """Every file under ``folder`` (hidden ones too) with its bytes; None if no folder."""
    if not folder.exists():
        return None
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def assert_one_line_failure(run: subprocess.CompletedProcess, *, status: int = 1) -> None:
    assert run.returncode == status, (run.returncode, run.stderr)
    assert "Traceback" not in run.stderr and "Segmentation" not in run.stderr
    lines = [ln for ln in run.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: cannot write "), run.stderr
    assert lines[0].endswith("; nothing was written")


def _mount(*args: str) -> bool:
    return subprocess.run(["mount", *args], capture_output=True).returncode == 0


def _can_mount() -> bool:
    return os.geteuid() == 0 and sys.platform.startswith("linux")


@contextlib.contextmanager
def tiny_disk(path: Path, size: str) -> Iterator[Path]:
    """A tmpfs of ``size`` at ``path`` (root only)."""
    if not _can_mount():
        pytest.skip("a full disk needs root to mount a tiny tmpfs")
    path.mkdir()
    if not _mount("-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)):
        pytest.skip("mount is not permitted here (a container without CAP_SYS_ADMIN?)")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


@contextlib.contextmanager
def read_only(folder: Path) -> Iterator[None]:
    """Make ``folder`` read-only for formflight: ``chmod`` for a user, a read-only bind
    mount for root (whom ``chmod`` does not stop)."""
    if os.geteuid() != 0:
        modes = {p: p.stat().st_mode for p in [folder, *folder.rglob("*")] if p.is_dir()}
        for p in modes:
            p.chmod(0o555)
        try:
            yield
        finally:
            for p, mode in modes.items():
                p.chmod(mode)
        return
    if not _can_mount() or not _mount("--bind", str(folder), str(folder)):
        pytest.skip("as root a read-only folder needs a bind mount, not permitted here")
    try:
        if not _mount("-o", "remount,bind,ro", str(folder)):
            pytest.skip("remounting read-only is not permitted here")
        yield
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def no_leftovers(folder: Path) -> None:
    if folder.exists():
        names = [p.name for p in folder.rglob("*")]
        assert not [n for n in names if n.startswith(STAGING_PREFIX) or n.endswith(".part")]


# -- read-only folder and no permission ---------------------------------------------------


@pytest.mark.parametrize("previous", [False, True], ids=["empty", "previous-run"])
def test_read_only_folder_fails_before_the_run_and_changes_nothing(tmp_path, previous):
    out = tmp_path / "res"
    out.mkdir()
    if previous:
        assert ff(*QUICK, "--out", str(out), "--no-progress").returncode == 0
    before = snapshot(out)
    with read_only(out):
        run = ff(*QUICK, "--duration", "3", "--out", str(out), "--force")
        after = snapshot(out)
    assert_one_line_failure(run)
    assert "simulating" not in run.stderr  # refused before any work
    cause = "Permission denied" if os.geteuid() != 0 else "Read-only file system"
    assert f"cannot write {out}: {cause}" in run.stderr
    assert after == before


def test_a_folder_to_create_under_a_read_only_one_is_refused(tmp_path):
    parent = tmp_path / "ro"
    parent.mkdir()
    with read_only(parent):
        run = ff(*QUICK, "--out", str(parent / "a" / "b"))
    assert_one_line_failure(run)
    assert snapshot(parent) == {}


# -- full disk ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("size", "args"),
    [
        ("8k", QUICK),  # refused by the free-space check
        ("64k", QUICK),  # the dataset fits, the figures do not
        ("200k", QUICK),
        ("320k", QUICK),
        ("380k", QUICK),  # all but the last files fit
        ("48k", QUICK_SAMPLED),
        ("200k", QUICK_SAMPLED),  # the stream's reservation is refused
        ("400k", QUICK_SAMPLED),  # the stream fits, the figures do not
    ],
)
def test_full_disk_is_one_line_and_leaves_no_file(tmp_path, size, args):
    with tiny_disk(tmp_path / "disk", size) as disk:
        out = disk / "res"
        run = ff(*args, "--out", str(out), "--no-progress")
        if run.returncode == 0:  # it all fitted after all: the case proves nothing
            pytest.skip(f"{size} was enough for this run")
        assert_one_line_failure(run)
        assert "No space left on device" in run.stderr
        assert snapshot(disk) == {}  # not even the folder it would have created


@pytest.mark.parametrize("args", [QUICK, QUICK_SAMPLED], ids=["continuous", "sampled"])
def test_full_disk_keeps_the_previous_run_byte_for_byte(tmp_path, args):
    with tiny_disk(tmp_path / "disk", "1m") as disk:
        out = disk / "res"
        assert ff(*args, "--out", str(out), "--no-progress").returncode == 0
        before = snapshot(out)
        free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
        (disk / "filler").write_bytes(b"x" * max(0, free - 150_000))
        run = ff(*args, "--duration", "3", "--out", str(out), "--no-progress", "--force")
        assert_one_line_failure(run)
        assert snapshot(out) == before
        ours = [name for name in before or {} if name != MANIFEST]
        with pytest.raises(OutputExistsError, match="earlier run") as err:
            OutputDir(out).check(ours)  # still formflight's own (the manifest says so)
        assert "did not write" not in str(err.value)


def test_hdf5_meeting_a_full_disk_mid_stream_ends_cleanly(tmp_path):
    """Without the space reservation (as on a file system without fallocate), HDF5 meets
    the full disk mid-file: one line still, no crash, no file."""
    script = (
        "import sys; import formflight.results.dataset as d; "
        "d.result_bytes = lambda *a, **k: 0; from formflight.cli import main; main()"
    )
    with tiny_disk(tmp_path / "disk", "64k") as disk:
        run = subprocess.run(
            [
                sys.executable,
                "-c",
                script,
                *QUICK_SAMPLED,
                "--out",
                str(disk / "r"),
                "--no-progress",
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert run.returncode == 1, run.stderr
        assert_one_line_failure(run)
        assert snapshot(disk) == {}


# -- SIGTERM and ctrl-c -------------------------------------------------------------------


def _default_sigint() -> None:
    # a shell may start background jobs with SIGINT ignored; a terminal's ctrl-c is not
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Run:
    """``formflight`` in a subprocess, its stderr gathered by a thread."""

    def __init__(self, *args: str, preexec: Callable[[], object] | None = None) -> None:
        def setup() -> None:
            _default_sigint()
            if preexec is not None:
                preexec()

        self.proc = subprocess.Popen(
            [sys.executable, "-m", "formflight", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            preexec_fn=setup,
        )
        self.err = b""
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for chunk in iter(lambda: self.proc.stderr.read1(4096), b""):  # type: ignore[union-attr]
            self.err += chunk

    def wait_for(self, text: bytes, timeout: float = 300, start: int = 0) -> None:
        """Until ``text`` appears in stderr after byte ``start`` (no fixed sleeps)."""
        deadline = time.monotonic() + timeout
        while text not in self.err[start:]:
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.proc.kill()
                pytest.fail(f"never saw {text!r}: {self.err[-2000:]!r}")
            time.sleep(0.05)

    def finish(self, timeout: float = 180) -> tuple[int, str]:
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise
        self._reader.join(10)
        return self.proc.returncode, self.err.decode(errors="replace")


@pytest.mark.parametrize(
    ("sig", "status"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["SIGTERM", "SIGINT"]
)
@pytest.mark.parametrize("previous", [False, True], ids=["new-folder", "previous-run"])
def test_a_signal_mid_run_stops_it_cleanly(tmp_path, sig, status, previous):
    out = tmp_path / "res"
    if previous:
        prev = ff(*QUICK, "--out", str(out), "--no-progress")
        assert prev.returncode == 0, prev.stderr
    before = snapshot(out)
    run = Run(*LONG, "--out", str(out), "--force")
    run.wait_for(b"simulating")
    run.wait_for(b"ticks")  # the progress bar: the stream is open and being written
    assert any(p.name.startswith(STAGING_PREFIX) for p in out.iterdir())
    run.proc.send_signal(sig)
    code, err = run.finish()
    assert code == status, err
    assert "Traceback" not in err
    name = signal.Signals(sig).name
    last = err.rstrip().splitlines()[-1]
    assert last.startswith(f"formflight paper stopped by {name}; nothing was written: {out}")
    assert snapshot(out) == before
    no_leftovers(tmp_path)


def test_a_signal_the_caller_ignores_stays_ignored(tmp_path):
    """A caller that ignores SIGHUP (``nohup``) keeps the run going through one."""
    out = tmp_path / "res"
    run = Run(
        *LONG, "--out", str(out), preexec=lambda: signal.signal(signal.SIGHUP, signal.SIG_IGN)
    )
    run.wait_for(b"ticks")
    run.proc.send_signal(signal.SIGHUP)
    seen = len(run.err)
    run.wait_for(b"ticks", start=seen + 200)  # still simulating after it
    run.proc.send_signal(signal.SIGTERM)
    code, err = run.finish()
    assert code == 143, err
    assert snapshot(out) is None


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_signal_while_a_command_is_starting_is_one_line_and_128_plus_n(sig, capsys):
    """A real signal arriving while a command's module is imported (before the command's
    own handler): one line and exit 128 + N, not a silent death or a traceback."""
    import os

    from formflight.cli.exits import starting

    def load() -> None:
        os.kill(os.getpid(), sig)
        for _ in range(1000):  # the handler runs between bytecodes
            pass
        raise AssertionError("the signal did not stop the import")

    with pytest.raises(SystemExit) as info:
        starting("run", load)
    assert info.value.code == 128 + sig
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"formflight run stopped by {signal.Signals(sig).name} while starting; "
                   "nothing was done"]  # fmt: skip
    assert signal.getsignal(signal.SIGTERM) is not None
