"""Helpers of the interop tests (``tests/test_interop_*.py``), loaded as a pytest plugin.

Every interop test names the cell of the interop matrix it backs with
:func:`cell`; ``python benchmarks/interop.py`` runs these tests and builds the
matrix from their outcomes and notes, so no cell exists without a test.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

import pytest

from models.registry import BLOCKS

@pytest.fixture(params=list(BLOCKS))
def shipped_fmu(request, build_block):
    """``(name, path)`` of each shipped block's FMU."""
    return request.param, build_block(request.param)


#: User property under which a test names its matrix cell.
CELL_PROPERTY = "interop_cell"


def cell(record_property, tool: str, artefact: str, note: str = "") -> None:
    """Name (at the start) or annotate (at the end) the matrix cell this test backs.

    Parameters
    ----------
    record_property : pytest fixture
    tool : str
        Matrix column, e.g. ``"Ecos"``.
    artefact : str
        Matrix row, e.g. ``"arm2dof.fmu"`` or ``"pd.ssp"``.
    note : str
        What was measured (shown in the cell), e.g. ``"max |diff| 2e-14"``.
    """
    record_property(CELL_PROPERTY, json.dumps({"tool": tool, "artefact": artefact, "note": note}))


def fmt(x: float) -> str:
    """A difference for a cell: ``0`` or ``3e-14``."""
    return "0" if x == 0 else f"{x:.0e}"


# ---------------------------------------------------------------- VDMCheck2 from Maven Central

#: Maven coordinates of the FMI 2 static checker.
VDMCHECK2 = ("org.into-cps.vdmcheck.fmi2", "vdmcheck2", "1.1.3")

_POM = """<project xmlns="http://maven.apache.org/POM/4.0.0">
  <modelVersion>4.0.0</modelVersion>
  <groupId>local.armcosim</groupId><artifactId>vdmcheck2-runner</artifactId><version>1</version>
  <dependencies><dependency>
    <groupId>{0}</groupId><artifactId>{1}</artifactId><version>{2}</version>
  </dependency></dependencies>
</project>
"""


def vdmcheck2_jar() -> Path:
    """``vdmcheck2.jar`` in its distribution layout, fetched from Maven Central once per user.

    VDMCheck2 starts VDMJ from the jar's directory and expects ``vdmj.jar``,
    ``annotations.jar``, ``xsd2vdm.jar``, ``fmuReader.jar``, the VDM models
    (``fmi2-rule-model/``, ``fmi2-static-model/``) and ``fmi2schema/`` beside it,
    as its release zip has them; Maven Central has the pieces, so they are
    fetched with ``mvn dependency:copy-dependencies`` and laid out under
    ``$ARMCOSIM_CACHE/tools/vdmcheck2-<version>/`` (default ``~/.cache/armcosim``).
    """
    group, artifact, version = VDMCHECK2
    root = Path(os.environ.get("ARMCOSIM_CACHE", Path.home() / ".cache" / "armcosim")) / "tools" / \
        f"vdmcheck2-{version}"
    jar = root / "vdmcheck2.jar"
    if jar.is_file():
        return jar
    work = Path(tempfile.mkdtemp(prefix="vdmcheck2-", dir=root.parent if root.parent.exists() else None))
    (work / "pom.xml").write_text(_POM.format(group, artifact, version))
    subprocess.run(["mvn", "-q", "-B", "dependency:copy-dependencies", "-DoutputDirectory=lib"], cwd=work,
                   check=True, capture_output=True, timeout=600)
    dist = work / "dist"
    dist.mkdir()
    lib = work / "lib"
    for name in ("vdmj", "annotations", "xsd2vdm", "fmuReader"):
        shutil.copy(next(lib.glob(f"{name}-*.jar")), dist / f"{name}.jar")
    for name, members in (("rule-model", "fmi2-rule-model/"), ("static-model", "fmi2-static-model/"),
                          (artifact, "fmi2schema/")):
        with zipfile.ZipFile(next(lib.glob(f"{name}-*.jar"))) as z:
            z.extractall(dist, [m for m in z.namelist() if m.startswith(members)])
    shutil.copy(lib / f"{artifact}-{version}.jar", dist / "vdmcheck2.jar")
    root.parent.mkdir(parents=True, exist_ok=True)
    try:
        dist.replace(root)  # atomic: a concurrent fetch either wins or finds it done
    except OSError:
        if not jar.is_file():
            raise
    shutil.rmtree(work, ignore_errors=True)
    return jar


def vdmcheck2(jar: Path, target) -> tuple[int, str]:
    """Run VDMCheck2 on an FMU or modelDescription.xml: ``(exit status, output)``."""
    proc = subprocess.run(["java", "-jar", str(jar), str(target)], capture_output=True, text=True, timeout=300)
    return proc.returncode, (proc.stdout + proc.stderr).strip()
