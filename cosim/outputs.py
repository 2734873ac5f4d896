"""Output files and directories: checked before the work, written atomically.

One rule for every command that writes (``run --out`` and ``--plot-out``,
``export``, ``train``, ``fit-fdi``, ``reproduce``, ``campaign``, ``build``):

- the path is checked *before* any work: an unknown extension, a path that is
  a directory (or, for a directory output, a file), a parent that is a file,
  or a directory that cannot be written is refused with one line saying what
  to give instead (:func:`check_file`, :func:`check_dir`, and the argparse
  types :class:`OutputFile`, :class:`OutputDir`);
- a missing parent directory is created, and that is said on the
  ``armcosim`` logger (the CLI prints it: ``armcosim: creating directory ...``);
- a file is written under a unique temporary name in its own directory and
  renamed over the target in one step (:func:`atomic_output`), so a reader
  never sees half a file and several writers of the same path never collide:
  the last rename wins with a complete file.
"""
from __future__ import annotations

import contextlib
import logging
import os
import tempfile
from pathlib import Path

from .errors import CosimError

log = logging.getLogger("armcosim")

_UMASK = os.umask(0o022)
os.umask(_UMASK)

RESULTS = (".csv", ".parquet", ".pq")
FIGURES = (".png", ".pdf", ".svg")
SSP = (".ssp",)
SSV = (".ssv",)
SSD = (".ssd",)


class OutputPathError(CosimError, ValueError):
    """An output path that cannot be written as asked."""


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _writable_dir(directory: Path, shown: str, option: str) -> None:
    """Refuse unless ``directory`` exists as a writable directory or can be created."""
    base = _nearest_existing(directory)
    if not base.is_dir():
        raise OutputPathError(f"{option} {shown}: {base} is a file, not a directory")
    if not os.access(base, os.W_OK | os.X_OK):
        raise OutputPathError(f"{option} {shown}: directory {base} is not writable")


def check_file(path, extensions, what: str = "output", option: str = "--out") -> Path:
    """Check that ``path`` can be written as a ``what`` file with one of ``extensions``.

    Raises
    ------
    OutputPathError
        Unknown extension, a directory at ``path``, a file where a parent
        directory should be, or no permission to write there.
    """
    p = Path(path)
    shown = str(path)
    if p.suffix.lower() not in extensions:
        raise OutputPathError(f"{option} {shown}: unknown extension {p.suffix or '(none)'!r}; use "
                              f"{' or '.join(extensions)} ({what})")
    if p.is_dir():
        raise OutputPathError(f"{option} {shown}: is a directory; give a file name ending in "
                              f"{' or '.join(extensions)}")
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputPathError(f"{option} {shown}: the file exists and is not writable")
    _writable_dir(p.parent if str(p.parent) else Path("."), shown, option)
    return p


def check_dir(path, option: str = "--out") -> Path:
    """Check that ``path`` is, or can be created as, a writable directory."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputPathError(f"{option} {path}: is a file; give a directory")
    _writable_dir(p, str(path), option)
    return p


def ensure_dir(directory) -> Path:
    """Create ``directory`` (and its parents) if missing, saying so on the ``armcosim`` logger."""
    d = Path(directory)
    if not d.is_dir():
        log.info("creating directory %s", d)
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputPathError(f"cannot create directory {d} ({exc.strerror or exc})") from None
    return d


def temporary_for(path) -> Path:
    """A new, unique, empty file next to ``path`` (its parent created if missing)."""
    target = Path(path)
    ensure_dir(target.parent if str(target.parent) else Path("."))
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    except OSError as exc:
        raise OutputPathError(f"{target}: cannot write in {target.parent} ({exc.strerror or exc})") from None
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)
    return Path(tmp)


def commit(tmp, path) -> Path:
    """Rename the finished temporary file ``tmp`` over ``path`` in one step."""
    try:
        os.replace(tmp, path)
    except OSError as exc:
        discard(tmp)
        raise OutputPathError(f"{path}: cannot write it ({exc.strerror or exc})") from None
    return Path(path)


def discard(tmp) -> None:
    """Remove a temporary file that will not be committed."""
    with contextlib.suppress(OSError):
        os.unlink(tmp)


@contextlib.contextmanager
def atomic_output(path):
    """Yield a unique temporary path next to ``path``; on success rename it to ``path``.

    The parent directory is created if missing (see :func:`ensure_dir`). On
    an exception the temporary file is removed and ``path`` left as it was.
    """
    tmp = temporary_for(path)
    try:
        yield tmp
    except BaseException:
        discard(tmp)
        raise
    commit(tmp, path)


class OutputFile:
    """Marks an argparse option as an output file with one of ``extensions``.

    Used as ``type=``: the value is kept as given, and the CLI checks it with
    :meth:`check` (see :func:`check_file`) before the command runs.
    ``keep`` lists sentinel values passed through unchecked (e.g. ``"default"``).
    """

    def __init__(self, *extensions: str, what: str = "output", keep=()):
        self.extensions, self.what, self.keep = tuple(extensions), what, tuple(keep)

    def __call__(self, text: str) -> str:
        return text

    def check(self, value, option: str) -> None:
        if value not in self.keep:
            check_file(value, self.extensions, self.what, option)


class OutputDir:
    """Marks an argparse option as an output directory, checked (:func:`check_dir`) by the CLI
    before the command runs; the command creates it with :func:`ensure_dir`."""

    def __call__(self, text: str) -> str:
        return text

    def check(self, value, option: str) -> None:
        check_dir(value, option)


__all__ = ["RESULTS", "FIGURES", "SSP", "SSV", "SSD", "OutputPathError", "check_file", "check_dir",
           "ensure_dir", "temporary_for", "commit", "discard", "atomic_output", "OutputFile", "OutputDir"]
