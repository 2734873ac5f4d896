"""SI unit strings -> FMI 2 ``<BaseUnit>`` exponents."""
from __future__ import annotations

import re

BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
#: Derived units in terms of base exponents.
DERIVED = {"N": {"kg": 1, "m": 1, "s": -2}, "J": {"kg": 1, "m": 2, "s": -2}, "W": {"kg": 1, "m": 2, "s": -3},
           "Hz": {"s": -1}}
_FACTOR = re.compile(r"^([A-Za-z]+)(-?\d+)?$")


class UnitError(ValueError):
    """A unit string that cannot be expressed in SI base units."""


def base_exponents(unit: str) -> dict[str, int]:
    """Exponents of SI base units for strings like ``"rad/s2"``, ``"N.m"``, ``"1"``.

    Raises
    ------
    UnitError
        If a factor is neither a base nor a known derived unit.
    """
    exps: dict[str, int] = {}
    if unit in ("", "1"):
        return exps
    parts = unit.split("/")
    if len(parts) > 2:
        raise UnitError(f"unit {unit!r}: at most one '/' allowed")
    for sign, part in zip((1, -1), parts):
        if part == "1":
            continue
        for factor in part.split("."):
            m = _FACTOR.match(factor)
            if not m:
                raise UnitError(f"unit {unit!r}: cannot read factor {factor!r}")
            name, power = m.group(1), int(m.group(2) or 1)
            if name in BASE:
                contrib = {name: 1}
            elif name in DERIVED:
                contrib = DERIVED[name]
            else:
                raise UnitError(f"unit {unit!r}: unknown unit {name!r} (known: {', '.join(BASE + tuple(DERIVED))})")
            for b, e in contrib.items():
                exps[b] = exps.get(b, 0) + sign * power * e
    return {b: e for b, e in exps.items() if e}
