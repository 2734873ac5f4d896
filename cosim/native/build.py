"""Compile the native stepping core with gcc at first use and load it.

The shared library lives in ``$ARMCOSIM_CACHE/native/<hash>/`` (default
``~/.cache/armcosim``), where ``<hash>`` is the SHA-256 of the C source, the
generated ``core_abi.h`` (see :mod:`cosim.native.abi`) and the compiler
flags: editing any of them rebuilds, anything else reuses the cached build.
Compilation is atomic (build to a temporary name, rename), so concurrent
first uses are safe. At load the library's ABI version and struct layout are
compared with :mod:`cosim.native.abi`'s; a mismatch is refused.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from ctypes import POINTER, c_double, c_int, c_longlong, c_size_t
from pathlib import Path

from . import abi
from ..cache import cache_dir
from ..errors import CosimError

SOURCE = Path(__file__).with_name("core.c")
FLAGS = ["-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-Wall", "-Wextra",
         "-Wformat=2", "-Wformat-nonliteral", "-Wformat-security", "-Werror"]
_core = None
_lock = threading.Lock()

CSlave, COp, CEvent, CLog, CCtx, CFmi3Instance = (abi.ctypes_struct(n) for n in ("Slave", "Op", "Event", "Log", "Ctx",
                                                                                  "Fmi3Instance"))


class NativeUnavailable(CosimError, RuntimeError):
    """The native core cannot be built (no compiler, or it failed) or loaded."""


def compile_core(out: Path, cc: str | None = None, extra_flags=()) -> Path:
    """Compile ``core.c`` with the generated ``core_abi.h`` into the shared library ``out``.

    ``extra_flags`` are added after :data:`FLAGS` (the sanitizer tests build with
    ``-fsanitize=...``). Raises :class:`NativeUnavailable` when it fails.
    """
    cc = cc or os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        raise NativeUnavailable(f"C compiler {cc!r} not found; the native core needs one (set CC, install gcc, "
                                "or run the Python loop: armcosim run --python, simulate(native=False))")
    out = Path(out)
    with tempfile.TemporaryDirectory(prefix="armcosim-core-") as tmp:
        (Path(tmp) / "core_abi.h").write_text(abi.c_header())
        shutil.copyfile(SOURCE, Path(tmp) / "core.c")
        tmp_out = out.with_name(f"{out.name}.{os.getpid()}.{threading.get_ident()}.tmp")
        proc = subprocess.run([cc, *FLAGS, *extra_flags, "-I", tmp, "-o", str(tmp_out), str(Path(tmp) / "core.c"),
                               "-lm"], capture_output=True, text=True)
        if proc.returncode != 0:
            tmp_out.unlink(missing_ok=True)
            raise NativeUnavailable(f"compiling {SOURCE} failed:\n{proc.stderr}")
        tmp_out.replace(out)
    return out


def library_path() -> Path:
    """Build (if needed) and return the path of the compiled core."""
    cc = os.environ.get("CC", "gcc")
    digest = hashlib.sha256(SOURCE.read_bytes() + abi.c_header().encode()
                            + " ".join([cc] + FLAGS).encode()).hexdigest()[:16]
    out = cache_dir("native") / digest / "libarmcosim_core.so"
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    return compile_core(out, cc)


def _declare(lib) -> None:
    lib.cosim_abi_version.restype, lib.cosim_abi_version.argtypes = c_int, []
    lib.cosim_abi_layout.restype, lib.cosim_abi_layout.argtypes = c_size_t, [POINTER(c_size_t), c_size_t]
    lib.cosim_check.restype, lib.cosim_check.argtypes = c_int, [POINTER(CCtx)]
    lib.cosim_clock_cost.restype, lib.cosim_clock_cost.argtypes = c_longlong, []
    lib.cosim_run.restype = c_longlong
    lib.cosim_run.argtypes = [POINTER(CCtx), c_longlong, c_longlong, POINTER(c_double), c_longlong]
    lib.cosim_exchange_init.restype, lib.cosim_exchange_init.argtypes = c_int, [POINTER(CCtx), c_longlong]
    lib.cosim_fmi3_logger.restype = None


def check_abi(lib, path) -> None:
    """Refuse a library built from another definition than :mod:`cosim.native.abi`."""
    version = lib.cosim_abi_version()
    if version != abi.ABI_VERSION:
        raise NativeUnavailable(f"{path}: native core ABI version {version}, expected {abi.ABI_VERSION}")
    want = abi.layout()
    got = (c_size_t * len(want))()
    n = lib.cosim_abi_layout(got, len(want))
    if n != len(want) or list(got) != want:
        raise NativeUnavailable(f"{path}: native core struct layout differs from cosim/native/abi.py "
                                f"({list(got)[:n]} != {want}); delete the file to rebuild it")


def load_core(path: Path | None = None):
    """The loaded core (a ctypes.CDLL with argtypes set, ABI checked), built on first use.

    ``path`` loads a given build instead of the cached one (it is not kept).
    """
    global _core
    if path is not None:
        lib = ctypes.CDLL(str(path))
        _declare(lib)
        check_abi(lib, path)
        return lib
    with _lock:
        if _core is None:
            p = library_path()
            try:
                lib = ctypes.CDLL(str(p))
            except OSError as exc:
                raise NativeUnavailable(f"{p}: cannot load the native core ({exc})") from None
            _declare(lib)
            check_abi(lib, p)
            _core = lib
    return _core
