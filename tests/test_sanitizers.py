"""The FMU wrapper and the native core built with sanitizers, run clean.

- AddressSanitizer + UndefinedBehaviorSanitizer: every shipped FMU's binary is
  rebuilt from its own ``sources/`` with ``-fsanitize=address,undefined``
  (and ``-fno-sanitize-recover=all``: any undefined behaviour ends the run),
  the native core likewise; a child Python process, with the ASan runtime
  preloaded and Python's allocator sending everything to malloc (so a
  ctypes buffer overrun lands in a red zone), runs the contract and fuzz cases
  of every FMU and master runs through the core (tests/sanitizer_driver.py).
- ThreadSanitizer: the same with ``-fsanitize=thread``; two simulations at a
  time in threads through the native core, with runs that fail (so FMUs log)
  and the core's logger called from both threads.

The runtimes (libasan8, libubsan1, libtsan2) come with Debian's gcc-12
(dependencies of libgcc-12-dev), so nothing is installed for these tests;
``gcc -print-file-name`` finds them. A sanitized build is kept in the cache
(``$ARMCOSIM_CACHE/sanitized``) by the hash of its sources and flags.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import pytest

from models.registry import BLOCKS

pytestmark = pytest.mark.slow

HERE = Path(__file__).resolve().parent
FLAGS = {
    "address": ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1"],
    "thread": ["-fsanitize=thread", "-fno-omit-frame-pointer", "-g", "-O1"],
}
#: the generated model code is large: sanitized, but not optimized (fdi_model compiles in seconds, not minutes)
GENERATED = {kind: [f for f in flags if f != "-O1"] + ["-O0"] for kind, flags in FLAGS.items()}
RUNTIME = {"address": "libasan.so", "thread": "libtsan.so"}
SEQUENCES = 300


def runtime(kind) -> str:
    cc = os.environ.get("CC", "gcc")
    path = subprocess.run([cc, f"-print-file-name={RUNTIME[kind]}"], capture_output=True, text=True).stdout.strip()
    if not path or not Path(path).exists():
        pytest.fail(f"{RUNTIME[kind]} not found by {cc} -print-file-name: install Debian's gcc-12 "
                    "(libasan8, libubsan1 and libtsan2 come with it)")
    return path


def _cache() -> Path:
    from cosim.cache import cache_dir
    return cache_dir("sanitized")


def sanitized_fmu(src: Path, out_dir: Path, kind: str) -> Path:
    """``src`` with its binary rebuilt from its own sources/ under the sanitizer ``kind``."""
    from fmu.compiler import compile_shared_library
    with zipfile.ZipFile(src) as zf:
        names = zf.namelist()
        sources = {n: zf.read(n) for n in names if n.startswith("sources/")}
        binary = next(n for n in names if n.startswith(("binaries/linux64/", "binaries/x86_64-linux/")))  # FMI 2, 3
        digest = hashlib.sha256(repr(sorted(sources.items())).encode() + repr(FLAGS[kind]).encode()).hexdigest()[:20]
        lib = _cache() / kind / f"{digest}.so"
        if not lib.is_file():
            lib.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(prefix="armcosim-san-") as tmp:
                for n, data in sources.items():
                    (Path(tmp) / Path(n).name).write_bytes(data)
                built = Path(tmp) / "out" / "lib.so"
                built.parent.mkdir()
                compile_shared_library(Path(tmp), built, extra_flags=FLAGS[kind], generated_extra_flags=GENERATED[kind])
                shutil.copyfile(built, lib.with_suffix(f".{os.getpid()}.tmp"))
                lib.with_suffix(f".{os.getpid()}.tmp").replace(lib)
        target = out_dir / Path(src).name
        with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as zo:
            for info in zf.infolist():
                zo.writestr(info, lib.read_bytes() if info.filename == binary else zf.read(info))
    return target


def sanitized_core(kind: str) -> Path:
    from cosim.native import abi
    from cosim.native.build import SOURCE, compile_core
    digest = hashlib.sha256(SOURCE.read_bytes() + abi.c_header().encode() + repr(FLAGS[kind]).encode()).hexdigest()
    out = _cache() / kind / f"core-{digest[:20]}.so"
    if not out.is_file():
        out.parent.mkdir(parents=True, exist_ok=True)
        compile_core(out, extra_flags=FLAGS[kind])
    return out


def run_driver(kind, build_block, tiny_fmus, tmp_path, **extra):
    from tiny_systems import standin_build
    lib = runtime(kind)
    fmus_dir, tiny_dir = tmp_path / "fmus", tmp_path / "tiny"
    fmus_dir.mkdir()
    tiny_dir.mkdir()
    fmus = {name: str(sanitized_fmu(build_block(name), fmus_dir, kind)) for name in BLOCKS}
    tiny = {name: str(sanitized_fmu(path, tiny_dir, kind)) for name, path in tiny_fmus.items()}
    root = standin_build(tmp_path / "build", names=())
    (root / "fmus").mkdir(exist_ok=True)
    for name, path in fmus.items():
        shutil.copyfile(path, root / "fmus" / f"{name}.fmu")
    cfg = {"sanitizer": kind, "fmus": fmus, "tiny": tiny, "core": str(sanitized_core(kind)), "build": str(root),
           "tmp": str(tmp_path), **extra}
    (tmp_path / "cfg.json").write_text(json.dumps(cfg))
    stdout, report = run_sanitized(HERE / "sanitizer_driver.py", tmp_path / "cfg.json", lib, tmp_path)
    clean = [line for line in stdout.splitlines() if line.startswith("CLEAN ")]
    assert clean, report[-3000:]
    return clean[0]


def run_sanitized(script: Path, cfg: Path, preload: str, cwd: Path) -> tuple[str, str]:
    """Run ``script cfg`` in a child Python with the sanitizer runtime ``preload``.

    Asserts that it exited 0 and that no sanitizer reported anything; returns its
    stdout and the whole report (stdout + stderr).
    """
    env = {**os.environ, "LD_PRELOAD": preload, "PYTHONMALLOC": "malloc",
           "ASAN_OPTIONS": "detect_leaks=0:halt_on_error=1:exitcode=77",
           "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1:exitcode=78",
           "TSAN_OPTIONS": "halt_on_error=1:exitcode=66:report_signal_unsafe=0"}
    proc = subprocess.run([sys.executable, str(script), str(cfg)],
                          capture_output=True, text=True, env=env, cwd=cwd, timeout=1800)
    report = proc.stdout + proc.stderr
    assert proc.returncode == 0, report[-6000:]
    for marker in ("ERROR: AddressSanitizer", "runtime error:", "WARNING: ThreadSanitizer"):
        assert marker not in report, report[-6000:]
    return proc.stdout, report


def test_address_and_undefined_behaviour_sanitizers_run_clean(build_block, tiny_fmus, tmp_path):
    line = run_driver("address", build_block, tiny_fmus, tmp_path, sequences=SEQUENCES)
    print(line)


def test_thread_sanitizer_runs_two_simulations_in_threads_clean(build_block, tiny_fmus, tmp_path):
    line = run_driver("thread", build_block, tiny_fmus, tmp_path, rounds=3)
    print(line)


def test_the_sanitizers_would_see_a_fault(tmp_path):
    """The setup catches what it is meant to: an overrun of a caller's buffer in the wrapper."""
    lib = runtime("address")
    script = tmp_path / "overrun.py"
    script.write_text(
        "import ctypes\n"
        f"l = ctypes.CDLL({str(sanitized_core('address'))!r})\n"
        "out = (ctypes.c_size_t * 4)()\n"
        "l.cosim_abi_layout(out, 400)   # room for 4, asked to write up to 400\n")
    env = {**os.environ, "LD_PRELOAD": lib, "PYTHONMALLOC": "malloc", "ASAN_OPTIONS": "detect_leaks=0:exitcode=77"}
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 77 and "heap-buffer-overflow" in proc.stderr, proc.stderr[-2000:]


def test_thread_sanitizer_would_see_two_runs_sharing_a_log(tmp_path):
    """What a process-global log buffer did with threaded runs; each run's own log is clean above."""
    lib = runtime("thread")
    script = tmp_path / "shared_log.py"
    script.write_text(
        "import ctypes, threading\n"
        "from pathlib import Path\n"
        "import cosim.native.build as native\n"
        f"native._core = native.load_core(Path({str(sanitized_core('thread'))!r}))\n"
        "from cosim.slave import RunLog\n"
        "log = RunLog()\n"
        "f = log._core.cosim_logger\n"
        "f.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p]\n"
        "def work():\n"
        "    for _ in range(3000):\n"
        "        f(log.env, b'x', 3, b'logStatusError', b'one log for two runs')\n"
        "ts = [threading.Thread(target=work) for _ in range(2)]\n"
        "[t.start() for t in ts]\n"
        "[t.join() for t in ts]\n")
    env = {**os.environ, "LD_PRELOAD": lib, "TSAN_OPTIONS": "exitcode=66"}
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 66 and "ThreadSanitizer: data race" in proc.stderr, proc.stderr[-2000:]
