"""FMUs shipped to workers as bytes and extracted once per process (docs/scale.md).

The client reads each FMU a scenario needs into an :class:`FMUBlob` (its bytes and
their SHA-256, the cache key) and sends it to every worker once: as the worker
process's start-up argument (``--executor processes``) or scattered to every Dask worker
(``--executor dask``). A worker never reads the client's disk: :func:`materialize`
writes each blob into a folder of its own (the Dask worker's local directory, or a
temporary folder), extracts it there once, and registers the extracted folder with
:func:`auvftc.fmi.host.register_extracted`, so every later instance in that process
loads from it instead of extracting the archive again (which took about 0.25 s of each
run's 0.44 s start-up). Blobs with the same key are the same FMU (the GUID is a content
hash too, but the key also covers FMUs built by other means).

Workers installed without a checkout have no ``models/`` folder: the vehicle and
observer-settings files then come from the plant FMU's ``resources/models``
(:func:`use_bundled_models`).
"""

from __future__ import annotations

import atexit
import hashlib
import os
import shutil
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from ..errors import ConfigError


@dataclass(frozen=True)
class FMUBlob:
    """One FMU as bytes: ``name`` (e.g. ``AUVPlant``), ``key`` (SHA-256 of the bytes,
    hex), ``data``."""

    name: str
    key: str
    data: bytes

    @classmethod
    def read(cls, name: str, path: str | Path) -> "FMUBlob":
        path = Path(path)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise ConfigError(f"FMU {name}: file '{path}' not found (run 'auvftc build')") \
                from None
        except OSError as exc:
            raise ConfigError(f"FMU {name}: cannot read '{path}': {exc.strerror}") from None
        return cls(name, hashlib.sha256(data).hexdigest(), data)

    def __repr__(self) -> str:          # never print the bytes
        return f"FMUBlob({self.name!r}, {self.key[:12]}, {len(self.data)} bytes)"


def read_blobs(fmus: Mapping[str, str | Path]) -> dict[str, FMUBlob]:
    """name -> blob of every FMU (ConfigError naming a missing file)."""
    return {name: FMUBlob.read(name, path) for name, path in sorted(fmus.items())}


#: key -> local FMU path, in this process
_LOCAL: dict[str, Path] = {}
_ROOT: list[Path] = []


def _root(base: str | Path | None) -> Path:
    if _ROOT:
        return _ROOT[0]
    root = Path(tempfile.mkdtemp(prefix=f"auvftc-fmus-{os.getpid()}-",
                                 dir=str(base) if base else None))
    _ROOT.append(root)
    atexit.register(shutil.rmtree, root, True)
    return root


def materialize(blobs: Mapping[str, FMUBlob], base: str | Path | None = None
                ) -> dict[str, Path]:
    """name -> local FMU file of every blob: written and extracted once per process
    (``base``: the folder to cache in, default the system's temporary folder)."""
    from ..fmi.host import register_extracted
    out = {}
    for name, blob in blobs.items():
        path = _LOCAL.get(blob.key)
        if path is None or not path.is_file():
            folder = _root(base) / blob.key[:20]
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / f"{blob.name}.fmu"
            tmp = folder / f".{blob.name}.fmu.tmp"
            tmp.write_bytes(blob.data)
            os.replace(tmp, path)
            unzipped = folder / "unzipped"
            shutil.rmtree(unzipped, ignore_errors=True)
            with zipfile.ZipFile(path) as z:
                z.extractall(unzipped)
            register_extracted(path, unzipped)
            _LOCAL[blob.key] = path
        out[name] = path
    use_bundled_models(out)
    return out


def use_bundled_models(fmus: Mapping[str, Path]) -> None:
    """Without a checkout (no ``models/`` beside the package), read the vehicle and
    observer-settings files from an extracted FMU's ``resources/models``."""
    from ..paths import MODELS_DIR
    if MODELS_DIR.is_dir():
        return
    from ..fmi.host import _EXTRACTED
    for path in fmus.values():
        folder = _EXTRACTED.get(str(Path(path).resolve()))
        models = Path(folder or "") / "resources" / "models"
        if folder and models.is_dir():
            from ..model import vehicle
            from ..observers import settings
            vehicle.MODELS_DIR = models
            settings.OBSERVER_SETTINGS_DIR = models / "observers"
            return


def clear() -> None:
    """Forget and remove this process's cache (tests)."""
    from ..fmi.host import unregister_extracted
    for path in _LOCAL.values():
        unregister_extracted(path)
    _LOCAL.clear()
    for root in _ROOT:
        shutil.rmtree(root, ignore_errors=True)
    _ROOT.clear()
