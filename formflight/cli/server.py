"""``formflight serve``: a warm process that runs ``paper``, ``run`` and ``check`` at once.

The server imports what those commands import, loads every kernel of both engines from
numba's cache (compiling them when it is cold) and draws a made-up run's figures once
(matplotlib's fonts and PDF writer set up), then waits on a Unix socket of this user's
(:func:`formflight.cli.client.socket_path`, in a folder only the user may enter) named
after its :func:`~formflight.cli.client.identity`: a command line of another Python, other
formflight files or other variables that select numerics finds no server of its own and
runs itself. For each command handed over (:func:`formflight.cli.client.delegate`) it
forks a copy of itself, which takes the caller's standard input, output and error, working
directory, file mode mask, environment and arguments, in a session of its own, and runs
the command line as a fresh process would; the server reaps it and sends the caller its
exit status. A caller that goes away (its connection closed) has its copy sent SIGHUP, as
a closed terminal would. The server forks only while it has one thread (checked at each
request), says each command it ran and its status on its standard error, and ends after
``--idle`` seconds without a command running or asked for, on Ctrl-C or SIGTERM (the
commands still running sent SIGTERM first, their callers told their statuses), removing
its socket. A command keeps the limits (``ulimit``) and the priority of the server's.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import importlib
import io
import os
import select
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

import click

from . import client
from .exits import flush_streams, friendly

#: Seconds a server waits with no command before it ends (``--idle``).
IDLE_S = 1800.0
#: The server's own thread pools (see :func:`serve_cmd`).
ONE_THREAD = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: The signals that stop the server (its commands sent SIGTERM; SIGKILL at a second one).
STOPPING = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
#: Blocked across a fork: the copy resets them before any can be handled.
BLOCKED = {*STOPPING, signal.SIGCHLD, signal.SIGQUIT}
#: prctl(2): the signal a process gets when its parent ends.
PR_SET_PDEATHSIG = 1
#: The longest path of a Unix socket (Linux: 108 bytes with the final NUL).
MAX_SOCKET_PATH = 107
#: Seconds a caller has to send its whole request once connected.
REQUEST_S = 5.0
#: What the server imports before its first fork (beside the engines' kernels).
MODULES = (
    "formflight.cli.simulate",
    "formflight.cli.runs",
    "formflight.cli.beside",
    "formflight.engines.continuous",
    "formflight.engines.sampled",
    "formflight.results.output",
    "formflight.results.plotting",
    "formflight.results.metrics",
    "formflight.results.separation",
    "formflight.scenario.checks",
    "formflight.scenario.report",
    "h5netcdf",
)


def _threads() -> int:
    return len(os.listdir("/proc/self/task"))


def warm(say: Any = print) -> None:
    """Import the served commands' modules and load (or compile) both engines' kernels
    and the figures' first drawing, in this one thread."""
    from ..cores import compute_threads
    from .main import WITHOUT_DASK, _unloaded

    if WITHOUT_DASK >= client.SERVED and _unloaded("dask", "xarray"):  # as the commands do
        sys.modules["dask"] = None  # type: ignore[assignment]
    from tqdm.std import tqdm

    from . import runs

    for name in (*MODULES, *runs.FIGURE_MODULES):
        importlib.import_module(name)
    from ..engines.compile import warm_up

    interval, tqdm.monitor_interval = tqdm.monitor_interval, 0  # no monitor thread yet
    try:
        with compute_threads(1):  # no helper thread of the engines' is left running
            warm_up(("continuous", "sampled"), notice=lambda line: say(line))
    finally:
        tqdm.monitor_interval = interval
    runs._prime()  # matplotlib's fonts, text layouts and PDF writer, set up once
    gc.collect()
    gc.freeze()  # the warm state, shared by every fork until written


class Server:
    """The listening socket at ``path`` for commands of identity ``ident`` and the copies
    running (pid -> the caller's connection, None once the caller has gone)."""

    def __init__(self, path: Path, idle: float, ident: str) -> None:
        self.path = path
        self.idle = idle
        self.ident = ident
        self.live: dict[int, socket.socket | None] = {}
        self.argv: dict[int, list[str]] = {}
        self.stopping = 0  # the stopping signals received
        self.wake_r, self.wake_w = os.pipe()
        os.set_blocking(self.wake_w, False)
        self.listener: socket.socket | None = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)
        try:
            self.listener.bind(str(path))
        except OSError as exc:  # another server bound it meanwhile
            self.listener.close()
            raise click.UsageError(
                f"{path}: {exc.strerror}: a server already serves there"
            ) from None
        finally:
            os.umask(old)
        self.inode = os.stat(path).st_ino
        self.listener.listen(64)

    def run(self) -> int:
        """Serve until idle, stopped or interrupted; 0."""
        signal.set_wakeup_fd(self.wake_w)
        signal.signal(signal.SIGCHLD, lambda *_: None)  # wakes select (the wake-up fd)
        for sig in STOPPING:
            signal.signal(sig, self._stop)
        last = time.monotonic()
        try:
            while True:
                self._reap()
                if self.stopping:
                    self.close()
                if self.live:
                    last = time.monotonic()
                elif self.stopping or time.monotonic() - last > self.idle:
                    return 0
                waiting: list[Any] = [c for c in self.live.values() if c is not None]
                timeout = max(0.05, self.idle - (time.monotonic() - last))
                watched: list[Any] = [self.wake_r, *waiting]
                if self.listener is not None:
                    watched.append(self.listener)
                ready, _, _ = select.select(watched, [], [], min(timeout, 1.0))
                if self.wake_r in ready:
                    with contextlib.suppress(BlockingIOError):
                        os.read(self.wake_r, 4096)
                for conn in [c for c in waiting if c in ready]:
                    self._hung_up(conn)
                if self.listener is not None and self.listener in ready:
                    self._accept()
                    last = time.monotonic()
        finally:
            self.close()

    def _stop(self, signum: int, _frame: object) -> None:
        """Take no more commands (the socket removed as the loop wakes); SIGTERM to the
        commands running, SIGKILL at a second signal."""
        self.stopping += 1  # (the loop closes the socket: select may be watching it now)
        for pid in self.live:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM if self.stopping == 1 else signal.SIGKILL)

    def _accept(self) -> None:
        assert self.listener is not None
        conn, _ = self.listener.accept()
        conn.settimeout(REQUEST_S)
        fds: list[int] = []
        try:
            msg, fds = client.receive(conn, 3)
            why = self._refusal(msg, fds)
            if why is not None:
                _log(f"refused a command: {why}")
                with contextlib.suppress(OSError):
                    client.send(conn, {"refused": why})
                conn.close()
                return
            assert msg is not None
            # no handler of the server's may run in the copy before it has its own
            blocked = signal.pthread_sigmask(signal.SIG_BLOCK, BLOCKED)
            try:
                pid = os.fork()
                if pid == 0:
                    self._become(conn, msg, fds, blocked)
                self.live[pid] = conn
                self.argv[pid] = list(msg["argv"])
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
            _log(f"process {pid}: formflight {' '.join(msg['argv'])}")
            try:
                client.send(conn, {"pid": pid})
                conn.settimeout(None)
            except OSError:
                self._hung_up(conn)  # the caller went away: its command is sent SIGHUP
        except Exception as exc:  # a caller that went away or sent garbage: not the server
            _log(f"a caller's request failed: {type(exc).__name__}: {exc}")
            conn.close()
        finally:
            client._close(fds)

    def _refusal(self, msg: dict[str, Any] | None, fds: list[int]) -> str | None:
        if msg is None or len(fds) != 3:
            return "an incomplete request"
        if msg.get("identity") != self.ident:
            return "another Python, other formflight files or other numerics variables"
        argv, env, streams = msg.get("argv"), msg.get("env"), msg.get("streams")
        if not (isinstance(argv, list) and all(isinstance(a, str) for a in argv)):
            return "arguments that are not a list of texts"
        if not (isinstance(env, dict) and all(isinstance(v, str) for v in env.values())):
            return "an environment that is not a table of texts"
        if not (
            isinstance(streams, list)
            and len(streams) == 3
            and isinstance(msg.get("cwd"), str)
            and isinstance(msg.get("umask"), int)
            and isinstance(msg.get("cpus"), list)
        ):
            return "an incomplete request"  # fmt: skip
        if client.command_of(argv) not in client.SERVED:
            return f"not a served command ({', '.join(sorted(client.SERVED))})"
        if _threads() != 1:
            return f"{_threads()} threads in the server: it forks only with one"
        return None

    def _become(self, conn: socket.socket, msg: dict[str, Any], fds: list[int], mask: Any) -> None:
        """In the forked copy: the caller's descriptors, folder, environment, CPUs and
        arguments, then the command line; never returns."""
        rc = 70
        try:
            signal.set_wakeup_fd(-1)
            for sig in (*STOPPING, *client.FORWARDED, signal.SIGCHLD):
                signal.signal(sig, signal.SIG_DFL)
            signal.signal(signal.SIGINT, signal.default_int_handler)
            for sig in msg.get("ignored", []):  # as the caller had them (nohup)
                signal.signal(int(sig), signal.SIG_IGN)
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            with contextlib.suppress(OSError, AttributeError):  # ends with the server
                ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
            for sock in (self.listener, conn, *self.live.values()):
                if sock is not None:
                    sock.close()
            os.close(self.wake_r)
            os.close(self.wake_w)
            os.setsid()
            for fd, target in zip(fds, (0, 1, 2)):
                os.dup2(fd, target)
                os.close(fd)
            sys.stdin, sys.stdout, sys.stderr = (
                _text(fd, mode, how) for fd, mode, how in zip((0, 1, 2), "rww", msg["streams"])
            )
            os.chdir(msg["cwd"])
            os.umask(int(msg["umask"]))
            with contextlib.suppress(OSError, ValueError):
                os.sched_setaffinity(0, [int(c) for c in msg["cpus"]])
            os.environ.clear()
            os.environ.update(msg["env"])
            client.in_server = True
            sys.argv = ["formflight", *msg["argv"]]
            from .main import main

            main()
            rc = 0
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        except BaseException:
            import traceback

            traceback.print_exc()
        finally:
            flush_streams()
            os._exit(rc)

    def _hung_up(self, conn: socket.socket) -> None:
        """A caller's connection became readable: it has gone (it sends nothing more)."""
        with contextlib.suppress(OSError):
            if conn.recv(1):
                return
        for pid, c in self.live.items():
            if c is conn:
                _log(f"process {pid}: its caller has gone; sent SIGHUP")
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGHUP)
                self.live[pid] = None
        conn.close()

    def _reap(self) -> None:
        while self.live:
            try:
                pid, raw = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                self.live.clear()
                return
            if pid == 0:
                return
            code = -os.WTERMSIG(raw) if os.WIFSIGNALED(raw) else os.WEXITSTATUS(raw)
            conn = self.live.pop(pid, None)
            argv = self.argv.pop(pid, [])
            _log(f"process {pid}: formflight {' '.join(argv)} -> exit status {code}")
            if conn is not None:
                with contextlib.suppress(OSError):
                    client.send(conn, {"exit": code})
                conn.close()

    def close(self) -> None:
        """The socket removed (if it is still this server's) and closed; once."""
        if self.listener is None:
            return
        with contextlib.suppress(OSError):
            if os.stat(self.path).st_ino == self.inode:
                os.unlink(self.path)
        self.listener.close()
        self.listener = None


def _text(fd: int, mode: str, how: dict[str, Any]) -> io.TextIOWrapper:
    """Standard stream ``fd`` (``mode`` ``"r"`` or ``"w"``) as the caller's own was: its
    encoding, errors and buffering."""
    raw = io.FileIO(fd, mode, closefd=False)
    buffered = io.BufferedReader(raw) if mode == "r" else io.BufferedWriter(raw)
    return io.TextIOWrapper(
        buffered,
        encoding=str(how.get("encoding") or "utf-8"),
        errors=str(how.get("errors") or "strict"),
        line_buffering=bool(how.get("line_buffering")),
        write_through=bool(how.get("write_through")),
    )


def _log(line: str) -> None:
    print(f"formflight server {os.getpid()} {time.strftime('%H:%M:%S')}: {line}",
          file=sys.stderr, flush=True)  # fmt: skip


def _folder() -> Path:
    """This user's socket folder, made private when new; refused when anyone else may
    enter it."""
    folder = client.socket_folder()
    with contextlib.suppress(FileExistsError):
        folder.mkdir(mode=0o700, parents=True)
    if not client.private(folder):
        raise click.UsageError(
            f"{folder} may be entered by other users (or is not yours): a server's socket "
            "needs a folder only you may enter; remove it, or set XDG_RUNTIME_DIR"
        )
    return folder


@click.command("serve")
@click.option("--idle", type=click.FloatRange(min=0.0), default=IDLE_S, show_default=True,
              help="End after this many seconds with no command running or asked for.")  # fmt: skip
@friendly
def serve_cmd(idle: float) -> None:
    """Keep a warm formflight process that runs paper, run and check at once.

    Imports what those commands need and loads every kernel (compiling them the first
    time), then waits: a `formflight paper`, `run` or `check` started by this user with
    the same Python, the same formflight files and the same numerics variables (OPENBLAS_*,
    NUMBA_*, ...) is then run by a copy of this process, without the 2-3 s of imports and
    kernel loading of its own, and with the same files, output and exit status. Ends
    after --idle seconds without a command, on Ctrl-C or SIGTERM. FORMFLIGHT_SERVER=0
    makes a command run in its own process anyway.
    """
    if any(os.environ.get(k) != "1" for k in ONE_THREAD):
        # the BLAS libraries start their thread pools when loaded: a server with threads
        # cannot fork safely, so it starts again with pools of one (formflight's calls
        # run on one thread either way: the numbers are the same)
        os.environ.update(ONE_THREAD)
        flush_streams()
        os.execv(sys.executable, [sys.executable, "-m", "formflight", "serve", "--idle", str(idle)])
    _folder()
    ident = client.identity(os.environ)
    path = client.socket_path(ident)
    if len(os.fsencode(path)) > MAX_SOCKET_PATH:
        raise click.UsageError(
            f"{path}: longer than a Unix socket's path may be ({MAX_SOCKET_PATH} bytes); "
            "set XDG_RUNTIME_DIR to a shorter folder"
        )
    if path.exists():
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.connect(str(path))
            raise click.UsageError(f"a formflight server already serves on {path}")
        except ConnectionRefusedError:
            path.unlink()  # a server that died without removing it
        finally:
            probe.close()
    _log("warming up: the commands' modules, the kernels, the figures ...")
    started = time.monotonic()
    warm(say=_log)
    server = Server(path, idle, ident)
    _log(
        f"ready in {time.monotonic() - started:.1f} s, serving formflight paper, run and check "
        f"on {path} (ends after {idle:g} s without a command, or on Ctrl-C)"
    )
    server.run()
    _log("stopped")
