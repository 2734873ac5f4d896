"""Opening an FMU file: unpack it once and read its modelDescription.xml.

Only what the master needs is read: co-simulation interface, variables
(name, value reference, type, causality, variability, start, unit) and the
ModelStructure's output dependencies (direct feedthrough).

FMI 2.0 rule applied for dependencies: an ``<Unknown>`` without a
``dependencies`` attribute depends on *all* inputs; ``dependencies=""``
means none.
"""

from __future__ import annotations

import platform
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from .cache import unpack_archive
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


def binary_path(unpacked: Path, md: ModelDescription) -> Path:
    """Shared library of the co-simulation interface for this platform."""
    ext = {"Linux": ".so", "Darwin": ".dylib", "Windows": ".dll"}.get(platform.system(), ".so")
    return unpacked / "binaries" / _platform_dir() / f"{md.model_identifier}{ext}"


def parse_model_description(data: bytes, origin: str) -> ModelDescription:
    """Parse modelDescription.xml content (FMI 2.0 co-simulation)."""
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise BadFileError(f"{origin}: modelDescription.xml is not valid XML ({exc})") from None
    version = root.get("fmiVersion", "")
    if version != "2.0":
        raise BadFileError(f"{origin}: fmiVersion {version!r} is not supported (FMI 2.0 co-simulation only)")
    cs = root.find("CoSimulation")
    if cs is None:
        raise BadFileError(f"{origin}: the FMU has no CoSimulation interface (model exchange only)")
    variables = []
    mv = root.find("ModelVariables")
    for i, sv in enumerate([] if mv is None else mv.findall("ScalarVariable"), 1):
        typ = next((c for c in sv if c.tag in TYPES), None)
        if typ is None:
            raise BadFileError(f"{origin}: variable {sv.get('name')!r} has no type element")
        start = typ.get("start")
        if start is not None:
            try:
                if typ.tag == "Real":
                    start = float(start)
                elif typ.tag in ("Integer", "Enumeration"):
                    start = int(start)
                elif typ.tag == "Boolean":
                    start = start in ("true", "1")
            except ValueError:
                raise BadFileError(f"{origin}: variable {sv.get('name')!r}: bad start {start!r}") from None
        try:
            vr = int(sv.get("valueReference"))
        except (TypeError, ValueError):
            raise BadFileError(f"{origin}: variable {sv.get('name')!r} has no valid valueReference") from None
        variables.append(ScalarVariable(
            name=sv.get("name"), vr=vr, type="Integer" if typ.tag == "Enumeration" else typ.tag,
            causality=sv.get("causality", "local"), variability=sv.get("variability", "continuous"),
            start=start, unit=typ.get("unit"), description=sv.get("description", ""), index=i))
    default = root.find("DefaultExperiment")
    md = ModelDescription(
        fmi_version=version, model_name=root.get("modelName", ""), guid=root.get("guid", ""),
        model_identifier=cs.get("modelIdentifier", ""), variables=variables,
        can_get_set_state=cs.get("canGetAndSetFMUstate") == "true",
        default_step=float(default.get("stepSize")) if default is not None and default.get("stepSize") else None)
    by_index = {v.index: v for v in variables}
    inputs = [v.name for v in variables if v.causality == "input"]
    outs = root.find("ModelStructure/Outputs")
    listed = set()
    for u in [] if outs is None else outs.findall("Unknown"):
        try:
            var = by_index[int(u.get("index"))]
        except (TypeError, ValueError, KeyError):
            raise BadFileError(f"{origin}: ModelStructure/Outputs has a bad index {u.get('index')!r}") from None
        listed.add(var.name)
        deps = u.get("dependencies")
        if deps is None:
            md.feedthrough[var.name] = list(inputs)
        else:
            names = []
            for d in deps.split():
                dv = by_index.get(int(d))
                if dv is not None and dv.causality == "input":
                    names.append(dv.name)
            md.feedthrough[var.name] = names
    for v in variables:  # outputs not listed: conservative, all inputs
        if v.causality == "output" and v.name not in listed:
            md.feedthrough[v.name] = list(inputs)
    return md


def read_fmu(path) -> tuple[ModelDescription, Path]:
    """Unpack an FMU and parse its model description.

    Returns
    -------
    (ModelDescription, pathlib.Path)
        The description and the unpacked directory.
    """
    unpacked = unpack_fmu(path)
    md = parse_model_description((unpacked / "modelDescription.xml").read_bytes(), str(path))
    if not binary_path(unpacked, md).is_file():
        raise BadFileError(
            f"{path}: no binary for this platform "
            f"(expected binaries/{_platform_dir()}/{md.model_identifier}.so)")
    return md, unpacked
