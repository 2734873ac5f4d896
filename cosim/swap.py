"""Replacing one component's FMU in a loaded system (``System.use``, ``armcosim run --use``).

:func:`swap_component` returns a new :class:`cosim.system.LoadedSystem` in which
component ``name`` runs ``fmu`` instead, plus one note per thing that changed
meaning on the way:

- **parameter bindings**: every value the system bound to the component (from
  inline sets or ``.ssv`` files, later bindings winning, as loaded) is
  re-bound if the new FMU has a settable variable of that name; the others are
  listed, one line per parameter (arrays folded: ``mean[1..6]``), and the FMU
  runs with its own start values for them;
- **connections**: a connection into an *optional* input of the component's
  slot (:mod:`cosim.contracts`) that the new FMU lacks is dropped, with a
  note (a threshold detector without the torque inputs in ``fdi_model``);
  everything else the system connects must exist, and the load-time checks
  report what does not, together with the slot's contract.

The component keeps its name, step size and place in the system.
"""

from __future__ import annotations

import copy
from pathlib import Path

from .contracts import SLOT_NAMES, fold_names, slot
from .errors import CosimError, SystemStructureError
from .fmu_file import read_fmu
from .ssp import Binding
from .system import LoadedSystem, closest, load_system

_SETTABLE = ("parameter", "input")


def swap_component(loaded: LoadedSystem, name: str, fmu) -> tuple[LoadedSystem, list[str]]:
    """Load ``loaded``'s system again with component ``name`` running ``fmu``.

    Parameters
    ----------
    loaded : cosim.system.LoadedSystem
    name : str
        Component name (``controller``, ``fdi``, ...).
    fmu : str or os.PathLike
        The replacement FMU.

    Returns
    -------
    (LoadedSystem, list of str)
        The checked system and the notes (see the module docstring).

    Raises
    ------
    cosim.errors.SystemStructureError
        Unknown component, or the new FMU cannot take the component's place
        (every problem listed, with the slot's contract where there is one).
    cosim.errors.BadFileError, cosim.errors.MissingFileError
        ``fmu`` is not a readable FMI 2 or FMI 3 co-simulation FMU.
    """
    names = [c.name for c in loaded.components]
    if name not in names:
        raise SystemStructureError(f"{loaded.origin}: --use {name}=...: no component {name!r}"
                                   f"{closest(name, names)}; components: {', '.join(names)}")
    path = Path(fmu).expanduser().resolve()
    try:
        md, _ = read_fmu(path)
    except CosimError as exc:
        raise type(exc)(f"--use {name}={fmu}: {exc}") from None
    old = loaded.components[loaded.index(name)]
    contract = slot(name) if name in SLOT_NAMES else None
    desc = copy.deepcopy(loaded.description)
    comp = desc.component(name)
    comp.path, comp.source, comp.connectors = path, str(path), []
    notes = []

    kept, lost = {}, []
    for var, value in old.starts.items():
        v = md.by_name.get(var)
        if v is not None and v.causality in _SETTABLE and v.variability != "constant":
            kept[var] = value
        else:
            lost.append(var)
    comp.bindings = [Binding(values=kept, name=name)] if kept else []
    for group in fold_names(lost):
        notes.append(f"{name}: {path.name} has no parameter {group}: the system's binding is not applied "
                     "(the FMU keeps its own value)")

    conns = []
    for c in desc.connections:
        if c.end_element == name and c.end_connector not in md.by_name:
            port = contract.port(c.end_connector) if contract else None
            if port is not None and port.causality == "input" and not port.required:
                notes.append(f"{name}: {path.name} has no input {c.end_connector!r}: connection {c.start} -> "
                             f"{c.end} dropped (optional in the {contract.name} slot)")
                continue
        conns.append(c)
    desc.connections = conns
    slots = dict(loaded.slots)
    if contract is not None:
        slots[name] = contract.name
    return load_system(desc, slots=slots), notes


__all__ = ["swap_component"]
