"""Writing results: all files of a run together or none, never over a file formflight did not write.

Every file formflight writes appears in one rename: a reader sees the old file or the whole
new one, never a torn one. :class:`AtomicFile` does it for one file (a temporary name
beside the target, ``fsync``, rename, ``fsync`` of the folder; :mod:`results.atomic`, with
the files staged from memory, the partial files' clean-up and the signals held while files
move).

The files of one run go through an :class:`OutputDir` :meth:`~OutputDir.transaction`:
each is written (from memory, by plain ``os.write``; HDF5 never writes to the folder
directly, see :meth:`OutputDir.write_dataset`) into a hidden staging folder inside the
output folder and flushed to disk; only when all are there are they renamed into place,
which needs no new data blocks, so a full disk, a read-only folder, ctrl-c or SIGTERM
while the run writes leaves the folder exactly as it was. See :class:`Transaction` for
the commit and the one window it leaves.

Each output folder keeps a manifest ``.formflight-manifest.json`` of the files formflight
wrote there with their SHA-256. The one policy for every command (``paper``, ``run``,
``swarm``, ``sweep``): **a run never replaces a file that exists**, whether an earlier run
(of the same command or another) wrote it or the user did, unless ``force`` (``--force``);
the error names the folder, the files and the two ways on (``--force`` or another
``--out``). Before any work: a run finds out in a second, not after its simulation.

Partial files: an :class:`AtomicFile`'s temporary name carries the host and the process
id (``.NAME.formflight-HOST-PID-XXXX.part``), and the staging folders likewise, so that
the next write to the folder removes those whose process is gone (killed by SIGKILL, or
by SIGTERM outside the command line, which cleans up on SIGTERM itself).
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import shutil
import tempfile
import threading
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

from ..errors import OutputError, OutputExistsError
from . import cf
from .atomic import PART_SUFFIX as PART_SUFFIX
from .atomic import PART_TAG as PART_TAG
from .atomic import AtomicFile as AtomicFile
from .atomic import _fsync, _host, _stale
from .atomic import default_mode as default_mode
from .atomic import deferred_signals as deferred_signals
from .atomic import free_bytes as free_bytes
from .atomic import megabytes as megabytes
from .atomic import reason as reason
from .atomic import remove_stale_parts as remove_stale_parts
from .atomic import write_bytes as write_bytes

if TYPE_CHECKING:
    import xarray as xr
    from matplotlib.figure import Figure

MANIFEST = ".formflight-manifest.json"
#: hidden folder in which a transaction stages its files: ``{prefix}{host}-{pid}-{random}``
STAGING_PREFIX = ".formflight-staging-"
# inside the staging folder: the two manifests a commit moves and the old files' links
_NEXT, _FINAL, _PREVIOUS = ".formflight-next", ".formflight-final", ".formflight-previous"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


_hasher_lock = threading.Lock()
_hashers: list[ThreadPoolExecutor] = []


def _hasher() -> ThreadPoolExecutor:
    """The one thread that hashes staged files while the command goes on (reading and
    hashing release the GIL: a 10,000-drone, 100 s result of 1.6 GB took seconds, now
    beside the figures)."""
    with _hasher_lock:
        if not _hashers:
            _hashers.append(ThreadPoolExecutor(1, thread_name_prefix="formflight-hash"))
        return _hashers[0]


#: errors of a file system that cannot take the files (as opposed to a bug)
_STORAGE_ERRNOS = {
    errno.ENOSPC,
    errno.EDQUOT,
    errno.EROFS,
    errno.EACCES,
    errno.EPERM,
    errno.EIO,
    errno.EFBIG,
    errno.ENOTDIR,
    errno.ENAMETOOLONG,
}


class Transaction:
    """The files of one run: staged in a hidden folder, moved into place together.

    :meth:`begin` (before any work) refuses clobbering names, creates the output folder
    and the staging folder, and probes both a write and the free space (``need_bytes``):
    a read-only folder, a missing permission or a disk too full for the datasets fail in
    a second, not after the simulation. Files are then staged by :meth:`write_bytes`, or by
    a writer given :meth:`stage` and then :meth:`add`. On an error, ctrl-c or SIGTERM the
    staging folder is removed (and any folders :meth:`begin` created): the output folder
    is as it was.

    :meth:`commit` writes nothing new: the manifest files are staged with the others, and
    the commit only renames, with SIGINT/SIGTERM/SIGHUP held (:func:`deferred_signals`):
    first a transitional manifest that accepts the old or the new version of each file,
    then every file, then the final manifest. If a rename fails (the file system went away
    or read-only half way), the files already moved are put back from hard links of the old
    ones taken beforehand, so the folder is again as it was. What remains: a crash or
    SIGKILL within the renames (microseconds) leaves some files new and some old, with the
    transitional manifest (the next run names them as formflight's; ``--force`` replaces
    them); and on a file
    system without hard links a failed rename cannot restore an old file it replaced.
    """

    def __init__(self, outdir: OutputDir, names: Sequence[str], need_bytes: int = 0) -> None:
        self.outdir = outdir
        self.names = list(names)
        self.need_bytes = int(need_bytes)
        self.staging: Path | None = None
        self.committed: list[Path] = []
        self._staged: dict[str, str] = {}  # name -> sha256, in the order staged
        self._hashing: dict[str, Future[str]] = {}  # name -> its sha256 being computed
        self._made: list[Path] = []  # folders begin() created, innermost last

    # -- before the work ------------------------------------------------------------------

    def begin(self) -> None:
        od = self.outdir
        od.check(self.names)
        try:
            self._mkdirs(od.path)
            od.sweep_stale()
            prefix = f"{STAGING_PREFIX}{_host()}-{os.getpid()}-"
            self.staging = Path(tempfile.mkdtemp(prefix=prefix, dir=od.path))
            probe = self.staging / ".probe"
            write_bytes(probe, b"formflight\n")
            probe.unlink()
            free = free_bytes(self.staging)
        except OSError as exc:
            self._remove_staging()
            raise OutputError(od.path, reason(exc)) from None
        except BaseException:  # ctrl-c here: __exit__ will not run
            self.rollback()
            raise
        if self.need_bytes > free:
            self._remove_staging()
            raise OutputError(
                od.path,
                os.strerror(errno.ENOSPC),
                f"the datasets need about {megabytes(self.need_bytes)}, {megabytes(free)} free",
            )

    def _mkdirs(self, path: Path) -> None:
        missing = []
        p = path.absolute()
        while not p.exists():
            missing.append(p)
            p = p.parent
        for d in reversed(missing):
            d.mkdir()
            self._made.append(d)

    # -- staging --------------------------------------------------------------------------

    def stage(self, name: str) -> Path:
        """The staged path of ``name``, for a writer that creates it; then :meth:`add`."""
        if self.staging is None:
            raise RuntimeError("the transaction has not begun")
        if Path(name).name != name or name.startswith(".formflight"):
            raise ValueError(f"not a plain result file name: {name!r}")
        if name not in self.names:
            self.outdir.check([name])
            self.names.append(name)
        return self.staging / name

    def add(self, name: str, sha256: str | None = None) -> Path:
        """Record the staged file ``name`` as part of the run; returns its final path. Its
        hash, when not given, is computed in a thread of its own while the command goes
        on (waited for by :meth:`commit`)."""
        self._hashing.pop(name, None)
        if sha256 is None:
            self._hashing[name] = _hasher().submit(_sha256, self.stage(name))
        self._staged[name] = sha256 or ""
        return self.outdir.path / name

    def write_bytes(self, name: str, data: bytes | memoryview) -> Path:
        """Stage ``name`` holding ``data``; returns the path it will have after the commit."""
        path = self.stage(name)
        try:
            write_bytes(path, data)
        except OSError as exc:
            raise OutputError(self.outdir.path, reason(exc)) from None
        return self.add(name, hashlib.sha256(data).hexdigest())

    # -- the end --------------------------------------------------------------------------

    def commit(self) -> list[Path]:
        """Move every staged file into place (see the class); returns their paths."""
        assert self.staging is not None
        od, staging = self.outdir, self.staging
        try:
            for name, hashed in self._hashing.items():
                self._staged[name] = hashed.result()
        except OSError as exc:
            self.rollback()
            raise OutputError(od.path, reason(exc)) from None
        self._hashing.clear()
        with deferred_signals():
            try:
                manifest = od.manifest_with(self._staged)
                transitional = od.manifest_with(self._staged, keep_old=True)
                write_bytes(staging / _NEXT, _manifest_bytes(transitional))
                write_bytes(staging / _FINAL, _manifest_bytes(manifest))
                backups = staging / _PREVIOUS
                backups.mkdir()
                linked = self._link_previous(backups)
                _fsync(staging)
            except OSError as exc:
                self.rollback()
                raise OutputError(od.path, reason(exc)) from None
            moves = [(_NEXT, MANIFEST), *((n, n) for n in self._staged), (_FINAL, MANIFEST)]
            done: list[str] = []
            try:
                for i, (src, dst) in enumerate(moves):
                    os.replace(staging / src, od.path / dst)
                    done.append(dst)
                    if i == 0 or i == len(moves) - 1:  # the manifest is durable first and last
                        _fsync(od.path)
            except OSError as exc:
                self._undo(done, backups, linked)
                self.rollback()
                raise OutputError(od.path, reason(exc)) from None
            od.set_manifest(manifest)
            self.committed = [od.path / n for n in self._staged]
            self._remove_staging(keep_made=True)
        return self.committed

    def _link_previous(self, backups: Path) -> set[str]:
        """Hard-link each file about to be replaced into ``backups``; returns their names."""
        linked = set()
        for name in [*self._staged, MANIFEST]:
            target = self.outdir.path / name
            if not target.exists():
                continue
            try:
                os.link(target, backups / name)
            except OSError as exc:
                if exc.errno in (errno.EPERM, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
                    continue  # no hard links here: that old file cannot be put back
                raise
            linked.add(name)
        return linked

    def _undo(self, done: list[str], backups: Path, linked: set[str]) -> None:
        od = self.outdir
        for name in dict.fromkeys(reversed(done)):
            target = od.path / name
            try:
                if name in linked:
                    os.replace(backups / name, target)
                elif not (name == MANIFEST and od.had_manifest):
                    target.unlink(missing_ok=True)
            except OSError:
                pass  # best effort: the folder is failing under us
        try:
            _fsync(od.path)
        except OSError:
            pass

    def rollback(self) -> None:
        """Remove every staged file and the folders :meth:`begin` created."""
        with deferred_signals():
            self._remove_staging()

    def _remove_staging(self, keep_made: bool = False) -> None:
        if self.staging is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = None
        if not keep_made:
            for d in reversed(self._made):
                try:
                    d.rmdir()  # only if still empty
                except OSError:
                    break
            self._made = []

    def __enter__(self) -> Transaction:
        self.begin()
        self.outdir._tx = self
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.outdir._tx = None
        if exc is None:
            self.commit()
            return
        self.rollback()
        if isinstance(exc, OutputError):
            raise OutputError(self.outdir.path, exc.reason, exc.detail) from None
        if isinstance(exc, OSError) and exc.errno in _STORAGE_ERRNOS:
            raise OutputError(self.outdir.path, reason(exc)) from None


def _is_hashes(v: object) -> bool:
    return isinstance(v, str) or (isinstance(v, list) and all(isinstance(h, str) for h in v))


def _manifest_bytes(manifest: dict[str, str | list[str]]) -> bytes:
    return json.dumps(manifest, indent=1, sort_keys=True).encode()


class OutputDir:
    """A results folder with overwrite protection and all-or-nothing runs.

    ``with outdir.transaction(names) as tx:`` stages every ``write_*`` made inside the
    block and moves them into place together at its end (:class:`Transaction`); a
    ``write_*`` outside a transaction is a transaction of its own.
    """

    def __init__(self, path: str | os.PathLike[str], force: bool = False) -> None:
        self.path = Path(path)
        self.force = force
        self._manifest_path = self.path / MANIFEST
        self._manifest: dict[str, str | list[str]] = {}
        self._tx: Transaction | None = None
        self.had_manifest = self._manifest_path.exists()
        if self.had_manifest:
            try:
                loaded = dict(json.loads(self._manifest_path.read_text()))
                self._manifest = {str(k): v for k, v in loaded.items() if _is_hashes(v)}
            except (ValueError, TypeError, OSError):
                self._manifest = {}

    def _known(self, name: str) -> set[str]:
        v = self._manifest.get(name)
        return set() if v is None else {v} if isinstance(v, str) else set(v)

    def changed(self, names: Sequence[str]) -> list[str]:
        """The ``names`` that exist here and are not formflight's own unchanged files (the
        ones this folder's manifest lists with their present content)."""
        out = []
        for name in names:
            target = self.path / name
            if target.exists() or target.is_symlink():
                known = self._known(name)
                if not (target.is_file() and bool(known) and _sha256(target) in known):
                    out.append(name)
        return out

    def check(self, names: list[str]) -> None:
        """Raise :class:`OutputExistsError` before any work if a name would replace a file
        (the module's policy: never without ``force``)."""
        if self.path.exists() and not self.path.is_dir():
            raise OutputExistsError(f"{self.path} exists and is not a folder; choose another --out")
        if self.force:
            return
        foreign = self.changed(names)
        ours = [
            n
            for n in names
            if n not in foreign and ((p := self.path / n).exists() or p.is_symlink())
        ]
        if not (ours or foreign):
            return
        what = []
        if ours:
            what.append(f"results of an earlier run ({', '.join(ours)})")
        if foreign:
            what.append(
                f"files formflight did not write or that changed since ({', '.join(foreign)})"
            )
        raise OutputExistsError(
            f"{self.path} already holds {' and '.join(what)}; refusing to replace them: "
            "pass --force to replace them, or --out DIR to write elsewhere"
        )

    def transaction(self, names: Sequence[str], need_bytes: int = 0) -> Transaction:
        """All files written in the ``with`` block appear together at its end, or none do.

        ``names``: the files the run will write (checked before any work); ``need_bytes``:
        a lower bound of their size, checked against the free space at the start.
        """
        if self._tx is not None:
            raise RuntimeError("a transaction is already open on this folder")
        return Transaction(self, names, need_bytes)

    def manifest_with(
        self, hashes: dict[str, str], keep_old: bool = False
    ) -> dict[str, str | list[str]]:
        """The manifest after writing ``hashes``; ``keep_old``: accept the old file too."""
        out = dict(self._manifest)
        for name, new in hashes.items():
            old = sorted(self._known(name) - {new}) if keep_old else []
            out[name] = [*old, new] if old else new
        return out

    def set_manifest(self, manifest: dict[str, str | list[str]]) -> None:
        self._manifest = dict(manifest)
        self.had_manifest = True

    def sweep_stale(self) -> None:
        """Remove staging folders left by a formflight process of this host that died."""
        if not self.path.is_dir():
            return
        for entry in self.path.iterdir():
            if entry.name.startswith(STAGING_PREFIX) and _stale(entry.name[len(STAGING_PREFIX) :]):
                shutil.rmtree(entry, ignore_errors=True)

    def _put(self, name: str, data: bytes | memoryview) -> Path:
        if self._tx is not None:
            return self._tx.write_bytes(name, data)
        with self.transaction([name]) as tx:
            tx.write_bytes(name, data)
        return self.path / name

    def stream_target(self, name: str) -> Path:
        """Staged path for a writer that creates ``name`` itself; then :meth:`register`.

        Only inside a :meth:`transaction`.
        """
        if self._tx is None:
            raise RuntimeError("stream_target needs an open transaction")
        return self._tx.stage(name)

    def register(self, name: str) -> Path:
        """Record a file written through :meth:`stream_target` as part of the run."""
        if self._tx is None:
            raise RuntimeError("register needs an open transaction")
        return self._tx.add(name)

    def write_dataset(self, name: str, ds: xr.Dataset) -> Path:
        """Stage ``ds`` as netCDF, serialised in memory first.

        HDF5 that meets a full disk while writing a file leaves itself in a state where
        h5netcdf's clean-up (deleting the half-made variable, closing the file again)
        crashes the process with a segmentation fault; built in memory, only ``os.write``
        meets the disk.
        """
        return self._put(name, dataset_bytes(ds))

    def write_figure(self, name: str, fig: Figure) -> Path:
        """Stage ``fig`` rendered in the format of ``name``'s suffix (png at 150 dpi, pdf).

        The figure's layout (constrained) is computed on its first write and then kept, so
        that writing it in a second format renders it once more instead of laying it out
        again (the positions stay those of the first write).
        """
        return self._put(name, figure_bytes(fig, Path(name).suffix.lstrip(".")))

    def write_text(self, name: str, text: str) -> Path:
        return self._put(name, text.encode("utf-8"))

    def write_bytes(self, name: str, data: bytes | memoryview) -> Path:
        """Stage ``data`` as ``name``: a file made elsewhere, e.g. by :func:`dataset_bytes`
        or :func:`figure_bytes` in another process."""
        return self._put(name, data)


def figure_bytes(fig: Figure, fmt: str) -> bytes:
    """``fig`` rendered as ``fmt`` (``"png"`` at 150 dpi, ``"pdf"``): the bytes
    :meth:`OutputDir.write_figure` stages, its layout kept for a second format."""
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=150)
    if fig.get_layout_engine() is not None:
        fig.set_layout_engine("none")  # keep the positions just computed
    return buf.getvalue()


def dataset_bytes(ds: xr.Dataset) -> bytes:
    """``ds`` as the netCDF file formflight stores (:mod:`formflight.results.cf`: compressed,
    the wall time only when the run asked for it), serialised in memory."""
    stored = ds.copy()
    stored.attrs = cf.file_attrs(ds.attrs, cf.records_timing(ds.attrs))
    data = stored.to_netcdf(engine="h5netcdf", encoding=cf.encoding(stored))
    assert data is not None
    return bytes(data)


def load_dataset(
    path: str | os.PathLike[str], variables: Sequence[str] | None = None
) -> xr.Dataset:
    """Read a result file written by formflight into memory: every variable, or those of
    ``variables`` it has (with the coordinates); times in s from the start of the flight,
    older files' placeholder dates too (:func:`cf.elapsed_time`)."""
    import xarray as xr

    with xr.open_dataset(path, engine="h5netcdf", decode_times=False) as ds:
        kept = ds if variables is None else ds[[v for v in variables if v in ds.variables]]
        return cf.elapsed_time(kept.load())
