"""The loaded, checked system: components, connections, parameter bindings.

:func:`load_system` turns a :class:`cosim.ssp.SystemDescription` into a
:class:`LoadedSystem` in which every name is resolved to a
:class:`cosim.fmu_file.ScalarVariable` (hence a value reference) once. All
problems found are collected and raised together as one
:class:`cosim.errors.SystemStructureError`, one line each, naming the file,
component and variable and the closest existing names. No FMU is
instantiated here.

Missing artefacts
-----------------
A missing FMU or parameter set that lives under the build root
(:func:`cosim.locations.build_root`: ``$ARMCOSIM_BUILD``, else the checkout's
``build/``, else the per-user data directory's) as ``fmus/<name>.fmu`` or
``params/<name>.ssv`` is requested from the entry point ``ensure`` of group
``armcosim.artifacts`` with key ``"fmu:<name>"`` / ``"params:<name>"``. With
no provider installed the error says which command makes the file.
"""

from __future__ import annotations

import difflib
import math
import os
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

from .cache import CacheError, display_name
from .errors import BadFileError, CosimError, MissingFileError, SystemStructureError
from .fmu_file import ModelDescription, ScalarVariable, read_fmu
from .locations import build_root
from .ssp import Component, SystemDescription
from .ssv import parse_ssv_bytes, read_file

_SETTABLE = ("parameter", "input")


def closest(name: str, candidates, n: int = 3) -> str:
    """``" (closest: a, b)"`` or ``""`` when nothing is close."""
    cands = list(candidates)
    m = difflib.get_close_matches(name, cands, n=n, cutoff=0.5)
    return f" (closest: {', '.join(m)})" if m else ""


def _artifact_key(path: Path) -> str | None:
    try:
        rel = Path(os.path.abspath(path)).relative_to(os.path.abspath(build_root()))
    except ValueError:
        return None
    parts = rel.parts
    if len(parts) == 2 and parts[0] == "fmus" and parts[1].endswith(".fmu"):
        return f"fmu:{parts[1][:-4]}"
    if len(parts) == 2 and parts[0] == "params" and parts[1].endswith(".ssv"):
        return f"params:{parts[1][:-4]}"
    return None


def _maker_command(key: str) -> str:
    kind, name = key.split(":", 1)
    if kind == "fmu":
        return f"armcosim build {name}"
    return {"nn_theta": "armcosim train"}.get(name, "armcosim fit-fdi")


def ensure_artifact(path: Path) -> tuple[Path | None, str | None]:
    """Have an artefact under the build root made (or, for an FMU, brought up to date).

    Returns
    -------
    (path or None, problem or None)
    """
    key = _artifact_key(path)
    if key is None:
        return None, None
    eps = [ep for ep in metadata.entry_points(group="armcosim.artifacts") if ep.name == "ensure"]
    if not eps or os.environ.get("ARMCOSIM_NO_ENSURE"):
        return None, f"make it with `{_maker_command(key)}`"
    try:
        made = eps[0].load()(key)
    except Exception as exc:  # noqa: BLE001 - the provider's failure is reported, not raised
        return None, f"making it ({key}) failed: {exc}"
    made = Path(made) if made is not None else path
    return (made, None) if made.is_file() else (None, f"`ensure({key!r})` did not produce it")


@dataclass
class LoadedComponent:
    """A component with its FMU opened (not instantiated)."""

    name: str
    fmu: Path
    md: ModelDescription
    unpacked: Path
    step_size: float | None
    #: start values from parameter bindings, variable name -> value
    starts: dict = field(default_factory=dict)

    def variable(self, name: str) -> ScalarVariable:
        return self.md.by_name[name]


@dataclass
class LoadedConnection:
    src: int
    src_var: ScalarVariable
    dst: int
    dst_var: ScalarVariable
    factor: float | None = None
    offset: float | None = None
    break_loop: bool = False


@dataclass
class LoadedSystem:
    """A checked system; see the module docstring."""

    description: SystemDescription
    components: list[LoadedComponent]
    connections: list[LoadedConnection]
    #: component name -> slot whose contract it was checked against (cosim.contracts)
    slots: dict = field(default_factory=dict)

    @property
    def origin(self) -> str:
        return self.description.origin

    def index(self, name: str) -> int:
        for i, c in enumerate(self.components):
            if c.name == name:
                return i
        raise KeyError(name)

    def resolve(self, target: str, *, settable: bool = False) -> tuple[int, ScalarVariable]:
        """Resolve ``"component.variable"`` (raises with the closest names)."""
        comp_name, sep, var_name = target.partition(".")
        if not sep or not var_name:
            raise SystemStructureError(
                f"{self.origin}: {target!r} is not of the form COMPONENT.VARIABLE")
        names = [c.name for c in self.components]
        if comp_name not in names:
            raise SystemStructureError(
                f"{self.origin}: no component {comp_name!r}{closest(comp_name, names)}")
        ci = names.index(comp_name)
        md = self.components[ci].md
        if var_name not in md.by_name:
            raise SystemStructureError(
                f"{self.origin}: component {comp_name!r} has no variable {var_name!r}"
                f"{closest(var_name, md.by_name)}")
        var = md.by_name[var_name]
        if settable and (var.causality not in _SETTABLE or var.variability == "constant"):
            raise SystemStructureError(
                f"{self.origin}: {target} is {var.causality} ({var.variability}); "
                "only parameters and inputs can be set")
        return ci, var


def coerce(var: ScalarVariable, value, where: str):
    """Check and convert ``value`` for ``var``'s type (raises ValueError-based error)."""
    if var.type == "Real":
        if isinstance(value, (int, float)) and not isinstance(value, bool) or hasattr(value, "dtype"):
            if not math.isfinite(float(value)):  # the FMU would refuse it at instantiation
                raise SystemStructureError(f"{where}: {float(value)} is not a finite number for {var.name!r}")
            return float(value)
    elif var.type == "Integer":
        if isinstance(value, bool):
            pass
        elif (isinstance(value, int) or (hasattr(value, "dtype") and float(value).is_integer())
              or (isinstance(value, float) and value.is_integer())):
            if not -2**31 <= int(value) <= 2**31 - 1:  # an fmi2Integer is a C int
                raise SystemStructureError(f"{where}: {int(value)} is outside the range of an FMI Integer "
                                           f"(-2147483648..2147483647) for {var.name!r}")
            return int(value)
    elif var.type == "Boolean":
        if isinstance(value, bool) or (isinstance(value, int) and value in (0, 1)):
            return bool(value)
    raise SystemStructureError(
        f"{where}: value {value!r} ({type(value).__name__}) does not fit {var.type} variable {var.name!r}")


def parse_value(var: ScalarVariable, text: str, where: str):
    """Parse a command-line value for ``var`` by its FMI type."""
    t = text.strip()
    try:
        if var.type == "Real":
            return coerce(var, float(t), where)
        if var.type == "Integer":
            return coerce(var, int(t), where)
        if var.type == "Boolean":
            low = t.lower()
            if low in ("true", "1", "yes", "on"):
                return True
            if low in ("false", "0", "no", "off"):
                return False
            raise ValueError(t)
    except SystemStructureError:
        raise
    except ValueError:
        pass
    raise SystemStructureError(f"{where}: {text!r} is not a valid {var.type} for {var.name!r}")


def _open_component(desc: SystemDescription, comp: Component, problems: list[str]):
    path = Path(comp.path) if comp.path is not None else desc.base / comp.source
    is_managed_fmu = (_artifact_key(path) or "").startswith("fmu:")
    if not path.is_file() or is_managed_fmu:
        # FMUs under the build root are the provider's to keep current (a cache hit
        # when nothing changed), so an edited block never runs from a stale FMU.
        made, hint = ensure_artifact(path)
        if made is None and path.is_file() and hint and hint.startswith("make it with"):
            made = path   # no provider installed: use what is there
        if made is None:
            problems.append(f"{desc.origin}: component {comp.name!r}: FMU {display_name(path)} "
                            + ("could not be brought up to date" if path.is_file() else
                               "is a directory, not an FMU file" if path.is_dir() else "not found")
                            + (f"; {hint}" if hint else ""))
            return None
        path = made
    try:
        md, unpacked = read_fmu(path)
    except CacheError:   # not this FMU's fault: one line about the cache, not a problem per component
        raise
    except CosimError as exc:
        problems.append(f"{desc.origin}: component {comp.name!r}: invalid FMU: {exc}")
        return None
    return LoadedComponent(comp.name, path, md, unpacked, comp.step_size)


def _bind(desc, comp: Component, lc: LoadedComponent, problems):
    for b in comp.bindings:
        values, where = b.values, f"{desc.origin}: component {comp.name!r}"
        if values is None:
            path = b.path if b.path is not None else desc.base / (b.source or "")
            if not path.is_file():
                made, hint = ensure_artifact(path)
                if made is None:
                    problems.append(f"{where}: parameter set {display_name(path)} not found"
                                    + (f"; {hint}" if hint else ""))
                    continue
                path = made
            try:
                values = parse_ssv_bytes(read_file(path, "parameter set"), display_name(path))
            except (BadFileError, MissingFileError) as exc:
                problems.append(f"{where}: {exc}")
                continue
            b.values, b.path = values, path
            where = f"{display_name(path)} (bound to component {comp.name!r})"
        elif b.path is not None:
            where = f"{display_name(b.path)} (bound to component {comp.name!r})"
        if lc is None:
            continue
        unknown = [name for name in values if name not in lc.md.by_name]
        key = _artifact_key(b.path) if b.path is not None else None
        if unknown and key is not None and key.startswith("params:"):
            # a parameter set the tools made under the build root for an older version of the FMU
            shown = ", ".join(unknown[:3]) + (", ..." if len(unknown) > 3 else "")
            problems.append(f"{where}: made for another version of {lc.fmu.name}: {len(unknown)} of its "
                            f"names are not variables of the FMU ({shown}); remake it with "
                            f"`{_maker_command(key)}`")
            continue
        for name, value in values.items():
            var = lc.md.by_name.get(name)
            if var is None:
                problems.append(f"{where}: no variable {name!r}{closest(name, lc.md.by_name)}")
                continue
            if var.causality not in _SETTABLE or var.variability == "constant":
                problems.append(f"{where}: {name!r} is {var.causality} ({var.variability}) and cannot be set; "
                                "bind parameters and inputs only")
                continue
            try:
                lc.starts[name] = coerce(var, value, where)
            except SystemStructureError as exc:
                problems.append(str(exc))


def load_system(desc: SystemDescription, slots: dict | None = None) -> LoadedSystem:
    """Open every FMU of ``desc`` and check the whole system.

    Parameters
    ----------
    desc : cosim.ssp.SystemDescription
    slots : dict, optional
        Component name -> slot name: those components are also checked against
        the slot's contract (:func:`cosim.contracts.port_problems`).

    Raises
    ------
    cosim.errors.SystemStructureError
        Listing every problem found (missing or invalid FMUs and parameter
        sets, unknown components and variables, causality, type and unit
        mismatches, inputs driven twice, bad step sizes).
    """
    problems: list[str] = []
    comps: list[LoadedComponent | None] = []
    seen = set()
    for comp in desc.components:
        if comp.name in seen:
            problems.append(f"{desc.origin}: component name {comp.name!r} is used twice")
        seen.add(comp.name)
        if comp.step_size is not None and not comp.step_size > 0:
            problems.append(f"{desc.origin}: component {comp.name!r}: step size {comp.step_size} is not positive")
        lc = _open_component(desc, comp, problems)
        comps.append(lc)
        if lc is None:
            _bind(desc, comp, None, problems)  # still report missing or bad parameter sets
            continue
        if slots and comp.name in slots:
            from .contracts import port_problems, slot

            problems += port_problems(slot(slots[comp.name]), lc.md,
                                      f"{desc.origin}: component {comp.name!r} ({lc.fmu.name})")
        for cn in comp.connectors:
            var = lc.md.by_name.get(cn.name)
            if var is None:
                problems.append(f"{desc.origin}: component {comp.name!r}: connector {cn.name!r} is not a "
                                f"variable of {lc.fmu.name}{closest(cn.name, lc.md.by_name)}")
                continue
            if cn.kind in ("input", "output", "parameter") and cn.kind != var.causality:
                problems.append(f"{desc.origin}: component {comp.name!r}: connector {cn.name!r} is declared "
                                f"{cn.kind} but the FMU says {var.causality}")
            if cn.type and cn.type != var.type:
                problems.append(f"{desc.origin}: component {comp.name!r}: connector {cn.name!r} is declared "
                                f"{cn.type} but the FMU says {var.type}")
        _bind(desc, comp, lc, problems)
    names = [c.name for c in desc.components]
    conns: list[LoadedConnection] = []
    driven: dict[tuple, str] = {}
    for c in desc.connections:
        label = f"{desc.origin}: connection {c.start} -> {c.end}"
        ends = []
        for el, var_name, role in ((c.start_element, c.start_connector, "start"),
                                   (c.end_element, c.end_connector, "end")):
            if el not in names:
                problems.append(f"{label}: no component {el!r}{closest(el, names)}")
                ends.append(None)
                continue
            lc = comps[names.index(el)]
            if lc is None:
                ends.append(None)
                continue
            var = lc.md.by_name.get(var_name)
            if var is None:
                problems.append(f"{label}: component {el!r} has no variable {var_name!r}"
                                f"{closest(var_name, lc.md.by_name)}")
                ends.append(None)
                continue
            ends.append((names.index(el), var))
        if None in ends:
            continue
        (si, sv), (di, dv) = ends
        bad = False
        if sv.causality != "output":
            problems.append(f"{label}: start {c.start} is {sv.causality}, not an output")
            bad = True
        if dv.causality == "output":
            problems.append(f"{label}: end {c.end} is an output (output-to-output connection); "
                            "a connection must end at an input")
            bad = True
        elif dv.causality != "input":
            problems.append(f"{label}: end {c.end} is {dv.causality}, not an input")
            bad = True
        if sv.type != dv.type:
            problems.append(f"{label}: type mismatch ({sv.type} -> {dv.type})")
            bad = True
        if sv.unit and dv.unit and sv.unit != dv.unit and c.factor is None:
            problems.append(f"{label}: unit mismatch ({sv.unit} -> {dv.unit})")
            bad = True
        key = (di, dv.name)
        if key in driven:
            problems.append(f"{label}: input {c.end} is already driven by {driven[key]}")
            bad = True
        driven.setdefault(key, c.start)
        if not bad:
            conns.append(LoadedConnection(si, sv, di, dv, c.factor, c.offset, c.break_loop))
    if problems:
        n = len(problems)
        raise SystemStructureError(
            f"{desc.origin}: {n} problem{'s' if n > 1 else ''}:\n  " + "\n  ".join(problems))
    return LoadedSystem(desc, comps, conns, dict(slots or {}))  # type: ignore[arg-type]


__all__ = ["LoadedSystem", "LoadedComponent", "LoadedConnection", "load_system", "build_root",
           "ensure_artifact", "closest", "coerce", "parse_value"]
