"""Content-addressed cache of unpacked archives and compiled helpers.

Everything lives under ``$ARMCOSIM_CACHE`` (default ``~/.cache/armcosim``);
an archive is unpacked once per content hash, atomically, so concurrent
processes (Dask workers, parallel tests) can share it.

Archives are checked before anything is written: the file must be a regular
file within :data:`MAX_ARCHIVE_BYTES`, its members' declared sizes must add up
to at most :data:`MAX_UNPACKED_BYTES` (a zip bomb is refused, not unpacked),
and a member with a bad CRC, an unsupported compression or a password is
reported naming the user's file and the member. A failed unpack leaves
nothing behind.

Messages name the user's files, never the cache: :func:`display_name` turns a
path inside an unpacked archive back into ``archive!member`` (nested, e.g.
``system.ssp!resources/arm2dof.fmu!binaries/linux64/arm2dof.so``).
"""
from __future__ import annotations

import hashlib
import io
import os
import shutil
import tempfile
import zipfile
import zlib
from pathlib import Path

from .errors import BadFileError, CosimError, MissingFileError

#: Largest archive file read (bytes).
MAX_ARCHIVE_BYTES = 1 << 30
#: Largest total of the members' declared uncompressed sizes (bytes).
MAX_UNPACKED_BYTES = 2 << 30
#: Most members an archive may have.
MAX_MEMBERS = 100_000

#: unpacked directory -> how to name it in messages (the user's archive)
_ORIGINS: dict[str, str] = {}


class CacheError(CosimError, OSError):
    """The cache directory cannot be used (``$ARMCOSIM_CACHE`` is a file, unwritable, ...)."""


def cache_root() -> Path:
    """``$ARMCOSIM_CACHE`` or ``~/.cache/armcosim``."""
    root = os.environ.get("ARMCOSIM_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "armcosim"


def _where() -> str:
    root = os.environ.get("ARMCOSIM_CACHE")
    return (f"ARMCOSIM_CACHE={root}" if root else f"the cache {cache_root()}")


def cache_dir(kind: str) -> Path:
    """``cache_root()/kind``, created if missing.

    Raises
    ------
    CacheError
        When it cannot be created (a file in the way, no permission), with
        what to do about it.
    """
    d = cache_root() / kind
    try:
        d.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise CacheError(f"{_where()}: {d} cannot be a directory (a file is in the way); point ARMCOSIM_CACHE "
                         "at a directory, or unset it to use ~/.cache/armcosim") from None
    except OSError as exc:
        raise CacheError(f"{_where()}: cannot create {d} ({exc.strerror or exc}); point ARMCOSIM_CACHE at a "
                         "writable directory") from None
    return d


def display_name(path) -> str:
    """How to name ``path`` for the user: ``archive!member`` inside an unpacked archive."""
    p = os.path.abspath(path)
    for root, origin in list(_ORIGINS.items()):
        if p == root or p.startswith(root + os.sep):
            rel = os.path.relpath(p, root)
            return origin if rel == "." else f"{origin}!{rel}"
    return str(path)


def read_bounded(path: Path, what: str, limit: int) -> bytes:
    """The bytes of ``path``; a missing, unreadable, special or larger than ``limit`` file is a
    clear error naming it (as the user knows it, see :func:`display_name`) and ``what`` it is."""
    name = display_name(path)
    try:
        if path.exists() and not path.is_file():
            raise BadFileError(f"{name}: is {'a directory' if path.is_dir() else 'not a regular file'} "
                               f"({what} expected)")
        size = path.stat().st_size
        if size > limit:
            raise BadFileError(f"{name}: {size} bytes is more than a {what} may have ({limit} bytes)")
        return path.read_bytes()
    except FileNotFoundError:
        raise MissingFileError(f"{name}: {what} not found") from None
    except OSError as exc:
        raise BadFileError(f"{name}: cannot read the {what} ({exc.strerror or exc})") from None


def _check_members(zf: zipfile.ZipFile, name: str, marker: str, what: str) -> None:
    infos = zf.infolist()
    if len(infos) > MAX_MEMBERS:
        raise BadFileError(f"{name}: {len(infos)} members, more than the {MAX_MEMBERS} an {what} may have")
    names = [i.filename for i in infos]
    if marker not in names:
        raise BadFileError(f"{name}: archive has no {marker} at its root (not a valid {what})")
    total = 0
    for info in infos:
        member = info.filename
        if member.startswith("/") or ".." in Path(member).parts or "\0" in member:
            raise BadFileError(f"{name}: unsafe member name {member!r} in the {what}")
        if info.flag_bits & 0x1:
            raise BadFileError(f"{name}: member {member} is encrypted; an {what} must not be")
        total += info.file_size
        if total > MAX_UNPACKED_BYTES:
            raise BadFileError(f"{name}: member {member} declares {info.file_size} bytes; the members add up to "
                               f"more than the {MAX_UNPACKED_BYTES} bytes an {what} may unpack to")


def _extract(zf: zipfile.ZipFile, tmp: Path, name: str, what: str) -> None:
    for info in zf.infolist():
        try:
            zf.extract(info, tmp)
        except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
            raise BadFileError(f"{name}: member {info.filename} is corrupt ({exc}); the {what} is damaged, "
                               "rebuild or download it again") from None
        except NotImplementedError as exc:
            raise BadFileError(f"{name}: member {info.filename}: {exc}") from None
        except RuntimeError as exc:  # zipfile: encrypted members need a password
            raise BadFileError(f"{name}: member {info.filename}: {exc}") from None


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
        If it is not a zip archive, lacks ``marker``, has a member whose name
        would escape the directory, declares too much data, or is corrupt.
    CacheError
        If the cache cannot be written.
    """
    path = Path(path)
    name = display_name(path)
    data = read_bounded(path, what, MAX_ARCHIVE_BYTES)
    out = cache_dir(kind) / hashlib.sha256(data).hexdigest()[:24]
    if (out / marker).is_file():
        _ORIGINS[os.path.abspath(out)] = name
        return out
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, ValueError, EOFError):
        raise BadFileError(f"{name}: {not_zip or f'not a valid {what} (not a zip archive)'}") from None
    tmp = None
    try:
        with zf:
            _check_members(zf, name, marker, what)
            # unique per call: two threads of one process unpacking the same archive must not share it
            tmp = Path(tempfile.mkdtemp(prefix=f"{out.name}.", suffix=".tmp", dir=out.parent))
            _extract(zf, tmp, name, what)
        try:
            tmp.rename(out)
        except OSError:  # another process unpacked the same archive first
            shutil.rmtree(tmp, ignore_errors=True)
    except OSError as exc:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, CosimError):
            raise
        raise CacheError(f"{name}: cannot unpack into {_where()} ({exc.strerror or exc})") from None
    except BaseException:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    _ORIGINS[os.path.abspath(out)] = name
    return out
