"""The last step of ``auvftc build``: turn pythonfmu's archive into the FMU we ship.

* our native binary (:mod:`auvftc.fmi.native`) replaces pythonfmu's
  ``binaries/linux64/<id>.so`` when it could be compiled; win64 keeps pythonfmu's DLL;
* the compiled kernels of the fast path (:mod:`auvftc.clib`: the MPC's QP construction
  and the network) go into the bundled package's ``_lib/`` folders, so the FMU's
  controller never needs a compiler in the host;
* ``resources/auvftc-python.txt`` says where the building Python is (the native
  binary's start-up) and the private module name of the bundled package;
* ``documentation/index.html``: the unit's catalogue page;
* reproducible: entries sorted, fixed timestamps and permissions, no generation time,
  and the GUID is a hash of the content, so two builds of the same tree on the same
  machine are byte-identical and a changed FMU always has a new GUID.
"""

from __future__ import annotations

import hashlib
import os
import re
import uuid
import zipfile
from pathlib import Path

from . import native

#: every entry's timestamp (the zip format's earliest)
EPOCH = (1980, 1, 1, 0, 0, 0)
GUID_RE = re.compile(rb'guid="[^"]*"')
DATE_RE = re.compile(rb'\s+generationDateAndTime="[^"]*"')
PACKAGE_PREFIX = "resources/auvftc/"


def read_entries(path: Path) -> dict[str, bytes]:
    """name -> bytes of every file in the archive."""
    with zipfile.ZipFile(path) as z:
        return {i.filename: z.read(i) for i in z.infolist() if not i.is_dir()}


def content_guid(entries: dict[str, bytes]) -> str:
    """A GUID from everything in the FMU except the GUID itself."""
    h = hashlib.sha256()
    for name in sorted(entries):
        data = entries[name]
        if name == "modelDescription.xml":
            data = GUID_RE.sub(b'guid=""', data)
        h.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    return "{" + str(uuid.UUID(bytes=h.digest()[:16], version=5)) + "}"


def write_entries(path: Path, entries: dict[str, bytes]) -> None:
    """A deterministic archive, written next to ``path`` and moved over it."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as z:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            executable = name.startswith("binaries/")
            info.external_attr = (0o100755 if executable else 0o100644) << 16
            info.create_system = 3                          # unix permissions
            z.writestr(info, entries[name])
    os.replace(tmp, path)


def model_identifier(entries: dict[str, bytes]) -> str:
    md = entries["modelDescription.xml"]
    found = re.search(rb'<CoSimulation[^>]*modelIdentifier="([^"]+)"', md)
    if not found:
        raise ValueError("modelDescription.xml has no CoSimulation modelIdentifier")
    return found.group(1).decode()


def finish(path: Path, library: Path | None, documentation: str | None = None,
           kernels: dict[str, Path] | None = None) -> str:
    """Rewrite the built FMU at ``path`` in place; returns its GUID.

    ``library``: our compiled native binary (None: keep pythonfmu's);
    ``documentation``: the HTML of ``documentation/index.html`` (None: none);
    ``kernels``: compiled kernel libraries by their path inside the package
    (``controllers/kernel/_lib/mpc_build-<key>.so``, ...).
    """
    entries = read_entries(path)
    for rel, lib in (kernels or {}).items():
        entries[PACKAGE_PREFIX + rel] = Path(lib).read_bytes()
    package = {n[len(PACKAGE_PREFIX):]: b for n, b in entries.items()
               if n.startswith(PACKAGE_PREFIX)}
    alias = native.package_alias(package)
    if library is not None:
        entries[f"binaries/linux64/{model_identifier(entries)}.so"] = library.read_bytes()
    entries["resources/" + native.CONFIG_FILE] = native.config_text(alias).encode()
    if documentation is not None:
        entries["documentation/index.html"] = documentation.encode()
    entries["modelDescription.xml"] = DATE_RE.sub(b"", entries["modelDescription.xml"])
    guid = content_guid(entries)
    entries["modelDescription.xml"] = GUID_RE.sub(f'guid="{guid}"'.encode(),
                                                   entries["modelDescription.xml"], count=1)
    write_entries(path, entries)
    return guid
