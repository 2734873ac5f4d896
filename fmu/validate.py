"""Check an FMU file (FMI 2.0 or 3.0): readable archive, schema-valid model
description (fmpy's validator), and for every interface it declares a plain
modelIdentifier and a binary for this platform that can be loaded (ELF
headers, every segment inside the file, the fmi2 or fmi3 functions the
interface needs: see :mod:`cosim.binary`)."""
from __future__ import annotations

import re
import tempfile
import zipfile
from pathlib import Path

from cosim import binary
from cosim.cache import MAX_UNPACKED_BYTES

_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

#: Functions FMI 3.0 requires of every FMU, then of a co-simulation and a model-exchange one.
COMMON3 = ("fmi3GetVersion", "fmi3SetDebugLogging", "fmi3FreeInstance", "fmi3EnterInitializationMode",
           "fmi3ExitInitializationMode", "fmi3EnterEventMode", "fmi3Terminate", "fmi3Reset", "fmi3GetFloat32",
           "fmi3GetFloat64", "fmi3GetInt8", "fmi3GetUInt8", "fmi3GetInt16", "fmi3GetUInt16", "fmi3GetInt32",
           "fmi3GetUInt32", "fmi3GetInt64", "fmi3GetUInt64", "fmi3GetBoolean", "fmi3GetString", "fmi3GetBinary",
           "fmi3GetClock", "fmi3SetFloat32", "fmi3SetFloat64", "fmi3SetInt8", "fmi3SetUInt8", "fmi3SetInt16",
           "fmi3SetUInt16", "fmi3SetInt32", "fmi3SetUInt32", "fmi3SetInt64", "fmi3SetUInt64", "fmi3SetBoolean",
           "fmi3SetString", "fmi3SetBinary", "fmi3SetClock", "fmi3GetNumberOfVariableDependencies",
           "fmi3GetVariableDependencies", "fmi3GetFMUState", "fmi3SetFMUState", "fmi3FreeFMUState",
           "fmi3SerializedFMUStateSize", "fmi3SerializeFMUState", "fmi3DeserializeFMUState",
           "fmi3GetDirectionalDerivative", "fmi3GetAdjointDerivative", "fmi3EnterConfigurationMode",
           "fmi3ExitConfigurationMode", "fmi3GetIntervalDecimal", "fmi3GetIntervalFraction", "fmi3GetShiftDecimal",
           "fmi3GetShiftFraction", "fmi3SetIntervalDecimal", "fmi3SetIntervalFraction", "fmi3SetShiftDecimal",
           "fmi3SetShiftFraction", "fmi3EvaluateDiscreteStates", "fmi3UpdateDiscreteStates")
CO_SIMULATION3 = ("fmi3InstantiateCoSimulation", "fmi3EnterStepMode", "fmi3GetOutputDerivatives", "fmi3DoStep")
MODEL_EXCHANGE3 = ("fmi3InstantiateModelExchange", "fmi3EnterContinuousTimeMode", "fmi3CompletedIntegratorStep",
                   "fmi3SetTime", "fmi3SetContinuousStates", "fmi3GetContinuousStateDerivatives",
                   "fmi3GetEventIndicators", "fmi3GetContinuousStates", "fmi3GetNominalsOfContinuousStates",
                   "fmi3GetNumberOfEventIndicators", "fmi3GetNumberOfContinuousStates")


def _archive_problems(path: Path) -> tuple[list[str], set[str]]:
    if path.is_dir():
        return [f"{path}: is a directory, not an FMU file"], set()
    if not zipfile.is_zipfile(path):
        return [f"{path}: not an FMU (not a zip archive)"], set()
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
            declared = sum(i.file_size for i in infos)
            if declared > MAX_UNPACKED_BYTES:
                return [f"{path}: members declare {declared} bytes unpacked, more than {MAX_UNPACKED_BYTES}"], set()
            bad = zf.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, NotImplementedError, RuntimeError) as err:
        return [f"{path}: corrupt archive ({err})"], set()
    if bad:
        return [f"{path}: corrupt archive member {bad} (bad CRC)"], set()
    names = {i.filename for i in infos}
    if "modelDescription.xml" not in names:
        return [f"{path}: no modelDescription.xml in the archive"], names
    return [], names


def _binary_problems(path: Path, md, names: set[str]) -> list[str]:
    from fmpy import platform, platform_tuple
    problems = []
    if md.fmiVersion.startswith("3"):
        platform, common = platform_tuple, COMMON3
        interfaces = [(md.coSimulation, CO_SIMULATION3), (md.modelExchange, MODEL_EXCHANGE3)]
    else:
        common = binary.COMMON
        interfaces = [(md.coSimulation, binary.CO_SIMULATION), (md.modelExchange, binary.MODEL_EXCHANGE)]
    for iface, functions in interfaces:
        if iface is None:
            continue
        ident = iface.modelIdentifier
        if not _IDENTIFIER.match(ident or ""):
            problems.append(f"{path}: modelIdentifier {ident!r} is not a plain identifier (letters, digits, _)")
            continue
        member = f"binaries/{platform}/{ident}.so"
        if member not in names:
            problems.append(f"{path}: no binary for platform {platform} ({member})")
            continue
        with zipfile.ZipFile(path) as zf, tempfile.TemporaryDirectory(prefix="armcosim-validate-") as tmp:
            lib = Path(tmp) / f"{ident}.so"
            lib.write_bytes(zf.read(member))
            for p in binary.problems(lib, common + functions):
                problems.append(f"{path}: binary {member} {p}")
    return sorted(set(problems), key=problems.index)


def validate(path: str | Path) -> list[str]:
    """Problems found in the FMU at ``path`` (empty list when it is clean).

    Never raises for a bad file: an unreadable, missing or corrupt FMU is
    reported as a problem naming the file.
    """
    path = Path(path)
    if not path.exists():
        return [f"{path}: no such file"]
    problems, names = _archive_problems(path)
    if problems:
        return problems
    from fmpy.validation import validate_fmu
    try:
        problems = [f"{path}: {p}" for p in validate_fmu(str(path))]
    except Exception as err:  # fmpy raises plain Exceptions for malformed XML
        return [f"{path}: invalid modelDescription.xml ({err})"]
    if not problems:
        from fmpy import read_model_description
        problems = _binary_problems(path, read_model_description(str(path)), names)
    return problems
