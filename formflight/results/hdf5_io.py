"""The plumbing of a streamed result (:class:`~.dataset.NetCDFStream`): the one writer
thread below the compute threads, the disk reserved up front, a large file's pages
dropped from the kernel's cache, each variable's chunks written raw, and HDF5's failures
named once and remembered (:func:`hdf5_failed`)."""

from __future__ import annotations

import errno
import os
import re
import sys
import threading
import traceback
from concurrent.futures import ThreadPoolExecutor
from functools import cache
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

#: niceness of the thread that writes streamed blocks (:func:`_lower_priority`)
WRITER_NICE = 5


@cache
def writer() -> ThreadPoolExecutor:
    """The one thread that writes streamed blocks (HDF5 is not to be entered from two)."""
    return ThreadPoolExecutor(
        max_workers=1, thread_name_prefix="formflight-writer", initializer=_lower_priority
    )


def _lower_priority() -> None:
    """Run the writer thread at nice :data:`WRITER_NICE` (Linux, where a thread has its own
    niceness), so that it runs in the gaps of the compute threads rather than taking a core
    from one in the middle of a tick while the other waits at the tick's end. Measured on
    the 2-core VM, 10,000 drones x 100 s, runs alternated: niced 52-53 s against 61-62 s
    wall in one series; in a later one 57 and 65 s against 60 and 58 s (the VM's drift).
    On a loaded machine it still gets its share (tested with two busy processes beside
    it: the same wall time), and a stream waits for it when its next block is full."""
    if sys.platform.startswith("linux"):
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), WRITER_NICE)
        except OSError:  # e.g. a sandbox that forbids it: equal priority, slower, correct
            pass


#: streams reserving at least this much disk drop their written blocks from the page cache
UNCACHED_FROM = 256 * 2**20


class PageCache:
    """Drops a large stream's written blocks from the kernel's page cache (Linux).

    Written once and read (if at all) after the run, they would otherwise grow the cache
    by the whole file, page by fresh page. On the 2-core VM a fresh page of cache cost
    about 1.2 ms of CPU per MB written, against 0.3 ms for a recycled one: 10,000 drones'
    samples took 2.4 ms each to write, 1.6 ms with their blocks dropped. ``DONTNEED``
    also starts writing the dirty pages out; those still dirty are dropped at the next
    block's call. Files below :data:`UNCACHED_FROM` stay cached for the plots that follow.
    """

    def __init__(self, path: Path, size: int) -> None:
        self._fd: int | None = None
        if size >= UNCACHED_FROM and hasattr(os, "posix_fadvise"):
            try:
                self._fd = os.open(path, os.O_RDONLY)
            except OSError:  # then the file is cached as any other
                pass

    def drop(self) -> None:
        """Drop the file's pages that are written out; start writing out the rest."""
        if self._fd is not None:
            try:
                os.posix_fadvise(self._fd, 0, 0, os.POSIX_FADV_DONTNEED)
            except OSError:  # advice only
                pass

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


#: streams' HDF5 files whose write failed, kept alive to the end of the process
FAILED_FILES: list[object] = []


def hdf5_failed() -> bool:
    """Whether a stream's HDF5 write failed in this process (a disk full beyond the space
    reserved, on a file system without ``fallocate``). HDF5 is then in a state where
    freeing or closing that file, even at interpreter exit, can crash the process
    (segmentation fault): the command line then ends with ``os._exit`` after its message.
    """
    return bool(FAILED_FILES)


def hdf5_reason(exc: OSError | RuntimeError) -> str:
    """The operating system's words inside an HDF5 error, else HDF5's first phrase."""
    found = re.search(r"error message = '([^']+)'", str(exc))
    if found:
        return found.group(1)
    if isinstance(exc, OSError) and exc.errno:
        return os.strerror(exc.errno)
    return f"HDF5 failed to write ({str(exc).split('(')[0].strip()})"


def _from_h5py(tb: TracebackType | None) -> bool:
    files = [frame.f_code.co_filename for frame, _ in traceback.walk_tb(tb)]
    return bool(files) and all("h5py" in f for f in files)


def quiet_h5py() -> None:
    """Silence the errors h5py prints while freeing the objects of a file whose write
    failed (a traceback each, from inside h5py only); the failure itself is reported
    once, as an OutputError. Any other error is printed as before."""
    if getattr(sys.unraisablehook, "_formflight", False):
        return
    unraisable, excepthook = sys.unraisablehook, sys.excepthook

    def on_unraisable(info: Any) -> None:
        if not ("h5py" in repr(info.object) or _from_h5py(info.exc_traceback)):
            unraisable(info)

    def on_except(kind: type[BaseException], value: BaseException, tb: Any) -> None:
        if not _from_h5py(tb):
            excepthook(kind, value, tb)

    on_unraisable._formflight = True  # type: ignore[attr-defined]
    sys.unraisablehook, sys.excepthook = on_unraisable, on_except


def start_file(path: Path, head: bytes | memoryview, size: int) -> None:
    """Write ``head`` to the empty file ``path`` and reserve ``size`` bytes of disk for it."""
    fd = os.open(path, os.O_WRONLY)
    try:
        view = memoryview(head).cast("B")
        while view:
            view = view[os.write(fd, view) :]
        try:
            os.posix_fallocate(fd, 0, size)
        except OSError as exc:
            if exc.errno not in (errno.EINVAL, errno.EOPNOTSUPP, errno.ENOSYS):
                raise  # without fallocate (some file systems) there is no reservation
    finally:
        os.close(fd)


class Chunked:
    """One streamed variable: its h5py dataset and chunk shape, looked up once. (h5netcdf
    resolves the dataset anew on every property access: ``var.chunks`` took 0.5 ms,
    ``var.shape`` 0.4 ms, against 0.07 ms for a whole raw chunk's write.)"""

    def __init__(self, var: Any, direct: bool) -> None:
        self.var = var
        self.ds = getattr(var, "_h5ds", None)  # h5netcdf's h5py dataset
        self.chunks = tuple(var.chunks) if var.chunks else ()
        self.direct = direct and self.ds is not None and bool(self.chunks)

    def put(self, a: int, b: int, values: np.ndarray) -> None:
        """``var[a:b] = values`` for a block of samples that starts at a chunk boundary of
        the time axis (chunks of whole blocks). Direct (no compression): as one raw chunk,
        without HDF5's selection and copy, which cost twice as long for 10,000 drones'
        samples (a last partial block is padded with zeros, beyond the variable's end)."""
        if self.ds is None:
            self.var[a:b] = values
            return
        size = self.chunks[0] if self.chunks else 0
        if not (
            self.direct
            and a % size == 0
            and b - a <= size
            and values.dtype == self.ds.dtype
            and values.shape[1:] == self.chunks[1:]
        ):
            self.ds[a:b] = values
            return
        if b - a < size:
            full = np.zeros((size, *values.shape[1:]), dtype=values.dtype)
            full[: b - a] = values
            values = full
        offset = (a,) + (0,) * (values.ndim - 1)
        self.ds.id.write_direct_chunk(offset, np.ascontiguousarray(values))
