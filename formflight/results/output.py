"""Writing results: atomically, and never over a file formflight did not write.

Every file formflight writes goes through :class:`AtomicFile`: written under a temporary
name beside its target, flushed to disk, then renamed over the target, so a reader sees
the old file or the whole new one, never a torn one, even after a crash.

Each output folder keeps a manifest ``.formflight-manifest.json`` of the files formflight
wrote there with their SHA-256. A file is replaced only if the manifest lists it with the
hash it still has (so a file the user edited or made is never replaced), or if ``force``.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

import xarray as xr

from ..errors import OutputExistsError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

MANIFEST = ".formflight-manifest.json"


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
        fd, tmp = tempfile.mkstemp(
            prefix=f".{self.target.name}.", suffix=".part", dir=self.target.parent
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


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class OutputDir:
    """A results folder with overwrite protection."""

    def __init__(self, path: str | os.PathLike[str], force: bool = False) -> None:
        self.path = Path(path)
        self.force = force
        self._manifest_path = self.path / MANIFEST
        self._manifest: dict[str, str] = {}
        if self._manifest_path.exists():
            try:
                self._manifest = dict(json.loads(self._manifest_path.read_text()))
            except (ValueError, TypeError):
                self._manifest = {}

    def check(self, names: list[str]) -> None:
        """Raise :class:`OutputExistsError` before any work if a name would clobber a file."""
        if self.path.exists() and not self.path.is_dir():
            raise OutputExistsError(f"{self.path} exists and is not a folder; choose another --out")
        clobbered = []
        for name in names:
            target = self.path / name
            if target.exists() and not self.force:
                known = self._manifest.get(name)
                if known is None or known != _sha256(target):
                    clobbered.append(str(target))
        if clobbered:
            raise OutputExistsError(
                "refusing to overwrite files formflight did not write (or that changed since): "
                + ", ".join(clobbered)
                + "; choose another --out or pass --force"
            )

    def _write(self, name: str, writer: Callable[[Path], None]) -> Path:
        self.check([name])
        self.path.mkdir(parents=True, exist_ok=True)
        target = self.path / name
        with AtomicFile(target) as tmp:
            writer(tmp)
        self._manifest[name] = _sha256(target)
        self._save_manifest()
        return target

    def _save_manifest(self) -> None:
        with AtomicFile(self._manifest_path) as tmp:
            tmp.write_text(json.dumps(self._manifest, indent=1, sort_keys=True))

    def stream_target(self, name: str) -> Path:
        """Path for a writer that creates ``name`` atomically itself; call :meth:`register`."""
        self.check([name])
        self.path.mkdir(parents=True, exist_ok=True)
        return self.path / name

    def register(self, name: str) -> None:
        """Record a file written through :meth:`stream_target` as formflight's own."""
        self._manifest[name] = _sha256(self.path / name)
        self._save_manifest()

    def write_dataset(self, name: str, ds: xr.Dataset) -> Path:
        return self._write(name, lambda p: ds.to_netcdf(p, engine="h5netcdf"))

    def write_figure(self, name: str, fig: Figure) -> Path:
        fmt = Path(name).suffix.lstrip(".")
        return self._write(name, lambda p: fig.savefig(p, format=fmt, dpi=150))

    def write_text(self, name: str, text: str) -> Path:
        def write(p: Path) -> None:
            p.write_text(text)

        return self._write(name, write)


def load_dataset(path: str | os.PathLike[str]) -> xr.Dataset:
    """Read a result file written by formflight (fully into memory)."""
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()
