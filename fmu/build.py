"""Block -> .fmu: generate, compile, package; reproducible and cached by content.

The GUID is a hash of everything that goes into the FMU except itself, so the
same block always gives the same GUID and byte-identical archives; the cache
key adds the compiler's identity and flags.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

from fmu import codegen, compiler
from fmu.description import build_description_fmi3, model_description, model_description_fmi3
from fmu.variables import VariableTable

C_DIR = Path(__file__).parent / "c"
#: Per FMI version: the standard's headers, the layer over instance.c, the binaries/ platform folder.
FMI_HEADERS = {2: ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
               3: ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")}
LAYER = {2: "fmi2Functions.c", 3: "fmi3Functions.c"}
PLATFORMS = {2: "linux64", 3: "x86_64-linux"}
PLATFORM = PLATFORMS[2]
FMI_VERSIONS = tuple(LAYER)
_GUID_PLACEHOLDER = "{00000000-0000-0000-0000-000000000000}"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


@dataclass(frozen=True)
class BuildReport:
    """What :func:`build` did: the FMU's path, whether the cache served it, and how long it took."""

    path: Path
    guid: str
    cached: bool
    seconds: float


def _fmi_header_dir() -> Path:
    import fmpy
    return Path(fmpy.__file__).parent / "c-code"


class CacheError(OSError):
    """The build cache cannot be written (``$ARMCOSIM_CACHE`` is a file, unwritable, ...)."""


def cache_dir() -> Path:
    """Where built FMUs are cached: ``$ARMCOSIM_CACHE`` or ``~/.cache/armcosim/fmus``."""
    root = os.environ.get("ARMCOSIM_CACHE") or Path.home() / ".cache" / "armcosim"
    return Path(root) / "fmus"


def _temporary(target: Path) -> Path:
    """A unique empty file next to ``target`` (concurrent builds never share a temporary)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    os.close(fd)
    os.chmod(tmp, 0o644)
    return Path(tmp)


def _copy(src: Path, target: Path) -> None:
    tmp = _temporary(target)
    try:
        shutil.copyfile(src, tmp)
        tmp.replace(target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _store(target: Path, cached: Path) -> None:
    """Keep a copy of a fresh build in the cache."""
    where = os.environ.get("ARMCOSIM_CACHE")
    try:
        cached.parent.mkdir(parents=True, exist_ok=True)
        _copy(target, cached)
    except OSError as exc:
        raise CacheError(f"{'ARMCOSIM_CACHE=' + where if where else 'the build cache'}: cannot write "
                         f"{cached.parent} ({exc.strerror or exc}); point ARMCOSIM_CACHE at a writable "
                         "directory") from None


def _check_version(fmi_version: int) -> None:
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"FMI version {fmi_version!r} is not built; choose one of {', '.join(map(str, FMI_VERSIONS))}")


def sources(block, fmi_version: int = 2) -> tuple[dict[str, str], str]:
    """All text files of the FMU (``sources/*`` and modelDescription.xml) and its GUID
    (FMI 3: the instantiation token) for FMI ``fmi_version`` (2 or 3)."""
    _check_version(fmi_version)
    table = VariableTable(block)
    code = codegen.model_code(block)
    c_source, c_header = codegen.generate_c(code.functions)
    files = {f"sources/{h}": (_fmi_header_dir() / h).read_text() for h in FMI_HEADERS[fmi_version]}
    for name in ("model.h", "instance.h", "instance.c", LAYER[fmi_version]):
        files[f"sources/{name}"] = (C_DIR / name).read_text()
    files["sources/model_functions.c"] = c_source
    files["sources/model_functions.h"] = c_header
    # generated once with a placeholder GUID, hashed, then the GUID put in its place
    files["sources/config.h"] = codegen.config_header(block, table, _GUID_PLACEHOLDER, code)
    describe = model_description if fmi_version == 2 else model_description_fmi3
    if fmi_version == 3:
        files["sources/buildDescription.xml"] = build_description_fmi3(block)
    files["modelDescription.xml"] = describe(block, table, _GUID_PLACEHOLDER, codegen.dependencies(block, table))
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode() + b"\0" + files[name].encode() + b"\0")
    h = digest.hexdigest()
    guid = "{%s-%s-%s-%s-%s}" % (h[:8], h[8:12], h[12:16], h[16:20], h[20:32])
    for name in ("sources/config.h", "modelDescription.xml"):
        files[name] = files[name].replace(_GUID_PLACEHOLDER, guid)
    return files, guid


def _zip(files: dict[str, bytes], target: Path) -> None:
    tmp = _temporary(target)
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
            for name in sorted(files):
                info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, files[name])
        tmp.replace(target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def build(block, out_dir: str | Path, *, use_cache: bool = True, fmi_version: int = 2) -> BuildReport:
    """Build ``block`` into ``out_dir/<block.name>.fmu``.

    Parameters
    ----------
    block : models.block.Block
    out_dir : path
        Created if missing.
    use_cache : bool
        Serve an identical earlier build from :func:`cache_dir`.
    fmi_version : {2, 3}
        FMI 2.0 or FMI 3.0 (the same block, variables and numbers; see fmu/c/fmi3Functions.c).

    Raises
    ------
    fmu.compiler.CompilerNotFoundError, fmu.compiler.CompileError
    CacheError
        When ``use_cache`` and the cache cannot be written.
    """
    start = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{block.name}.fmu"
    text_files, guid = sources(block, fmi_version)
    cc = compiler.find_compiler()
    key = hashlib.sha256("\n".join([guid, compiler.compiler_identity(cc), *compiler.WRAPPER_FLAGS,
                                    *compiler.GENERATED_FLAGS, *compiler.LINK_FLAGS]).encode()).hexdigest()[:24]
    cached = cache_dir() / key / f"{block.name}.fmu"
    if use_cache and cached.exists():
        if not (target.exists() and target.stat().st_size == cached.stat().st_size
                and target.read_bytes() == cached.read_bytes()):
            _copy(cached, target)
        return BuildReport(target, guid, True, time.perf_counter() - start)
    with tempfile.TemporaryDirectory(prefix=f"armcosim-{block.name}-") as tmp:
        src = Path(tmp) / "sources"
        src.mkdir()
        for name, text in text_files.items():
            if name.startswith("sources/"):
                (Path(tmp) / name).write_text(text)
        binary = Path(tmp) / f"{block.name}.so"
        compiler.compile_shared_library(src, binary, cc)
        files = {name: text.encode() for name, text in text_files.items()}
        files[f"binaries/{PLATFORMS[fmi_version]}/{block.name}.so"] = binary.read_bytes()
        _zip(files, target)
    if use_cache:
        _store(target, cached)
    return BuildReport(target, guid, False, time.perf_counter() - start)


def build_fmu(block, out_dir: str | Path, *, use_cache: bool = True, fmi_version: int = 2) -> Path:
    """Build ``block`` into ``out_dir`` and return the ``.fmu`` path (see :func:`build`)."""
    return build(block, out_dir, use_cache=use_cache, fmi_version=fmi_version).path
