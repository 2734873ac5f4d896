"""Opening an FMU file: unpack it once and read its modelDescription.xml.

Only what the master needs is read: co-simulation interface, variables
(name, value reference, type, causality, variability, start, unit) and the
ModelStructure's output dependencies (direct feedthrough).

FMI 2.0 rule applied for dependencies: an ``<Unknown>`` without a
``dependencies`` attribute depends on *all* inputs; ``dependencies=""``
means none. FMI 3.0 descriptions are read into the same
:class:`ModelDescription` (``<Output valueReference dependencies>``, the same
rule): Float64, Int32 and Boolean scalars become Real, Integer and Boolean
variables; arrays and other types on the interface are refused by name.
"""

from __future__ import annotations

import math
import platform
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from . import binary
from .cache import display_name, unpack_archive
from .errors import BadFileError

TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")


@dataclass(frozen=True)
class ScalarVariable:
    """One variable of an FMU (FMI 2 ScalarVariable)."""

    name: str
    vr: int
    type: str
    causality: str
    variability: str
    start: object = None
    unit: str | None = None
    description: str = ""
    index: int = 0  # 1-based position in ModelVariables


@dataclass
class ModelDescription:
    """The parts of an FMU's modelDescription.xml the master uses."""

    fmi_version: str
    model_name: str
    guid: str
    model_identifier: str
    variables: list[ScalarVariable]
    can_get_set_state: bool = False
    default_step: float | None = None
    #: output name -> names of the inputs it depends on directly
    feedthrough: dict[str, list[str]] = field(default_factory=dict)

    def __post_init__(self):
        self.by_name = {v.name: v for v in self.variables}

    @property
    def inputs(self):
        return [v for v in self.variables if v.causality == "input"]

    @property
    def outputs(self):
        return [v for v in self.variables if v.causality == "output"]

    @property
    def parameters(self):
        return [v for v in self.variables if v.causality == "parameter"]


def unpack_fmu(path) -> Path:
    """Unpack ``path`` into a cache directory keyed by the file's content hash.

    Returns
    -------
    pathlib.Path
        Directory holding ``modelDescription.xml`` and ``binaries/``.
    """
    return unpack_archive(path, "fmu", "modelDescription.xml", "FMU")


def _platform_dir() -> str:
    machine = platform.machine().lower()
    bits = "64" if machine in ("x86_64", "amd64", "aarch64", "arm64") else "32"
    return {"Linux": "linux", "Darwin": "darwin", "Windows": "win"}.get(platform.system(), "linux") + bits


def _platform_tuple() -> str:
    """FMI 3's platform folder (``x86_64-linux``, ...)."""
    machine = {"amd64": "x86_64", "arm64": "aarch64"}.get(platform.machine().lower(), platform.machine().lower())
    return f"{machine}-" + {"Linux": "linux", "Darwin": "darwin", "Windows": "windows"}.get(platform.system(), "linux")


def binary_path(unpacked: Path, md: ModelDescription) -> Path:
    """Shared library of the co-simulation interface for this platform."""
    ext = {"Linux": ".so", "Darwin": ".dylib", "Windows": ".dll"}.get(platform.system(), ".so")
    folder = _platform_tuple() if md.fmi_version.startswith("3") else _platform_dir()
    return unpacked / "binaries" / folder / f"{md.model_identifier}{ext}"


#: FMI 2.0 value references are fmi2ValueReference (unsigned int).
_VR_MAX = 2**32 - 1
_INT_MIN, _INT_MAX = -2**31, 2**31 - 1
_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_CAUSALITIES = ("parameter", "calculatedParameter", "input", "output", "local", "independent")
_VARIABILITIES = ("constant", "fixed", "tunable", "discrete", "continuous")


def _int(text, origin, what, lo=None, hi=None) -> int:
    try:
        value = int(text)
    except (TypeError, ValueError):
        raise BadFileError(f"{origin}: {what} is {text!r}, not an integer") from None
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise BadFileError(f"{origin}: {what} is {value}, outside {lo}..{hi}")
    return value


def _start(typ, name, origin, kind=None):
    start = typ.get("start")
    if start is None:
        return None
    where = f"variable {name!r}: start"
    kind = kind or typ.tag
    if kind == "Real":
        try:
            return float(start)
        except ValueError:
            raise BadFileError(f"{origin}: {where} {start!r} is not a number") from None
    if kind in ("Integer", "Enumeration"):
        return _int(start, origin, where, _INT_MIN, _INT_MAX)
    if kind == "Boolean":
        if start not in ("true", "false", "1", "0"):
            raise BadFileError(f"{origin}: {where} {start!r} is not true or false")
        return start in ("true", "1")
    return start


def _step_size(root, origin):
    default = root.find("DefaultExperiment")
    text = default.get("stepSize") if default is not None else None
    if not text:
        return None
    try:
        step = float(text)
    except ValueError:
        raise BadFileError(f"{origin}: DefaultExperiment stepSize {text!r} is not a number") from None
    if not (math.isfinite(step) and step > 0):
        raise BadFileError(f"{origin}: DefaultExperiment stepSize {text!r} is not a positive finite number")
    return step


#: FMI 3 variable elements the master drives, as the FMI 2 types it handles them as.
FMI3_TYPES = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean", "String": "String"}
_FMI3_ELEMENTS = ("Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64",
                  "Boolean", "String", "Binary", "Enumeration", "Clock")


def _new_name(element, i, seen, origin) -> str:
    """The name of ModelVariables entry #i, checked: present and not used before."""
    name = element.get("name")
    if not name:
        raise BadFileError(f"{origin}: ModelVariables entry #{i} has no name")
    if name in seen:
        raise BadFileError(f"{origin}: variable name {name!r} is used twice")
    seen.add(name)
    return name


def _variables3(root, origin) -> list[ScalarVariable]:
    variables, seen = [], set()
    mv = root.find("ModelVariables")
    for i, v in enumerate([] if mv is None else [e for e in mv if e.tag in _FMI3_ELEMENTS], 1):
        name = _new_name(v, i, seen, origin)
        causality, variability = v.get("causality", "local"), v.get("variability", "continuous")
        interface = causality in ("input", "output", "parameter")
        if interface and v.find("Dimension") is not None:
            raise BadFileError(f"{origin}: variable {name!r} is an array; the master connects scalar variables "
                               "(FMI 3 arrays are not supported)")
        if interface and v.tag not in FMI3_TYPES:
            raise BadFileError(f"{origin}: variable {name!r} is {v.tag}; the master drives Float64, Int32 and "
                               "Boolean variables of an FMI 3 FMU")
        if v.get("valueReference") is None:
            raise BadFileError(f"{origin}: variable {name!r} has no valueReference")
        vr = _int(v.get("valueReference"), origin, f"variable {name!r}: valueReference", 0, _VR_MAX)
        kind = FMI3_TYPES.get(v.tag, v.tag)
        variables.append(ScalarVariable(
            name=name, vr=vr, type=kind, causality=causality, variability=variability,
            start=_start(v, name, origin, kind) if v.tag in FMI3_TYPES else None,
            unit=v.get("unit"), description=v.get("description", ""), index=i))
    return variables


def _variables(root, origin) -> list[ScalarVariable]:
    variables, seen = [], set()
    mv = root.find("ModelVariables")
    for i, sv in enumerate([] if mv is None else mv.findall("ScalarVariable"), 1):
        name = _new_name(sv, i, seen, origin)
        typ = next((c for c in sv if c.tag in TYPES), None)
        if typ is None:
            raise BadFileError(f"{origin}: variable {name!r} has no type element")
        causality, variability = sv.get("causality", "local"), sv.get("variability", "continuous")
        if causality not in _CAUSALITIES:
            raise BadFileError(f"{origin}: variable {name!r}: causality {causality!r} is not one of "
                               f"{', '.join(_CAUSALITIES)}")
        if variability not in _VARIABILITIES:
            raise BadFileError(f"{origin}: variable {name!r}: variability {variability!r} is not one of "
                               f"{', '.join(_VARIABILITIES)}")
        if sv.get("valueReference") is None:
            raise BadFileError(f"{origin}: variable {name!r} has no valueReference")
        vr = _int(sv.get("valueReference"), origin, f"variable {name!r}: valueReference", 0, _VR_MAX)
        variables.append(ScalarVariable(
            name=name, vr=vr, type="Integer" if typ.tag == "Enumeration" else typ.tag,
            causality=causality, variability=variability, start=_start(typ, name, origin),
            unit=typ.get("unit"), description=sv.get("description", ""), index=i))
    return variables


def parse_model_description(data: bytes, origin: str) -> ModelDescription:
    """Parse modelDescription.xml content (FMI 2.0 or 3.0 co-simulation).

    Raises
    ------
    cosim.errors.BadFileError
        Naming ``origin`` and the variable for anything malformed: bad XML,
        another FMI version, no co-simulation interface, a modelIdentifier
        that is not a plain identifier, bad or out-of-range numbers.
    """
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise BadFileError(f"{origin}: modelDescription.xml is not valid XML ({exc})") from None
    version = root.get("fmiVersion", "")
    fmi3 = version.startswith("3.")
    if version != "2.0" and not fmi3:
        raise BadFileError(f"{origin}: fmiVersion {version!r} is not supported (FMI 2.0 or 3.0 co-simulation)")
    if fmi3 and root.find("ModelVariables/ScalarVariable") is not None:
        raise BadFileError(f"{origin}: fmiVersion {version!r}, but ModelVariables holds FMI 2 ScalarVariable "
                           "elements (an FMI 2 description with the wrong fmiVersion?)")
    cs = root.find("CoSimulation")
    if cs is None:
        raise BadFileError(f"{origin}: the FMU has no CoSimulation interface (model exchange only)")
    ident = cs.get("modelIdentifier", "")
    if not _IDENTIFIER.match(ident):
        raise BadFileError(f"{origin}: modelIdentifier {ident!r} is not a plain identifier (letters, digits, _): "
                           "it names the binary inside the FMU")
    variables = (_variables3 if fmi3 else _variables)(root, origin)
    md = ModelDescription(
        fmi_version=version, model_name=root.get("modelName", ""),
        guid=root.get("instantiationToken" if fmi3 else "guid", ""), model_identifier=ident, variables=variables,
        can_get_set_state=cs.get("canGetAndSetFMUState" if fmi3 else "canGetAndSetFMUstate") == "true",
        default_step=_step_size(root, origin))
    inputs = [v.name for v in variables if v.causality == "input"]
    if fmi3:   # FMI 3 names variables by value reference
        by_index = {v.vr: v for v in variables}
        unknowns, where, key, lo, hi = (root.findall("ModelStructure/Output"), "ModelStructure/Output valueReference",
                                        "valueReference", 0, _VR_MAX)
    else:
        by_index = {v.index: v for v in variables}
        outs = root.find("ModelStructure/Outputs")
        unknowns, where, key, lo, hi = ([] if outs is None else outs.findall("Unknown"), "ModelStructure/Outputs index",
                                        "index", 1, len(variables))
    listed = set()
    for u in unknowns:
        index = _int(u.get(key), origin, where, lo, hi)
        var = by_index.get(index)
        if var is None:
            raise BadFileError(f"{origin}: ModelStructure lists an output with {key} {index}, which no variable has")
        listed.add(var.name)
        deps = u.get("dependencies")
        if deps is None:
            md.feedthrough[var.name] = list(inputs)
        else:
            names = []
            for d in deps.split():
                dv = by_index.get(_int(d, origin, f"ModelStructure dependency of {var.name!r}", lo, hi))
                if dv is not None and dv.causality == "input":
                    names.append(dv.name)
            md.feedthrough[var.name] = names
    for v in variables:  # outputs not listed: conservative, all inputs
        if v.causality == "output" and v.name not in listed:
            md.feedthrough[v.name] = list(inputs)
    return md


def read_fmu(path) -> tuple[ModelDescription, Path]:
    """Unpack an FMU, parse its model description and check its binary.

    The binary for this platform is checked before anything maps it (see
    :mod:`cosim.binary`): a truncated or garbage library is a
    :class:`~cosim.errors.BadFileError`, not a crash. Messages name the
    user's file (``system.ssp!resources/x.fmu`` for an FMU inside an SSP).

    Returns
    -------
    (ModelDescription, pathlib.Path)
        The description and the unpacked directory.
    """
    unpacked = unpack_fmu(path)
    origin = display_name(path)
    try:
        data = (unpacked / "modelDescription.xml").read_bytes()
    except OSError as exc:
        raise BadFileError(f"{origin}: cannot read modelDescription.xml ({exc.strerror or exc})") from None
    md = parse_model_description(data, origin)
    lib = binary_path(unpacked, md)
    member = lib.relative_to(unpacked).as_posix()
    if not lib.is_file():
        raise BadFileError(f"{origin}: no binary for this platform (expected {member})")
    from .slave import MASTER3
    bad = binary.problems(lib, MASTER3 if md.fmi_version.startswith("3") else binary.MASTER)
    if bad:
        raise BadFileError(f"{origin}: binary {member} {bad[0]}")
    return md, unpacked
