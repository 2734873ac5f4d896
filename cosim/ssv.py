"""SSP 1.0 parameter sets (``.ssv`` files).

A parameter set holds bare variable names (``"theta0[1]"``, ``"fault[2].size"``)
with a typed value.  Which component it applies to is decided by the scenario
(an ``ssd:ParameterBinding`` on that component), never by the file itself.

Python type -> SSV element: ``bool`` -> ``ssv:Boolean``, ``int`` ->
``ssv:Integer``, ``float`` -> ``ssv:Real``.  Reals are written with ``repr``
(shortest round-trip form), so ``read_ssv(write_ssv(p, d)) == d`` exactly.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .cache import read_bounded
from .errors import BadFileError
from .outputs import atomic_output

SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"

ET.register_namespace("ssv", SSV_NS)
ET.register_namespace("ssc", SSC_NS)

_TYPES = ("Real", "Integer", "Boolean")


def _q(tag: str) -> str:
    return f"{{{SSV_NS}}}{tag}"


#: Largest XML file (.ssd, .ssv) read, bytes.
MAX_XML_BYTES = 256 << 20


def read_file(path: Path, what: str) -> bytes:
    """The bytes of the XML file ``path`` (at most :data:`MAX_XML_BYTES`), see :func:`cosim.cache.read_bounded`."""
    return read_bounded(path, what, MAX_XML_BYTES)


def xml_root(data: bytes, origin: str, tag: str, label: str, namespace: str, what: str):
    """Parse ``data`` and check its root element is ``tag``.

    Raises
    ------
    cosim.errors.BadFileError
        Naming ``origin`` when the XML is malformed or the root is another element.
    """
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise BadFileError(f"{origin}: not a valid XML {what} ({exc})") from None
    if root.tag != tag:
        raise BadFileError(f"{origin}: root element is {root.tag!r}, expected {label} in namespace {namespace}")
    return root


def _element_for(name: str, value) -> tuple[str, str]:
    """Return (type tag, text) for one value, by Python type."""
    if isinstance(value, (bool, np.bool_)):
        return "Boolean", "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return "Integer", str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"parameter {name!r}: value {v} is not finite; SSV Reals must be finite")
        return "Real", repr(v)
    raise TypeError(
        f"parameter {name!r}: unsupported type {type(value).__name__} "
        "(use float, int or bool)"
    )


def write_ssv(path, values: dict, name: str = "parameters") -> Path:
    """Write an SSP 1.0 ParameterSet.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file; parent directories are created.
    values : dict of str to float, int or bool
        Bare variable name -> value. The element type follows the Python type.
    name : str, optional
        The ParameterSet's ``name`` attribute.

    Returns
    -------
    pathlib.Path
        The written path.
    """
    path = Path(path)
    root = ET.Element(_q("ParameterSet"), {"version": "1.0", "name": name})
    params = ET.SubElement(root, _q("Parameters"))
    for pname, value in values.items():
        tag, text = _element_for(pname, value)
        p = ET.SubElement(params, _q("Parameter"), {"name": str(pname)})
        ET.SubElement(p, _q(tag), {"value": text})
    ET.indent(root)
    data = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    with atomic_output(path) as tmp:   # a unique temporary name, renamed: readers never see half a file
        tmp.write_bytes(data + b"\n")
    return path


def parse_ssv_bytes(data: bytes, origin: str) -> dict:
    """Parse the content of an ``.ssv`` file.

    Parameters
    ----------
    data : bytes
        File content.
    origin : str
        Name used in error messages (file path, or ``archive.ssp!resources/x.ssv``).

    Returns
    -------
    dict
        Name -> float / int / bool, in file order.
    """
    root = xml_root(data, origin, _q("ParameterSet"), "ssv:ParameterSet", SSV_NS, "parameter set")
    params = root.find(_q("Parameters"))
    out: dict = {}
    if params is None:
        return out
    for i, p in enumerate(params.findall(_q("Parameter")), start=1):
        pname = p.get("name")
        if not pname:
            raise BadFileError(f"{origin}: Parameter #{i} has no name attribute")
        typed = [c for c in p if c.tag in {_q(t) for t in _TYPES}]
        if len(typed) != 1:
            raise BadFileError(
                f"{origin}: parameter {pname!r} must have exactly one of "
                f"ssv:Real, ssv:Integer, ssv:Boolean"
            )
        el = typed[0]
        kind = el.tag.split("}", 1)[1]
        text = el.get("value")
        if text is None:
            raise BadFileError(f"{origin}: parameter {pname!r} ({kind}) has no value attribute")
        try:
            if kind == "Real":
                value = float(text)
            elif kind == "Integer":
                value = int(text)
            else:
                t = text.strip().lower()
                if t not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                value = t in ("true", "1")
        except ValueError:
            raise BadFileError(
                f"{origin}: parameter {pname!r}: {text!r} is not a valid {kind}"
            ) from None
        if pname in out:
            raise BadFileError(f"{origin}: parameter {pname!r} appears twice")
        out[pname] = value
    return out


def read_ssv(path) -> dict:
    """Read an SSP 1.0 ParameterSet.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.ssv`` file.

    Returns
    -------
    dict
        Bare variable name -> float / int / bool, in file order.

    Raises
    ------
    cosim.errors.MissingFileError
        The file does not exist (a ``FileNotFoundError``).
    cosim.errors.BadFileError
        The file is not a valid parameter set (a ``ValueError``); the message
        names the file and the offending parameter.
    """
    path = Path(path)
    return parse_ssv_bytes(read_file(path, "parameter set"), str(path))
