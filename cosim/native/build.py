"""Compile the native stepping core with gcc at first use and load it.

The shared library lives in ``$ARMCOSIM_CACHE/native/<hash>/`` (default
``~/.cache/armcosim``), where ``<hash>`` is the SHA-256 of the C source and
the compiler flags: editing the source or the flags rebuilds, anything else
reuses the cached build. Compilation is atomic (build to a temporary name,
rename), so concurrent first uses are safe.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
from ctypes import POINTER, Structure, c_char_p, c_double, c_int, c_longlong, c_size_t, c_uint, c_void_p
from pathlib import Path

from ..cache import cache_root
from ..errors import CosimError

SOURCE = Path(__file__).with_name("core.c")
FLAGS = ["-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-Wall", "-Wextra"]
_core = None


class NativeUnavailable(CosimError, RuntimeError):
    """The native core cannot be built (no compiler, or it failed)."""


class CSlave(Structure):
    _fields_ = [("instance", c_void_p), ("k", c_int), ("doStep", c_void_p), ("setReal", c_void_p),
                ("getReal", c_void_p), ("setInteger", c_void_p), ("getInteger", c_void_p),
                ("setBoolean", c_void_p), ("getBoolean", c_void_p)]


class COp(Structure):
    _fields_ = [("slave", c_int), ("kind", c_int), ("type", c_int), ("n", c_int),
                ("vrs", POINTER(c_uint)), ("idx", POINTER(c_int)), ("held", POINTER(c_int)),
                ("factor", POINTER(c_double)), ("offset", POINTER(c_double))]


class CEvent(Structure):
    _fields_ = [("step", c_longlong), ("kind", c_int), ("slave", c_int), ("type", c_int), ("vr", c_uint),
                ("value", c_double), ("op", c_int), ("pos", c_int), ("slot", c_int)]


class CCtx(Structure):
    _fields_ = [("n_slaves", c_int), ("slaves", POINTER(CSlave)), ("n_ops", c_int), ("ops", POINTER(COp)),
                ("buf", POINTER(c_double)), ("n_rec", c_int), ("rec", POINTER(c_int)),
                ("n_events", c_int), ("events", POINTER(CEvent)), ("next_event", c_int),
                ("t0_ns", c_longlong), ("h_ns", c_longlong), ("n_total", c_longlong),
                ("timing", c_int), ("t_sum", POINTER(c_longlong)), ("t_max", POINTER(c_longlong)),
                ("t_count", POINTER(c_longlong)), ("scratch", POINTER(c_double)), ("iscratch", POINTER(c_int)),
                ("err_kind", c_int), ("err_slave", c_int), ("err_status", c_int), ("err_op", c_int),
                ("err_pos", c_int), ("err_step", c_longlong), ("err_func", c_char_p),
                ("rec_every", c_longlong), ("due", POINTER(c_int))]


def _cache_dir() -> Path:
    return cache_root() / "native"


def library_path() -> Path:
    """Build (if needed) and return the path of the compiled core."""
    src = SOURCE.read_bytes()
    cc = os.environ.get("CC", "gcc")
    digest = hashlib.sha256(src + " ".join([cc] + FLAGS).encode()).hexdigest()[:16]
    out = _cache_dir() / digest / "libarmcosim_core.so"
    if out.is_file():
        return out
    if shutil.which(cc) is None:
        raise NativeUnavailable(f"C compiler {cc!r} not found; the native core needs one (or use native=False)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f"{out.name}.{os.getpid()}.tmp")
    proc = subprocess.run([cc, *FLAGS, "-o", str(tmp), str(SOURCE), "-ldl", "-lm"],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise NativeUnavailable(f"compiling {SOURCE} failed:\n{proc.stderr}")
    tmp.replace(out)
    return out


def load_core():
    """The loaded core (a ctypes.CDLL with argtypes set), built on first use."""
    global _core
    if _core is None:
        lib = ctypes.CDLL(str(library_path()))
        lib.cosim_run.restype = c_longlong
        lib.cosim_run.argtypes = [POINTER(CCtx), c_longlong, c_longlong, POINTER(c_double)]
        lib.cosim_resolve.restype = c_int
        lib.cosim_resolve.argtypes = [c_char_p, POINTER(CSlave)]
        lib.cosim_log_fetch.restype = c_size_t
        lib.cosim_log_fetch.argtypes = [c_char_p, c_size_t]
        _core = lib
    return _core
