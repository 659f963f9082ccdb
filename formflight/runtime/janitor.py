"""The launcher's janitor: a small process that outlives a killed launcher and removes its
temporary run folder (after keeping a helper's node logs, :mod:`.kept`).

A launcher removes its own folder on every way out it sees (normal end, error, Ctrl-C,
SIGTERM). SIGKILL, the OOM killer or a power-cut terminal give it none: then the janitor,
started first in a session of its own, sees its pipe from the launcher close without the
word ``done``, waits (at most :data:`NODES_GRACE` s) for the node processes it was told of
to end (each gets SIGTERM from the kernel as its launcher dies and writes its last logs),
keeps the node logs where the launcher asked (a launcher across machines whose logs the
recorder has not yet acknowledged), and removes the folder.

Protocol (lines on the janitor's stdin): ``pid N`` (a node process), ``epoch T`` (the
start epoch, s since 1970), ``keep JSON`` (``{"dest": folder, "meta": KeptMeta}``: where
to keep the logs if the launcher dies; ``keep`` alone: no longer), ``done`` (the launcher
ended and cleaned up itself). Run as ``python -m formflight.runtime.janitor RUN_DIR``;
this module imports only the standard library (and :mod:`formflight.results.atomic`,
which does too) until the launcher is gone.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

from ..results.atomic import pid_alive

#: Seconds the janitor waits for the node processes to end after the launcher died.
NODES_GRACE = 15.0


class Janitor:
    """The launcher's handle on its janitor process."""

    def __init__(self, run_dir: Path, env: dict[str, str]) -> None:
        self.proc: subprocess.Popen[str] | None = subprocess.Popen(
            [sys.executable, "-m", "formflight.runtime.janitor", str(run_dir)],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,  # stderr: the launcher's, for a failure to keep
            env=env,
            text=True,
            start_new_session=True,  # not stopped with the launcher's group or terminal
        )

    def _say(self, line: str) -> None:
        if self.proc is None or self.proc.stdin is None:
            return
        try:
            self.proc.stdin.write(line + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError, ValueError):
            self.proc = None  # the janitor is gone: the launcher's own clean-up remains

    def node(self, pid: int) -> None:
        """A node process to wait for if the launcher dies."""
        self._say(f"pid {pid}")

    def epoch(self, epoch: float) -> None:
        self._say(f"epoch {epoch!r}")

    def keep(self, dest: Path | None, meta: dict[str, Any] | None = None) -> None:
        """Keep the node logs in ``dest`` (with the :meth:`~.kept.KeptMeta.to_dict`
        ``meta``) if the launcher dies from now on; ``None``: no longer."""
        if dest is None or meta is None:
            self._say("keep")
        else:
            self._say("keep " + json.dumps({"dest": str(dest), "meta": meta}))

    def done(self) -> None:
        """The launcher cleaned up itself: the janitor leaves at once."""
        self._say("done")
        if self.proc is not None:
            with contextlib.suppress(OSError, ValueError):
                assert self.proc.stdin is not None
                self.proc.stdin.close()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(5.0)
            self.proc = None


def _listen(stdin: IO[str]) -> tuple[bool, list[int], float | None, dict[str, Any] | None]:
    """Read the launcher's lines until its pipe closes: (done, pids, epoch, keep)."""
    pids: list[int] = []
    epoch: float | None = None
    keep: dict[str, Any] | None = None
    for line in stdin:
        word, _, rest = line.strip().partition(" ")
        if word == "done":
            return True, pids, epoch, keep
        if word == "pid":
            pids.append(int(rest))
        elif word == "epoch":
            epoch = float(rest)
        elif word == "keep":
            keep = json.loads(rest) if rest else None
    return False, pids, epoch, keep


def _keep(run_dir: Path, keep: dict[str, Any], epoch: float | None, died: float) -> None:
    """The node logs into the kept folder, with the launcher's death as a fault."""
    from .kept import KeptMeta
    from .kept import keep as keep_logs

    meta = KeptMeta.from_dict(keep["meta"], run_dir)
    t = died - epoch if epoch is not None else 0.0
    when = f"at t = {t:.2f} s" if epoch is not None else "before the flight began"
    what = (
        f"this launcher ended {when} without cleaning up (killed, or it crashed): its "
        "janitor kept its nodes' logs"
    )
    meta.events.append((max(t, 0.0), what, True))
    meta.failures.append(what)
    meta.why = "kept by the janitor of a launcher that died"
    keep_logs(run_dir, Path(keep["dest"]), meta)


def main(argv: list[str]) -> int:
    run_dir = Path(argv[0])
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher's Ctrl-C is its own
    done, pids, epoch, keep = _listen(sys.stdin)
    if done:
        return 0
    died = time.time()
    deadline = time.monotonic() + NODES_GRACE
    while any(pid_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    status = 0
    if keep is not None and run_dir.is_dir():
        try:
            _keep(run_dir, keep, epoch, died)
        except Exception as exc:  # said, and the folder still goes
            print(f"formflight swarm: could not keep the node logs: {exc}", file=sys.stderr)
            status = 1
    shutil.rmtree(run_dir, ignore_errors=True)
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
