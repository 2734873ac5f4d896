"""Check an FMU file: readable archive, schema-valid model description (fmpy's
validator), and a binary for this platform."""
from __future__ import annotations

import zipfile
from pathlib import Path


def validate(path: str | Path) -> list[str]:
    """Problems found in the FMU at ``path`` (empty list when it is clean).

    Never raises for a bad file: an unreadable, missing or corrupt FMU is
    reported as a problem naming the file.
    """
    path = Path(path)
    if not path.exists():
        return [f"{path}: no such file"]
    if not zipfile.is_zipfile(path):
        return [f"{path}: not an FMU (not a zip archive)"]
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            bad = zf.testzip()
    except (zipfile.BadZipFile, OSError) as err:
        return [f"{path}: corrupt archive ({err})"]
    if bad:
        return [f"{path}: corrupt archive member {bad}"]
    if "modelDescription.xml" not in names:
        return [f"{path}: no modelDescription.xml in the archive"]
    from fmpy.validation import validate_fmu
    try:
        problems = [f"{path}: {p}" for p in validate_fmu(str(path))]
    except Exception as err:  # fmpy raises plain Exceptions for malformed XML
        return [f"{path}: invalid modelDescription.xml ({err})"]
    if not problems:
        from fmpy import platform, read_model_description
        md = read_model_description(str(path))
        ids = {i.modelIdentifier for i in (md.coSimulation, md.modelExchange) if i is not None}
        for ident in ids:
            if not any(n.startswith(f"binaries/{platform}/{ident}.") for n in names):
                problems.append(f"{path}: no binary for platform {platform} (binaries/{platform}/{ident}.so)")
    return problems
