"""Node processes forked from one warm interpreter: start-up in milliseconds, not seconds.

A node process started as ``python -m formflight.runtime.child`` spends ~1.3 s of CPU on
its imports and ~0.2-0.3 s on loading its kernels from numba's cache before it builds its
node; 27 of them at once on two cores take 15-25 s to be ready. With a fork server
(``SwarmOptions.fork_server``) the launcher starts one interpreter
(``python -m formflight.runtime.forkserver FD SPEC``, in the node processes' allowlisted
environment) that imports the node process's modules and builds one drone and the plant of
the run (every kernel loaded), then forks each node process from that state on request:
the child gets its stdin, stdout, stderr and key pipe as passed file descriptors
(``SCM_RIGHTS`` over a Unix socket), its own environment and arguments, a session of its
own, and runs :func:`~.child.child_main` exactly as a spawned one does. The forked processes
share the server's pages until they write them (RSS counts them in each).

Protocol (one JSON object per datagram on a ``SOCK_SEQPACKET`` pair): the launcher sends
``{"argv": [...], "env": {...}}`` with the four descriptors; the server answers
``{"pid": N}``, and ``{"exit": N, "status": S}`` (a ``Popen.returncode``: ``-signal`` or the
exit status) when it has reaped child ``N``. The server forks only while it has one thread
(checked), exits when the launcher's end of the socket closes, and gets SIGTERM if the
launcher dies (``PR_SET_PDEATHSIG``); a forked node knows the server as its parent
(:data:`~formflight.runtime.spec.FORK_SERVER_ENV`).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path
from typing import IO, Any

#: Largest control message (JSON) either way.
MAX_MESSAGE = 1 << 20


def _warm(spec_path: Path) -> None:
    """Import what a node process imports and build drone 1 and the plant of the run, so
    that every kernel they call is loaded before the first fork."""
    from ..blas import single_threaded
    from .agent import DroneAgent, SwarmPlant
    from .child import child_main  # noqa: F401  (the node process's modules)
    from .spec import RunSpec

    spec = RunSpec.load(spec_path)
    sc = spec.scenario()
    with single_threaded():
        DroneAgent(sc, 1).prepare(spec.dt)
        SwarmPlant(sc, spec.dt)
        if spec.transport == "udp":  # the lean period (kernels.lean) loaded for drone 1
            from .lean import warm_lean

            warm_lean(sc)
    import zenoh  # noqa: F401  (its runtime starts with a session, in the child)


def _threads() -> int:
    return len(os.listdir("/proc/self/task"))


def _become(sock: socket.socket, msg: dict[str, Any], fds: list[int]) -> None:
    """In the forked child: take the passed descriptors as stdin, stdout, stderr and the
    key pipe, the environment and arguments, then run the node process; never returns."""
    rc = 70
    try:
        sock.close()
        os.setsid()
        stdin, stdout, stderr, key = fds
        for fd, target in ((stdin, 0), (stdout, 1), (stderr, 2)):
            os.dup2(fd, target)
            os.close(fd)
        sys.stdin = open(0, closefd=False)
        sys.stdout = open(1, "w", buffering=1, closefd=False)
        sys.stderr = open(2, "w", buffering=1, closefd=False)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.environ.clear()
        os.environ.update(msg["env"])
        from .spec import FORK_SERVER_ENV  # (warm by now: imported with the node's modules)

        os.environ[FORK_SERVER_ENV] = str(os.getppid())
        argv = list(msg["argv"])
        argv[argv.index("--key-fd") + 1] = str(key)
        sys.argv = ["formflight.runtime.child", *argv]
        from .child import child_main

        rc = child_main(argv)
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 1
    except BaseException:
        import traceback

        traceback.print_exc()
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(rc)


def _status(raw: int) -> int:
    """A wait status as ``Popen.returncode`` gives it (``-N``: killed by signal N)."""
    return -os.WTERMSIG(raw) if os.WIFSIGNALED(raw) else os.WEXITSTATUS(raw)


def _reap(sock: socket.socket, live: set[int]) -> None:
    """Report every child of ``live`` that has exited."""
    while live:
        try:
            pid, raw = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            live.clear()
            return
        if pid == 0:
            return
        live.discard(pid)
        sock.send(json.dumps({"exit": pid, "status": _status(raw)}).encode())


def serve(fd: int, spec_path: Path) -> int:
    """The server's loop on socket ``fd``: fork on request, report exits; 0 at EOF."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG: die with the launcher
    sock = socket.socket(fileno=fd)
    _warm(spec_path)
    import gc

    gc.collect()
    gc.freeze()  # the warm state, shared by every fork until written
    if _threads() != 1:
        print(f"fork server: {_threads()} threads after warming; cannot fork", file=sys.stderr)
        return 3
    sock.send(json.dumps({"ready": os.getpid()}).encode())
    live: set[int] = set()
    while True:
        ready, _, _ = select.select([sock], [], [], 0.2)
        _reap(sock, live)
        if not ready:
            continue
        data, fds, _, _ = socket.recv_fds(sock, MAX_MESSAGE, 4)
        if not data:
            return 0
        msg = json.loads(data)
        pid = os.fork()
        if pid == 0:
            _become(sock, msg, fds)
        for f in fds:
            os.close(f)
        live.add(pid)
        sock.send(json.dumps({"pid": pid}).encode())


class ForkedProcess:
    """What the launcher holds of a forked node: the parts of ``subprocess.Popen`` it uses."""

    def __init__(self, pid: int, stdin: IO[str], stdout: IO[str], server: ForkServer) -> None:
        self.pid = pid
        self.stdin: IO[str] | None = stdin
        self.stdout: IO[str] | None = stdout
        self.returncode: int | None = None
        self._server = server

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self._server.exit_status(self.pid)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if not self._server.wait_exit(self.pid, timeout):
            raise subprocess.TimeoutExpired(f"node process {self.pid}", timeout or 0.0)
        rc = self.poll()
        assert rc is not None
        return rc


#: The server loads the BLAS and OpenMP runtimes with one thread: a pool started at their
#: import is a thread a fork cannot carry (OpenBLAS starts one per core unless told). The
#: nodes compute on one BLAS thread either way (``blas.single_threaded``), so their
#: numbers are those of a spawned node.
SERVER_THREADS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class ForkServer:
    """The launcher's end: starts the server for the run spec ``spec_path`` in ``env``,
    forks node processes through it (:meth:`spawn`), follows their exits."""

    def __init__(self, spec_path: Path, env: dict[str, str], log: Path, timeout: float) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._sock = ours
        self._log = open(log, "wb")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "formflight.runtime.forkserver",
                str(theirs.fileno()),
                str(spec_path),
            ],
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=self._log,
            env={**env, **SERVER_THREADS},
            pass_fds=(theirs.fileno(),),
            start_new_session=True,
        )
        theirs.close()
        self._lock = threading.Lock()  # one spawn at a time: its answer is the next pid
        self._cond = threading.Condition()
        self._exits: dict[int, int] = {}
        self._pids: list[int] = []
        self._closed = False
        ours.settimeout(timeout)
        try:
            first = json.loads(ours.recv(MAX_MESSAGE) or b"{}")
        except (TimeoutError, OSError, ValueError):
            first = {}
        ours.settimeout(None)
        if "ready" not in first:
            self.close()
            raise RuntimeError(f"the fork server did not start; its log: {log}")
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        while True:
            try:
                data = self._sock.recv(MAX_MESSAGE)
            except OSError:
                data = b""
            if not data:
                with self._cond:
                    self._closed = True
                    self._cond.notify_all()
                return
            msg = json.loads(data)
            with self._cond:
                if "exit" in msg:
                    self._exits[int(msg["exit"])] = int(msg["status"])
                else:
                    self._pids.append(int(msg["pid"]))
                self._cond.notify_all()

    def spawn(
        self, argv: list[str], env: dict[str, str], stderr: int, key_fd: int
    ) -> ForkedProcess:
        """Fork a node process running ``child_main(argv)`` (``argv`` after the module name,
        with ``--key-fd``) in ``env``, its stderr to descriptor ``stderr``."""
        in_r, in_w = os.pipe()
        out_r, out_w = os.pipe()
        try:
            with self._lock:
                msg = json.dumps({"argv": argv, "env": env}).encode()
                socket.send_fds(self._sock, [msg], [in_r, out_w, stderr, key_fd])
                with self._cond:
                    while not self._pids and not self._closed:
                        self._cond.wait(1.0)
                    if not self._pids:
                        raise RuntimeError("the fork server is gone")
                    pid = self._pids.pop(0)
        except BaseException:
            for f in (in_w, out_r):
                os.close(f)
            raise
        finally:
            os.close(in_r)
            os.close(out_w)
        stdin = open(in_w, "w", buffering=1)
        stdout = open(out_r)
        return ForkedProcess(pid, stdin, stdout, self)

    def exit_status(self, pid: int) -> int | None:
        with self._cond:
            rc = self._exits.get(pid)
            if rc is None and self._closed:  # the server is gone: so are its children's exits
                with contextlib.suppress(OSError):
                    os.kill(pid, 0)
                    return None
                return -signal.SIGKILL
            return rc

    def wait_exit(self, pid: int, timeout: float | None) -> bool:
        """Whether node ``pid`` exited within ``timeout`` s (None: no limit)."""
        with self._cond:
            self._cond.wait_for(lambda: pid in self._exits or self._closed, timeout=timeout)
        return self.exit_status(pid) is not None

    def close(self) -> None:
        """Stop the server (its children are the launcher's to stop first)."""
        with contextlib.suppress(OSError):
            self._sock.close()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(2.0)
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._log.close()


if __name__ == "__main__":
    sys.exit(serve(int(sys.argv[1]), Path(sys.argv[2])))
