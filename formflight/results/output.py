"""Writing results: atomically, and never over a file formflight did not write.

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

import xarray as xr
from matplotlib.figure import Figure

from ..errors import OutputExistsError

MANIFEST = ".formflight-manifest.json"


def default_mode() -> int:
    """Permissions of a new file under the current umask (mkstemp alone gives 0600)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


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
        fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".part", dir=self.path)
        os.close(fd)
        tmp_path = Path(tmp)
        try:
            writer(tmp_path)
            os.chmod(tmp_path, default_mode())
            os.replace(tmp_path, target)
        except BaseException:
            tmp_path.unlink(missing_ok=True)
            raise
        self._manifest[name] = _sha256(target)
        self._save_manifest()
        return target

    def _save_manifest(self) -> None:
        fd, tmp = tempfile.mkstemp(prefix=".manifest.", suffix=".part", dir=self.path)
        with os.fdopen(fd, "w") as fh:
            json.dump(self._manifest, fh, indent=1, sort_keys=True)
        os.chmod(tmp, default_mode())
        os.replace(tmp, self._manifest_path)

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
