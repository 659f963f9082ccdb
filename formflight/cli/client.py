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
SHARED_ENV = ("PYTHONPATH", "PYTHONHASHSEED", "MPLCONFIGDIR", "MATPLOTLIBRC")
#: numerics variables a library sets in every formflight process as it is imported
#: (threadpoolctl: ``KMP_DUPLICATE_LIB_OK``), so a server has them and its callers not yet
SET_ON_IMPORT = frozenset({"KMP_DUPLICATE_LIB_OK"})
#: the signals a caller passes on to the command's process (unless it ignores them)
FORWARDED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)
#: the most bytes of one request or answer
MAX_MESSAGE = 1 << 20
#: the options of the command group before the command's name
GROUP_FLAGS = frozenset({"-q", "--quiet", "-v", "--verbose", "-vv", "-vvv"})

#: set in a process forked by the server: its command runs here, not delegated again
in_server = False


def identity(environ: Mapping[str, str]) -> str:
    """What a server and a command must share to compute the same numbers the same way:
    the interpreter and its environment (``sys.prefix``), every file of formflight (name,
    size, time of last change) and the variables of :data:`NUMERICS_ENV_PREFIXES` and
    :data:`SHARED_ENV` but the thread pools' sizes (``*_NUM_THREADS``: every BLAS call of
    formflight's runs on one thread, :func:`formflight.blas.single_threaded`); a hex
    digest."""
    h = hashlib.sha256()
    for part in (os.path.realpath(sys.executable), sys.version, sys.prefix):
        h.update(part.encode() + b"\0")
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
    """One message of :func:`send` and the descriptors that came with it; None at the end
    of the stream."""
    head, got, _, _ = socket.recv_fds(sock, 4, fds) if fds else (sock.recv(4), [], 0, None)
    while head and len(head) < 4:
        more = sock.recv(4 - len(head))
        if not more:
            break
        head += more
    if len(head) < 4:
        for fd in got:
            os.close(fd)
        return None, []
    size = int.from_bytes(head, "big")
    if size > MAX_MESSAGE:
        raise ValueError(f"a message of {size} bytes (at most {MAX_MESSAGE})")
    body = b""
    while len(body) < size:
        chunk = sock.recv(size - len(body))
        if not chunk:
            return None, got
        body += chunk
    return json.loads(body), got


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
    try:
        sock.connect(str(socket_path(ident)))
        mask = os.umask(0o077)
        os.umask(mask)
        ignored = [int(sig) for sig in FORWARDED if signal.getsignal(sig) == signal.SIG_IGN]
        request = {"argv": list(argv), "cwd": os.getcwd(), "env": dict(os.environ),
                   "umask": mask, "ignored": ignored}  # fmt: skip
        send(sock, {**request, "identity": ident}, [0, 1, 2])
        answer, _ = receive(sock)
    except (OSError, ValueError):  # no server (or a stale socket): the command runs here
        sock.close()
        return None
    if answer is None or "pid" not in answer:
        sock.close()
        return None  # refused (said in the server's log): run here
    return _wait(sock, int(answer["pid"]))


def _wait(sock: socket.socket, pid: int) -> int:
    """The exit status the server reports for its copy ``pid``, signals passed on."""

    def forward(signum: int, _frame: object) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signum)

    for sig in FORWARDED:
        if signal.getsignal(sig) != signal.SIG_IGN:  # (nohup's SIGHUP stays ignored)
            signal.signal(sig, forward)
    try:
        while True:
            try:
                answer, _ = receive(sock)
            except InterruptedError:
                continue
            except (OSError, ValueError):
                answer = None
            if answer is None:
                print(
                    f"error: the formflight server ended before its process {pid} did: "
                    "the command's end is unknown (FORMFLIGHT_SERVER=0 runs it here)",
                    file=sys.stderr,
                )
                return 1
            if "exit" in answer:
                code = int(answer["exit"])
                return code if code >= 0 else 128 - code
    finally:
        sock.close()
