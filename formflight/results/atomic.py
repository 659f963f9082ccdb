"""One file written atomically: a temporary name beside the target, ``fsync``, one rename,
``fsync`` of the folder (:class:`AtomicFile`); a staged file written from memory
(:func:`write_bytes`); the partial files a killed writer left (:func:`remove_stale_parts`);
the signals held while files move (:func:`deferred_signals`). :mod:`results.output` builds
a run's transaction and its output folder on these.

An :class:`AtomicFile`'s temporary name carries the host and the process id
(``.NAME.formflight-HOST-PID-XXXX.part``), so that the next write beside it removes those
whose process is gone (killed by SIGKILL, or by SIGTERM outside the command line, which
cleans up on SIGTERM itself).
"""

from __future__ import annotations

import os
import signal
import socket
import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType, TracebackType

#: the temporary file of an :class:`AtomicFile`: ``.{name}{PART_TAG}{host}-{pid}-{random}.part``
PART_TAG, PART_SUFFIX = ".formflight-", ".part"
_HELD_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)


def default_mode() -> int:
    """Permissions of a new file under the current umask (mkstemp alone gives 0600)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def reason(exc: OSError) -> str:
    """The cause of an OS error in words (``strerror``), for a one-line message."""
    return exc.strerror or str(exc) or type(exc).__name__


def write_bytes(path: str | os.PathLike[str], data: bytes | memoryview) -> None:
    """Create ``path`` (it must not exist) holding ``data``, flushed to disk.

    Plain ``os.write`` calls: a full disk or any other failure is an ``OSError`` here and
    nothing else (a half-written file is left for the caller to remove).
    """
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
    try:
        view = memoryview(data).cast("B")
        while view:
            view = view[os.write(fd, view[: 1 << 24]) :]
        os.fsync(fd)
    finally:
        os.close(fd)


def free_bytes(path: str | os.PathLike[str]) -> int:
    """Bytes that this process may still write on the file system holding ``path``."""
    st = os.statvfs(path)
    blocks = st.f_bfree if os.geteuid() == 0 else st.f_bavail  # root may use reserved blocks
    return int(blocks * st.f_frsize)


def megabytes(n: int) -> str:
    return f"{n / 1e6:.3g} MB" if n >= 10**5 else f"{n / 1e3:.3g} kB"


@contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP until the block ends, then deliver them.

    A commit or a clean-up is never cut half way by ctrl-c. Only in the main thread (where
    Python runs signal handlers); a signal ignored or handled outside Python is left alone.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []

    def hold(signum: int, frame: FrameType | None) -> None:
        pending.append(signum)

    old: dict[int, Callable[[int, FrameType | None], object] | int] = {}
    try:
        for s in _HELD_SIGNALS:
            prev = signal.getsignal(s)
            if prev is not None and prev != signal.SIG_IGN:
                old[s] = prev
                signal.signal(s, hold)
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        for s in dict.fromkeys(pending):
            signal.raise_signal(s)


class AtomicFile:
    """A temporary path beside ``target`` that becomes ``target`` in one rename.

    ``with AtomicFile(target) as tmp:`` write ``tmp``; on leaving the block without an
    error the file is flushed to disk (``fsync``), given the permissions of a new file
    (:func:`default_mode`) and renamed over ``target``, and the folder's entry is flushed
    too; on an error the temporary file is removed. A writer that spans several calls
    uses :attr:`tmp`, :meth:`commit` and :meth:`discard` directly.
    """

    def __init__(self, target: str | os.PathLike[str]) -> None:
        self.target = Path(target)
        remove_stale_parts(self.target)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{self.target.name}{PART_TAG}{_host()}-{os.getpid()}-",
            suffix=PART_SUFFIX,
            dir=self.target.parent,
        )
        os.close(fd)
        self.tmp = Path(tmp)

    def commit(self) -> Path:
        """Move the written temporary file into place; returns the target."""
        try:
            _fsync(self.tmp)
            os.chmod(self.tmp, default_mode())
            os.replace(self.tmp, self.target)
        except BaseException:
            self.discard()
            raise
        _fsync(self.target.parent)
        return self.target

    def discard(self) -> None:
        """Remove the temporary file (the target is left as it was)."""
        self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> Path:
        return self.tmp

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


def _host() -> str:
    """This host's name as staging and partial file names carry it (no ``-``)."""
    return socket.gethostname().replace("-", "_")[:40]


def _stale(tag: str) -> bool:
    """``tag`` is ``HOST-PID-RANDOM`` of this host and that process is gone."""
    parts = tag.split("-")
    if len(parts) != 3 or parts[0] != _host() or not parts[1].isdigit():
        return False
    return not pid_alive(int(parts[1]))


def remove_stale_parts(target: str | os.PathLike[str]) -> list[Path]:
    """Remove the partial files of ``target`` (:class:`AtomicFile` temporaries) that a
    formflight process of this host left when it died; returns them. Only formflight's
    own names (``.NAME.formflight-HOST-PID-XXXX.part``) of processes no longer running."""
    target = Path(target)
    head = f".{target.name}{PART_TAG}"
    removed = []
    try:
        entries = list(target.parent.iterdir())
    except OSError:
        return []
    for entry in entries:
        name = entry.name
        if name.startswith(head) and name.endswith(PART_SUFFIX):
            if _stale(name[len(head) : -len(PART_SUFFIX)]) and entry.is_file():
                entry.unlink(missing_ok=True)
                removed.append(entry)
    return removed


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (one of another user counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
