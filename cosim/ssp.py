"""SSP 1.0 system structure files: ``.ssd`` descriptions and ``.ssp`` archives.

This module only parses and writes files; it does not open FMUs. The result of
:func:`read_ssd` is a plain :class:`SystemDescription`; checking it against the
FMUs is :mod:`cosim.system`'s job.

Interpretation of the standard (and of libcosim's reading of it)
----------------------------------------------------------------
- Element prefixes are the conventional ``ssd:``, ``ssc:``, ``ssv:``: libcosim
  matches them literally, so the writer always uses them.
- Component step sizes use the OSP annotation libcosim understands:
  ``<ssc:Annotation type="com.opensimulationplatform"><osp:StepSizeHint value="0.01"/>``
  on the component, and ``<osp:Algorithm><osp:FixedStepAlgorithm baseStepSize=...>``
  in the ``ssd:DefaultExperiment`` annotations for the base step.
- A ``ssd:ParameterBinding`` either refers to an ``.ssv`` file (``source``,
  relative to the ``.ssd``) or holds it inline (``ssd:ParameterValues``).
  Bindings apply in document order, later ones win. A binding may name an
  *input*: that sets the input's start value (used while it is unconnected).
- A connection may carry ``<ssc:Annotation type="org.armcosim"><armcosim:BreakLoop/>``:
  the input then receives the source's value *just before* the communication
  point's exchange (its left limit: the output after the doStep that reached
  the point, under the inputs held over the previous interval), which breaks a
  direct-feedthrough loop the way a real sampled sensor does.
- Scenario metadata (one-line description, what the scenario sets) lives in the
  ``description`` attribute of ``ssd:SystemStructureDescription`` and in an
  ``org.armcosim`` annotation ``<armcosim:Sets>`` with one ``<armcosim:Item>``
  per setting.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from .cache import display_name, unpack_archive
from .errors import BadFileError, MissingFileError
from .outputs import atomic_output
from .ssv import SSV_NS, parse_ssv_bytes, read_file, xml_root

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
ARM_NS = "https://armcosim.invalid/SSP/annotations"
OSP_TYPE = "com.opensimulationplatform"
ARM_TYPE = "org.armcosim"

for _p, _u in (("ssd", SSD_NS), ("ssc", SSC_NS), ("ssv", SSV_NS), ("osp", OSP_NS), ("armcosim", ARM_NS)):
    ET.register_namespace(_p, _u)

FMU_MIME = "application/x-fmu-sharedlibrary"
#: Name of every ``ssv:ParameterSet`` in an exported archive. Ecos groups the
#: ``.ssv`` values of all components by set name and applies only the set named
#: in ``init(parameter_set=...)``: one shared name makes that one call apply
#: every component's bindings. libcosim ignores the name.
EXPORT_PARAMETER_SET = "parameters"
CONNECTOR_TYPES = ("Real", "Integer", "Boolean", "String")


def _d(tag):
    return f"{{{SSD_NS}}}{tag}"


def _c(tag):
    return f"{{{SSC_NS}}}{tag}"


def _o(tag):
    return f"{{{OSP_NS}}}{tag}"


def _a(tag):
    return f"{{{ARM_NS}}}{tag}"


@dataclass
class Connector:
    """A declared port of a component (``kind`` input/output/parameter/...)."""

    name: str
    kind: str
    type: str | None = None
    unit: str | None = None


@dataclass
class Binding:
    """One ``ssd:ParameterBinding``.

    Exactly one of ``source`` (URI as written) and ``values`` (inline set) is
    given; :func:`read_ssd` also fills ``values`` of a ``source`` binding when
    the file exists, and records ``path`` (the resolved location).
    """

    source: str | None = None
    values: dict | None = None
    path: Path | None = None
    name: str = "parameters"


@dataclass
class Component:
    """An ``ssd:Component`` (an FMU instance)."""

    name: str
    source: str
    connectors: list[Connector] = field(default_factory=list)
    bindings: list[Binding] = field(default_factory=list)
    step_size: float | None = None
    path: Path | None = None  # resolved FMU location (may not exist)


@dataclass
class Connection:
    """An ``ssd:Connection`` from ``start`` (an output) to ``end`` (an input)."""

    start_element: str
    start_connector: str
    end_element: str
    end_connector: str
    break_loop: bool = False
    factor: float | None = None
    offset: float | None = None

    @property
    def start(self) -> str:
        return f"{self.start_element}.{self.start_connector}"

    @property
    def end(self) -> str:
        return f"{self.end_element}.{self.end_connector}"


@dataclass
class SystemDescription:
    """Everything an ``.ssd`` file says, with file locations resolved.

    Attributes
    ----------
    origin : str
        Where it came from (for error messages).
    base : pathlib.Path
        Directory relative ``source`` URIs are resolved against.
    """

    name: str
    components: list[Component]
    connections: list[Connection]
    start_time: float = 0.0
    stop_time: float | None = None
    step_size: float | None = None
    description: str = ""
    sets: list[str] = field(default_factory=list)
    system_name: str | None = None
    origin: str = "<memory>"
    base: Path = field(default_factory=Path)

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)


# ---------------------------------------------------------------- reading


def _float_attr(el, key, origin, what, default=None):
    text = el.get(key)
    if text is None:
        return default
    try:
        return float(text)
    except ValueError:
        raise BadFileError(f"{origin}: {what}: {key}={text!r} is not a number") from None


def _annotations(el, tag_ns):
    ann = el.find(f"{{{tag_ns}}}Annotations")
    return [] if ann is None else ann.findall(_c("Annotation"))


def _resolve(base: Path, source: str) -> Path:
    if source.startswith("file:///"):
        source = source[7:]
    elif source.startswith("file:"):
        source = source[5:]
    p = Path(source)
    return p if p.is_absolute() else base / p


def parse_ssd_bytes(data: bytes, origin: str, base: Path, *, load_parameter_sets=True) -> SystemDescription:
    """Parse an ``.ssd`` document.

    Parameters
    ----------
    data : bytes
        File content.
    origin : str
        Name for error messages.
    base : pathlib.Path
        Directory that relative ``source`` URIs (FMUs, ``.ssv``) resolve against.
    load_parameter_sets : bool
        Read referenced ``.ssv`` files that exist (missing ones are left for
        :mod:`cosim.system` to report or to have made).

    Returns
    -------
    SystemDescription
    """
    root = xml_root(data, origin, _d("SystemStructureDescription"), "ssd:SystemStructureDescription", SSD_NS,
                    "system structure")
    system = root.find(_d("System"))
    if system is None:
        raise BadFileError(f"{origin}: no ssd:System element")
    desc = SystemDescription(
        name=root.get("name") or "system",
        components=[],
        connections=[],
        description=root.get("description") or system.get("description") or "",
        system_name=system.get("name"),
        origin=origin,
        base=base,
    )
    for ann in _annotations(root, SSD_NS):
        if ann.get("type") == ARM_TYPE:
            sets = ann.find(_a("Sets"))
            if sets is not None:
                desc.sets = [(i.text or "").strip() for i in sets.findall(_a("Item"))]
    exp = root.find(_d("DefaultExperiment"))
    if exp is not None:
        desc.start_time = _float_attr(exp, "startTime", origin, "DefaultExperiment", 0.0)
        desc.stop_time = _float_attr(exp, "stopTime", origin, "DefaultExperiment")
        for ann in _annotations(exp, SSD_NS):
            if ann.get("type") == OSP_TYPE:
                fs = ann.find(f"{_o('Algorithm')}/{_o('FixedStepAlgorithm')}")
                if fs is not None:
                    desc.step_size = _float_attr(fs, "baseStepSize", origin, "FixedStepAlgorithm")
    elements = system.find(_d("Elements"))
    for el in [] if elements is None else list(elements):
        if el.tag == _d("System"):
            raise BadFileError(f"{origin}: nested ssd:System {el.get('name')!r} is not supported")
        if el.tag != _d("Component"):
            continue
        name, source = el.get("name"), el.get("source")
        if not name or not source:
            raise BadFileError(f"{origin}: an ssd:Component lacks its name or source attribute")
        ctype = el.get("type", FMU_MIME)
        if ctype != FMU_MIME:
            raise BadFileError(f"{origin}: component {name!r}: type {ctype!r} is not supported (only {FMU_MIME})")
        comp = Component(name=name, source=source, path=_resolve(base, source))
        conns = el.find(_d("Connectors"))
        for cn in [] if conns is None else conns.findall(_d("Connector")):
            typ = unit = None
            for t in CONNECTOR_TYPES:
                te = cn.find(_c(t))
                if te is not None:
                    typ, unit = t, te.get("unit")
            comp.connectors.append(Connector(cn.get("name", ""), cn.get("kind", ""), typ, unit))
        pbs = el.find(_d("ParameterBindings"))
        for pb in [] if pbs is None else pbs.findall(_d("ParameterBinding")):
            if pb.get("prefix"):
                raise BadFileError(
                    f"{origin}: component {name!r}: ParameterBinding prefix is not supported"
                )
            src = pb.get("source")
            if src:
                b = Binding(source=src, path=_resolve(base, src))
                if load_parameter_sets and b.path.is_file():
                    b.values = parse_ssv_bytes(read_file(b.path, "parameter set"), display_name(b.path))
            else:
                pv = pb.find(f"{_d('ParameterValues')}/{{{SSV_NS}}}ParameterSet")
                if pv is None:
                    raise BadFileError(
                        f"{origin}: component {name!r}: ParameterBinding without source or inline ssv:ParameterSet"
                    )
                b = Binding(values=parse_ssv_bytes(ET.tostring(pv), f"{origin} (component {name})"),
                            name=pv.get("name", "parameters"))
            comp.bindings.append(b)
        for ann in _annotations(el, SSD_NS):
            if ann.get("type") == OSP_TYPE:
                hint = ann.find(_o("StepSizeHint"))
                if hint is not None:
                    comp.step_size = _float_attr(hint, "value", origin, f"component {name!r} StepSizeHint")
        desc.components.append(comp)
    connections = system.find(_d("Connections"))
    for i, cn in enumerate([] if connections is None else connections.findall(_d("Connection")), 1):
        keys = ("startElement", "startConnector", "endElement", "endConnector")
        vals = [cn.get(k) for k in keys]
        if vals[1] is None or vals[3] is None:
            raise BadFileError(f"{origin}: connection #{i} lacks startConnector or endConnector")
        if vals[0] is None or vals[2] is None:
            raise BadFileError(
                f"{origin}: connection #{i} ({vals[1]} -> {vals[3]}) connects to the system boundary; "
                "only component-to-component connections are supported"
            )
        c = Connection(*vals)
        lt = cn.find(_c("LinearTransformation"))
        if lt is not None:
            c.factor = _float_attr(lt, "factor", origin, f"connection {c.start} -> {c.end}", 1.0)
            c.offset = _float_attr(lt, "offset", origin, f"connection {c.start} -> {c.end}", 0.0)
        for ann in _annotations(cn, SSD_NS):
            if ann.get("type") == ARM_TYPE and ann.find(_a("BreakLoop")) is not None:
                c.break_loop = True
        desc.connections.append(c)
    return desc


def read_ssd(path, base: Path | None = None) -> SystemDescription:
    """Read an ``.ssd`` file.

    Parameters
    ----------
    path : str or os.PathLike
    base : pathlib.Path, optional
        Directory relative sources resolve against (default: the file's directory).
    """
    path = Path(path)
    data = read_file(path, "system structure file")
    return parse_ssd_bytes(data, str(path), base if base is not None else path.parent)


def extract_ssp(path) -> Path:
    """Unpack an ``.ssp`` archive into a content-addressed cache directory.

    Returns
    -------
    pathlib.Path
        The directory holding ``SystemStructure.ssd`` and its resources.
    """
    return unpack_archive(path, "ssp", "SystemStructure.ssd", "SSP archive",
                          not_zip="not a zip archive (an .ssp must be one)")


def read_ssp(path) -> SystemDescription:
    """Read an ``.ssp`` archive (``SystemStructure.ssd`` at its root); messages name ``path!member``."""
    d = extract_ssp(path)
    origin = f"{path}!SystemStructure.ssd"
    return parse_ssd_bytes(read_file(d / "SystemStructure.ssd", "system structure file"), origin, d)


# ---------------------------------------------------------------- writing


def _fmt(x: float) -> str:
    return repr(float(x))


def _ssv_element(values: dict, name: str):
    from .ssv import _element_for, _q

    root = ET.Element(_q("ParameterSet"), {"version": "1.0", "name": name})
    params = ET.SubElement(root, _q("Parameters"))
    for pname, value in values.items():
        tag, text = _element_for(pname, value)
        p = ET.SubElement(params, _q("Parameter"), {"name": pname})
        ET.SubElement(p, _q(tag), {"value": text})
    return root


def ssd_element(desc: SystemDescription, *, inline_parameters=False) -> ET.Element:
    """Build the XML tree of ``desc`` (see :func:`write_ssd`)."""
    attrs = {"version": "1.0", "name": desc.name}
    if desc.description:
        attrs["description"] = desc.description
    root = ET.Element(_d("SystemStructureDescription"), attrs)
    sysattrs = {"name": desc.system_name or desc.name}
    if desc.description:
        sysattrs["description"] = desc.description
    system = ET.SubElement(root, _d("System"), sysattrs)
    elements = ET.SubElement(system, _d("Elements"))
    for comp in desc.components:
        el = ET.SubElement(elements, _d("Component"), {"name": comp.name, "type": FMU_MIME, "source": comp.source})
        if comp.connectors:
            cs = ET.SubElement(el, _d("Connectors"))
            for cn in comp.connectors:
                ce = ET.SubElement(cs, _d("Connector"), {"name": cn.name, "kind": cn.kind})
                ET.SubElement(ce, _c(cn.type or "Real"), {"unit": cn.unit} if cn.unit else {})
        if comp.bindings:
            pbs = ET.SubElement(el, _d("ParameterBindings"))
            for b in comp.bindings:
                if b.source is not None and not inline_parameters:
                    ET.SubElement(pbs, _d("ParameterBinding"), {"source": b.source})
                else:
                    if b.values is None:
                        raise MissingFileError(f"parameter set {b.source} of component {comp.name!r} was not loaded")
                    pb = ET.SubElement(pbs, _d("ParameterBinding"))
                    pv = ET.SubElement(pb, _d("ParameterValues"))
                    pv.append(_ssv_element(b.values, b.name))
        if comp.step_size is not None:
            anns = ET.SubElement(el, _d("Annotations"))
            ann = ET.SubElement(anns, _c("Annotation"), {"type": OSP_TYPE})
            ET.SubElement(ann, _o("StepSizeHint"), {"value": _fmt(comp.step_size)})
    if desc.connections:
        conns = ET.SubElement(system, _d("Connections"))
        for c in desc.connections:
            ce = ET.SubElement(conns, _d("Connection"), {
                "startElement": c.start_element, "startConnector": c.start_connector,
                "endElement": c.end_element, "endConnector": c.end_connector})
            if c.factor is not None or c.offset is not None:
                ET.SubElement(ce, _c("LinearTransformation"), {
                    "factor": _fmt(1.0 if c.factor is None else c.factor),
                    "offset": _fmt(0.0 if c.offset is None else c.offset)})
            if c.break_loop:
                anns = ET.SubElement(ce, _d("Annotations"))
                ann = ET.SubElement(anns, _c("Annotation"), {"type": ARM_TYPE})
                ET.SubElement(ann, _a("BreakLoop"))
    exp_attrs = {"startTime": _fmt(desc.start_time)}
    if desc.stop_time is not None:
        exp_attrs["stopTime"] = _fmt(desc.stop_time)
    exp = ET.SubElement(root, _d("DefaultExperiment"), exp_attrs)
    if desc.step_size is not None:
        anns = ET.SubElement(exp, _d("Annotations"))
        ann = ET.SubElement(anns, _c("Annotation"), {"type": OSP_TYPE})
        alg = ET.SubElement(ann, _o("Algorithm"))
        ET.SubElement(alg, _o("FixedStepAlgorithm"), {"baseStepSize": _fmt(desc.step_size)})
    if desc.sets:
        anns = ET.SubElement(root, _d("Annotations"))
        ann = ET.SubElement(anns, _c("Annotation"), {"type": ARM_TYPE})
        sets = ET.SubElement(ann, _a("Sets"))
        for item in desc.sets:
            ET.SubElement(sets, _a("Item")).text = item
    ET.indent(root)
    return root


def ssd_bytes(desc: SystemDescription, *, inline_parameters=False) -> bytes:
    """Serialise ``desc`` as ``.ssd`` bytes (deterministic)."""
    root = ssd_element(desc, inline_parameters=inline_parameters)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def write_ssd(desc: SystemDescription, path, *, inline_parameters=False) -> Path:
    """Write ``desc`` as an ``.ssd`` file (sources written as given).

    Parameters
    ----------
    desc : SystemDescription
    path : str or os.PathLike
    inline_parameters : bool
        Write every parameter set inline instead of referring to ``.ssv`` files.
    """
    path = Path(path)
    data = ssd_bytes(desc, inline_parameters=inline_parameters)
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)
    return path


def write_ssp(desc: SystemDescription, path) -> Path:
    """Write a self-contained ``.ssp`` archive.

    Every FMU is copied to ``resources/<file name>``; every component's parameter
    bindings are merged into one ``resources/<component>.ssv`` (libcosim applies
    only the first binding of a component, so one set per component keeps the
    archive meaning the same in both tools), every set named
    :data:`EXPORT_PARAMETER_SET` (Ecos applies the sets of that name together:
    ``init(parameter_set="parameters")``). The archive's members have fixed
    timestamps, so the same inputs give the same bytes.

    Parameters
    ----------
    desc : SystemDescription
        With ``Component.path`` pointing at existing FMUs and bindings loaded.
    path : str or os.PathLike
        Destination ``.ssp`` file.
    """
    path = Path(path)
    members: dict[str, bytes] = {}
    comps = []
    for comp in desc.components:
        if comp.path is None or not Path(comp.path).is_file():
            raise MissingFileError(f"component {comp.name!r}: FMU {comp.path or comp.source} not found")
        fmu_name = f"resources/{Path(comp.path).name}"
        data = Path(comp.path).read_bytes()
        if fmu_name in members and members[fmu_name] != data:
            fmu_name = f"resources/{comp.name}_{Path(comp.path).name}"
        members[fmu_name] = data
        merged: dict = {}
        for b in comp.bindings:
            if b.values is None:
                raise MissingFileError(f"component {comp.name!r}: parameter set {b.path or b.source} not found")
            merged.update(b.values)
        bindings = []
        if merged:
            ssv_name = f"resources/{comp.name}.ssv"
            root = _ssv_element(merged, EXPORT_PARAMETER_SET)
            ET.indent(root)
            members[ssv_name] = ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"
            bindings = [Binding(source=ssv_name, values=merged, name=EXPORT_PARAMETER_SET)]
        comps.append(Component(comp.name, fmu_name, list(comp.connectors), bindings, comp.step_size))
    out = SystemDescription(
        name=desc.name, components=comps, connections=list(desc.connections),
        start_time=desc.start_time, stop_time=desc.stop_time, step_size=desc.step_size,
        description=desc.description, sets=list(desc.sets), system_name=desc.system_name)
    members = {"SystemStructure.ssd": ssd_bytes(out), **members}
    with atomic_output(path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, data)
    return path
