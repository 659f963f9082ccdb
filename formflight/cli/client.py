"""The command line's side of the warm server (:mod:`formflight.cli.server`).

``formflight paper``, ``run`` and ``check`` spend 2-3 s before any work of theirs on an
idle 2-core machine: the interpreter and the libraries imported (numpy, scipy, xarray,
numba, h5py: 1.2-1.8 s) and numba's kernels loaded from its cache (numba's own set-up
and the code: 0.6-0.9 s), and ``paper`` as much again for matplotlib. When ``formflight
serve`` runs, started with the same Python, the same formflight files and the same
variables that select numerics (:func:`identity`), :func:`delegate` hands the command to
it instead: its standard input, output and error (the descriptors themselves), its
arguments, working directory and environment; the server forks a copy of its warm
process, which runs the command exactly as this process would, and sends back its exit
status. Signals this process gets (Ctrl-C, SIGTERM, SIGHUP) are passed on to the copy,
which stops as the command does. Without a server, or with ``FORMFLIGHT_SERVER=0``, the
command runs here. Nothing heavy is imported here: a command delegated costs this
process ~0.1 s.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal
import socket
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..blas import NUMERICS_ENV_PREFIXES

#: the commands a warm server runs (each one process, its files and exit status its own)
SERVED = frozenset({"paper", "run", "check"})
#: the environment variable that turns the server off for a command (``0``)
SERVER_ENV = "FORMFLIGHT_SERVER"
#: variables beside the numerics' that a server must share: they change what is imported
#: or how matplotlib is set up when it is imported
SHARED_ENV = ("PYTHONPATH", "PYTHONHASHSEED", "PYTHONUTF8", "PYTHONWARNINGS", "LANG", "LC_ALL",
              "LC_CTYPE", "MPLCONFIGDIR", "MATPLOTLIBRC")  # fmt: skip
#: numerics variables a library sets in every formflight process as it is imported
#: (threadpoolctl: ``KMP_DUPLICATE_LIB_OK``), so a server has them and its callers not yet
SET_ON_IMPORT = frozenset({"KMP_DUPLICATE_LIB_OK"})
#: the signals a caller passes on to the command's process (unless it ignores them)
FORWARDED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)
#: seconds the caller waits for the server to take its command (it forks at once)
ANSWER_S = 30.0
#: the most bytes of one request or answer
MAX_MESSAGE = 1 << 20
#: the options of the command group before the command's name
GROUP_FLAGS = frozenset({"-q", "--quiet", "-v", "--verbose", "-vv", "-vvv"})

#: set in a process forked by the server: its command runs here, not delegated again
in_server = False


def identity(environ: Mapping[str, str]) -> str:
    """What a server and a command must share to compute the same numbers the same way:
    the interpreter and its environment (``sys.prefix``, and when its site-packages
    folders last changed: a package installed or upgraded), every file of formflight
    (name, size, time of last change) and the variables of :data:`NUMERICS_ENV_PREFIXES` and
    :data:`SHARED_ENV` but the thread pools' sizes (``*_NUM_THREADS``: every BLAS call of
    formflight's runs on one thread, :func:`formflight.blas.single_threaded`); a hex
    digest."""
    h = hashlib.sha256()
    for part in (os.path.realpath(sys.executable), sys.version, sys.prefix):
        h.update(part.encode() + b"\0")
    for folder in sorted({p for p in sys.path if p.endswith("-packages")}):  # installs
        with contextlib.suppress(OSError):
            h.update(f"{folder}:{os.stat(folder).st_mtime_ns}\0".encode())
    root = Path(__file__).resolve().parents[1]
    found = []
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        for name in files:
            if name.endswith((".py", ".json", ".toml")):
                st = os.stat(os.path.join(folder, name))
                found.append(f"{folder}/{name}:{st.st_size}:{st.st_mtime_ns}")
    for entry in sorted(found):
        h.update(entry.encode() + b"\0")
    for key in sorted(environ):
        if key in SET_ON_IMPORT or key.endswith("_NUM_THREADS"):
            continue  # (formflight's BLAS calls run on one thread whatever the pools hold)
        if key.startswith(NUMERICS_ENV_PREFIXES) or key in SHARED_ENV:
            h.update(f"{key}={environ[key]}\0".encode())
    return h.hexdigest()


def socket_folder() -> Path:
    """The folder of this user's server sockets: ``$XDG_RUNTIME_DIR/formflight``, else
    ``formflight-UID`` in the temporary folder."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime:
        return Path(runtime) / "formflight"
    return Path(tempfile.gettempdir()) / f"formflight-{os.getuid()}"


def private(folder: Path) -> bool:
    """Whether ``folder`` is a folder of this user's that no one else may enter."""
    try:
        st = os.lstat(folder)
    except OSError:
        return False
    return st.st_uid == os.getuid() and (st.st_mode & 0o077) == 0 and os.path.isdir(folder)


def socket_path(ident: str) -> Path:
    """The server socket of identity ``ident``."""
    return socket_folder() / f"server-{ident[:24]}.sock"


def command_of(argv: Sequence[str]) -> str | None:
    """The command named by the arguments ``argv`` (after the group's ``-q``, ``-v``)."""
    for arg in argv:
        if arg not in GROUP_FLAGS:
            return None if arg.startswith("-") else arg
    return None


def send(sock: socket.socket, message: dict[str, object], fds: Sequence[int] = ()) -> None:
    """``message`` as one length-prefixed JSON text, with ``fds`` passed alongside."""
    data = json.dumps(message).encode()
    framed = len(data).to_bytes(4, "big") + data
    sent = socket.send_fds(sock, [framed], list(fds)) if fds else sock.send(framed)
    if sent < len(framed):
        sock.sendall(framed[sent:])


def receive(sock: socket.socket, fds: int = 0) -> tuple[dict[str, Any] | None, list[int]]:
    """One message of :func:`send` (a JSON object) and the descriptors that came with it;
    None at the end of the stream. A message too long or not an object is a ValueError,
    the descriptors closed."""
    head, got, _, _ = socket.recv_fds(sock, 4, fds) if fds else (sock.recv(4), [], 0, None)
    try:
        while head and len(head) < 4:
            more = sock.recv(4 - len(head))
            if not more:
                break
            head += more
        size = int.from_bytes(head, "big") if len(head) == 4 else -1
        if size > MAX_MESSAGE:
            raise ValueError(f"a message of {size} bytes (at most {MAX_MESSAGE})")
        body = b""
        while 0 <= size and len(body) < size:
            chunk = sock.recv(size - len(body))
            if not chunk:
                break
            body += chunk
        if size < 0 or len(body) < size:
            raise EOFError
        message = json.loads(body)
        if not isinstance(message, dict):
            raise ValueError("a message that is not a JSON object")
    except EOFError:
        _close(got)
        return None, []
    except BaseException:
        _close(got)
        raise
    return message, got


def _close(fds: Sequence[int]) -> None:
    for fd in fds:
        with contextlib.suppress(OSError):
            os.close(fd)


def _stream(stream: Any) -> dict[str, Any]:
    """How a standard stream of this process encodes text (a fresh process's own choice:
    the locale, ``PYTHONIOENCODING``, ``PYTHONUNBUFFERED``), for the server's copy."""
    return {
        "encoding": getattr(stream, "encoding", None) or "utf-8",
        "errors": getattr(stream, "errors", None) or "strict",
        "line_buffering": bool(getattr(stream, "line_buffering", False)),
        "write_through": bool(getattr(stream, "write_through", False)),
    }


class _Forwarder:
    """Signals this process gets, passed on to the command's process once it is known
    (held until then): Ctrl-C, SIGQUIT and SIGHUP to its process group, as a terminal sends
    them to its foreground group; SIGTERM to it alone. A signal this process ignores
    (``nohup``'s SIGHUP) is not caught, and its copy ignores it too."""

    def __init__(self) -> None:
        self.pid: int | None = None
        self.pending: list[int] = []
        self.ignored = [int(sig) for sig in FORWARDED if signal.getsignal(sig) == signal.SIG_IGN]
        self.old = {sig: signal.getsignal(sig) for sig in FORWARDED if int(sig) not in self.ignored}
        for sig in self.old:
            signal.signal(sig, self._caught)

    def _caught(self, signum: int, _frame: object) -> None:
        if self.pid is None:
            self.pending.append(signum)
        else:
            self._send(signum)

    def _send(self, signum: int) -> None:
        assert self.pid is not None
        with contextlib.suppress(ProcessLookupError, PermissionError):
            if signum == signal.SIGTERM:
                os.kill(self.pid, signum)
            else:
                os.killpg(self.pid, signum)  # (its own session and group: setsid)

    def started(self, pid: int) -> None:
        self.pid = pid
        for signum in self.pending:
            self._send(signum)
        self.pending.clear()

    def restore(self) -> None:
        for sig, handler in self.old.items():
            signal.signal(sig, handler)


def delegate(argv: Sequence[str]) -> int | None:
    """Run ``formflight ARGV`` in a warm server's copy when there is one for this process
    (:func:`identity`), and return its exit status (128 + N for a command ended by signal
    N); None when the command is to run here."""
    if in_server or os.environ.get(SERVER_ENV, "").strip() == "0":
        return None
    if command_of(argv) not in SERVED or not private(socket_folder()):
        return None
    ident = identity(os.environ)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    forwarder = _Forwarder()
    try:
        sock.settimeout(ANSWER_S)
        sock.connect(str(socket_path(ident)))
        mask = os.umask(0o077)
        os.umask(mask)
        request = {
            "argv": list(argv), "cwd": os.getcwd(), "env": dict(os.environ), "umask": mask,
            "ignored": forwarder.ignored, "cpus": sorted(os.sched_getaffinity(0)),
            "streams": [_stream(s) for s in (sys.stdin, sys.stdout, sys.stderr)],
        }  # fmt: skip
        send(sock, {**request, "identity": ident}, [0, 1, 2])
        answer, _ = receive(sock)
        if answer is None or not isinstance(answer.get("pid"), int):
            raise ValueError("refused")  # (said in the server's log): run here
    except (OSError, ValueError):  # no server (or a stale socket, or a refusal): run here
        sock.close()
        forwarder.restore()
        for signum in forwarder.pending:  # what came meanwhile is this process's own
            signal.raise_signal(signum)
        return None
    forwarder.started(int(answer["pid"]))
    sock.settimeout(None)
    return _wait(sock, int(answer["pid"]))


def _wait(sock: socket.socket, pid: int) -> int:
    """The exit status the server reports for its copy ``pid``."""
    try:
        while True:
            try:
                answer, _ = receive(sock)
            except (OSError, ValueError):
                answer = None
            if answer is None:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.kill(pid, signal.SIGTERM)  # no one would hear of its end
                print(
                    f"error: the formflight server ended before its process {pid} did "
                    "(sent SIGTERM): the command's end is unknown (FORMFLIGHT_SERVER=0 runs "
                    "commands in their own process)",
                    file=sys.stderr,
                )
                return 1
            if "exit" in answer:
                code = int(answer["exit"])
                return code if code >= 0 else 128 - code
    finally:
        sock.close()
