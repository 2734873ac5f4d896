"""FMUs made with toolchains other than ours, for the slot-contract tests (a pytest plugin).

- ``pypd``, ``pythreshold``: written with pythonfmu (``tests/foreign/*.py``),
  built with ``python -m pythonfmu build``;
- ``cpd``: hand-written C in the Reference-FMUs style (``tests/foreign/cpd/``),
  compiled with gcc against fmpy's FMI 2 headers and zipped with its
  hand-written modelDescription.xml; broken variants from the same sources:
  ``wrong_unit`` (tau in N), ``missing_port`` (no tau[2]), ``crash`` (NULL
  dereference in fmi2DoStep), ``nan`` (tau[1] is NaN), ``hang`` (fmi2DoStep never
returns).

Each is built once per session (fixture ``foreign_fmus``).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

FOREIGN = Path(__file__).with_name("foreign")
CPD_VARIANTS = ("ok", "wrong_unit", "missing_port", "crash", "nan", "hang")


def _fmi_headers() -> Path:
    import fmpy

    return Path(fmpy.__file__).parent / "c-code"


def cpd_description(variant: str) -> str:
    """The hand-written modelDescription.xml, edited for a broken variant."""
    xml = (FOREIGN / "cpd" / "modelDescription.xml").read_text()
    if variant == "wrong_unit":
        xml = xml.replace('<Real unit="N.m"/></ScalarVariable>', '<Real unit="N"/></ScalarVariable>')
        xml = xml.replace("<UnitDefinitions>", '<UnitDefinitions>\n    <Unit name="N"><BaseUnit kg="1" m="1" s="-2"/></Unit>')
    elif variant == "missing_port":
        lines = [ln for ln in xml.splitlines() if 'name="tau[2]"' not in ln and 'index="16"' not in ln]
        xml = "\n".join(lines) + "\n"
    return xml


def build_cpd(out_dir, variant: str = "ok") -> Path:
    """Compile and zip ``cpd`` (``variant`` one of ``CPD_VARIANTS``)."""
    out_dir = Path(out_dir)
    work = out_dir / f"cpd_{variant}"
    shutil.rmtree(work, ignore_errors=True)
    (work / "binaries" / "linux64").mkdir(parents=True)
    (work / "sources").mkdir()
    for f in ("config.h", "model.h", "model.c", "fmi2Functions.c"):
        shutil.copy(FOREIGN / "cpd" / f, work / "sources" / f)
    (work / "modelDescription.xml").write_text(cpd_description(variant))
    defines = {"crash": ["-DCPD_CRASH_IN_DOSTEP"], "nan": ["-DCPD_RETURNS_NAN"],
               "hang": ["-DCPD_HANG_IN_DOSTEP"]}.get(variant, [])
    cc = os.environ.get("CC", "gcc")
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-Wall", "-Wextra",
                    "-Werror", "-Wno-unused-parameter", "-fvisibility=hidden", *defines,
                    f"-I{_fmi_headers()}", "-o", str(work / "binaries" / "linux64" / "cpd.so"),
                    str(work / "sources" / "model.c"), str(work / "sources" / "fmi2Functions.c"), "-lm"],
                   check=True, capture_output=True, text=True)
    fmu = out_dir / ("cpd.fmu" if variant == "ok" else f"cpd_{variant}.fmu")
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        for p in sorted(work.rglob("*")):
            if p.is_file():
                zf.write(p, p.relative_to(work).as_posix())
    return fmu


def build_pythonfmu(script: str, out_dir) -> Path:
    """``python -m pythonfmu build -f tests/foreign/<script>.py``."""
    out_dir = Path(out_dir)
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(FOREIGN / f"{script}.py"), "-d",
                    str(out_dir)], check=True, capture_output=True, text=True)
    return out_dir / f"{script}.fmu"


@pytest.fixture(scope="session")
def foreign_fmus(tmp_path_factory):
    """name -> path: ``pypd``, ``pythreshold``, ``cpd`` and ``cpd_<variant>`` for the broken variants."""
    out = tmp_path_factory.mktemp("foreign_fmus")
    made = {"pypd": build_pythonfmu("pypd", out), "pythreshold": build_pythonfmu("pythreshold", out)}
    for v in CPD_VARIANTS:
        made["cpd" if v == "ok" else f"cpd_{v}"] = build_cpd(out, v)
    return made
