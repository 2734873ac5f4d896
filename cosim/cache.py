"""Content-addressed cache of unpacked archives and compiled helpers.

Everything lives under ``$ARMCOSIM_CACHE`` (default ``~/.cache/armcosim``);
an archive is unpacked once per content hash, atomically, so concurrent
processes (Dask workers, parallel tests) can share it.
"""
from __future__ import annotations

import hashlib
import io
import os
import shutil
import zipfile
from pathlib import Path

from .errors import BadFileError, MissingFileError


def cache_root() -> Path:
    """``$ARMCOSIM_CACHE`` or ``~/.cache/armcosim``."""
    root = os.environ.get("ARMCOSIM_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "armcosim"


def unpack_archive(path, kind: str, marker: str, what: str, not_zip: str | None = None) -> Path:
    """Unpack the zip archive ``path`` into ``cache_root()/kind/<content hash>``.

    Parameters
    ----------
    path : path-like
    kind : str
        Cache subdirectory (``"fmu"``, ``"ssp"``).
    marker : str
        A member the archive must have at its root (``modelDescription.xml``).
    what : str
        What the file is, for messages (``"FMU"``, ``"SSP archive"``).
    not_zip : str, optional
        Message for a file that is not a zip archive (default
        ``"not a valid <what> (not a zip archive)"``).

    Raises
    ------
    cosim.errors.MissingFileError
        If ``path`` does not exist.
    cosim.errors.BadFileError
        If it is not a zip archive, lacks ``marker``, or has a member whose name
        would escape the directory.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise MissingFileError(f"{path}: {what} not found") from None
    out = cache_root() / kind / hashlib.sha256(data).hexdigest()[:24]
    if (out / marker).is_file():
        return out
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile:
        raise BadFileError(f"{path}: {not_zip or f'not a valid {what} (not a zip archive)'}") from None
    with zf:
        names = zf.namelist()
        if marker not in names:
            raise BadFileError(f"{path}: archive has no {marker} at its root (not a valid {what})")
        for member in names:
            if member.startswith("/") or ".." in Path(member).parts:
                raise BadFileError(f"{path}: unsafe member name {member!r} in the {what}")
        tmp = out.with_name(f"{out.name}.tmp{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        zf.extractall(tmp)
    try:
        tmp.rename(out)
    except OSError:  # another process unpacked the same archive first
        shutil.rmtree(tmp, ignore_errors=True)
    return out
