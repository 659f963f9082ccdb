"""One node process as the launcher holds it: its pipes, the thread reading its stdout,
signals to its process group, its log file."""

from __future__ import annotations

import contextlib
import os
import queue
import subprocess
import threading
from pathlib import Path
from typing import IO

from .forkserver import ForkedProcess, ForkServer
from .spec import node_name


class Child:
    """One node process and the thread that reads its stdout."""

    def __init__(
        self,
        role: str,
        index: int | None,
        incarnation: int,
        argv: list[str],
        env: dict[str, str],
        log_path: Path,
        lines: queue.Queue[tuple[Child, str]],
        pass_fds: tuple[int, ...] = (),
        server: ForkServer | None = None,
    ) -> None:
        self.role = role
        self.index = index
        self.incarnation = incarnation
        self.name = node_name(role, index)
        self.log_path = log_path
        self.ready = False
        self.done = False
        self.killed = False
        self.reported = False
        self.standby = False  # a pre-imported interpreter waiting to replace a killed drone
        self.retired = False  # stopped by the launcher at the end, not a failure
        self.stopped_by: str | None = None  # the cause its ``STOPPED <cause>`` line gave
        self.ready_at: float | None = None  # wall clock of its ``READY``
        self.zid: str | None = None  # its Zenoh session's id (from ``READY <zid>``)
        self.stalled_since: float | None = None  # wall clock of its last tick before a stall
        self.ticks_path = log_path.with_suffix(".ticks")
        self._log: IO[bytes] = open(log_path, "wb")
        self.proc: subprocess.Popen[str] | ForkedProcess
        if server is not None:  # forked from the warm interpreter: argv after the module
            self.proc = server.spawn(argv[3:], env, self._log.fileno(), pass_fds[0])
        else:
            self.proc = subprocess.Popen(
                argv,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=self._log,
                env=env,
                pass_fds=pass_fds,
                start_new_session=True,
                text=True,
                bufsize=1,
            )
        self._reader = threading.Thread(target=self._read, args=(lines,), daemon=True)
        self._reader.start()

    def _read(self, lines: queue.Queue[tuple[Child, str]]) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            lines.put((self, line.strip()))

    def drain(self, timeout: float) -> None:
        """Wait (up to ``timeout`` s) until every line of its stdout has been queued."""
        self._reader.join(timeout)

    def send(self, text: str) -> None:
        with contextlib.suppress(OSError, ValueError):
            assert self.proc.stdin is not None
            self.proc.stdin.write(text + "\n")
            self.proc.stdin.flush()

    def last_tick_at(self) -> float | None:
        """Wall clock of the last tick record it logged (the file's mtime), if any."""
        try:
            return os.stat(self.ticks_path).st_mtime
        except OSError:
            return None

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, sig)

    def close(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            if self.proc.stdin is not None:
                self.proc.stdin.close()
        with contextlib.suppress(OSError):
            self._log.close()

    def log_tail(self, n: int = 12) -> str:
        try:
            lines = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])
