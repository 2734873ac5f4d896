"""Compile an FMU's sources into its platform binary with the system C compiler."""
from __future__ import annotations

import os
import shutil
import subprocess
from functools import lru_cache
from pathlib import Path

#: The wrapper is ours: every warning is an error.
WRAPPER_FLAGS = ["-std=c99", "-O2", "-fPIC", "-fvisibility=hidden", "-Wall", "-Wextra", "-Wpedantic", "-Werror",
                 "-Wformat=2", "-Wformat-nonliteral", "-Wformat-security"]
#: CasADi's generated code declares parameters it does not use.
GENERATED_FLAGS = ["-std=c99", "-O2", "-fPIC", "-fvisibility=hidden", "-Wall", "-Wextra", "-Werror",
                   "-Wno-unused-parameter", "-Wno-unused-variable", "-Wno-unused-function",
                   "-Wformat-nonliteral", "-Wformat-security"]
LINK_FLAGS = ["-shared", "-s", "-Wl,--build-id=none"]


class CompilerNotFoundError(RuntimeError):
    """No usable C compiler on PATH (or in $CC)."""


class CompileError(RuntimeError):
    """The C compiler rejected the sources; the message carries its output."""


def find_compiler() -> str:
    """Path of the C compiler: ``$CC`` if set, else ``cc`` or ``gcc`` on PATH.

    Raises
    ------
    CompilerNotFoundError
        With what to install, if none is found.
    """
    candidates = [os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc", "clang"]
    for name in candidates:
        path = shutil.which(name)
        if path:
            return path
    raise CompilerNotFoundError(
        f"no C compiler found (tried {', '.join(candidates)}); install gcc (e.g. apt-get install gcc) "
        "or set CC to a C compiler")


@lru_cache(maxsize=None)
def compiler_identity(cc: str) -> str:
    """The compiler's version line, part of the build cache key."""
    out = subprocess.run([cc, "--version"], capture_output=True, text=True)
    return (out.stdout or out.stderr).splitlines()[0] if (out.stdout or out.stderr) else cc


def _run(cmd: list[str], cwd: Path) -> None:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise CompileError(f"{' '.join(cmd)} failed in {cwd}:\n{proc.stderr.strip()}")


#: The FMI layers (one per version) over the shared block-facing core ``instance.c``.
LAYERS = ("fmi2Functions.c", "fmi3Functions.c")


def compile_shared_library(sources_dir: Path, output: Path, cc: str | None = None, extra_flags=(),
                           generated_extra_flags=None) -> Path:
    """Compile the FMI layer (``fmi2Functions.c`` or ``fmi3Functions.c``), ``instance.c`` and
    ``model_functions.c`` in ``sources_dir`` into the shared library ``output`` (only the layer's
    fmi2 or fmi3 symbols exported).

    ``extra_flags`` are added to every step (the sanitizer tests build with
    ``-fsanitize=...``; the library is then not stripped), and
    ``generated_extra_flags``, if given, replace them for the generated code.
    """
    cc = cc or find_compiler()
    extra = list(extra_flags)
    generated = extra if generated_extra_flags is None else list(generated_extra_flags)
    link = [f for f in LINK_FLAGS if not (extra and f == "-s")]
    layers = [name for name in LAYERS if (sources_dir / name).exists()]
    if len(layers) != 1:
        raise CompileError(f"{sources_dir} must hold exactly one of {', '.join(LAYERS)}, holds "
                           f"{', '.join(layers) or 'none'}")
    build = output.parent / ".obj"
    build.mkdir(parents=True, exist_ok=True)
    for name in ("instance.c", "model_functions.c"):
        if not (sources_dir / name).exists():
            raise CompileError(f"missing source {sources_dir / name}")
    wrapper = [layers[0], "instance.c"]
    objects = []
    # Relative file names keep absolute paths out of the binary (reproducibility).
    for name in wrapper + ["model_functions.c"]:
        obj = str(build / (Path(name).stem + ".o"))
        flags = [*WRAPPER_FLAGS, *extra] if name in wrapper else [*GENERATED_FLAGS, *generated]
        _run([cc, *flags, "-I.", "-c", name, "-o", obj], sources_dir)
        objects.append(obj)
    _run([cc, *link, *extra, "-o", str(output), *objects, "-lm"], sources_dir)
    shutil.rmtree(build, ignore_errors=True)
    return output
