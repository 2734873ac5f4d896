"""The toolchain: reproducible, cached builds and the build/validate CLI."""
import subprocess
import sys
import zipfile

import pytest

from fmu.build import build
from fmu.validate import validate
from models.plant import plant_block


def test_two_clean_builds_are_byte_identical(tmp_path, monkeypatch):
    monkeypatch.setenv("ARMCOSIM_CACHE", str(tmp_path / "cache"))
    a = build(plant_block(), tmp_path / "a", use_cache=False)
    b = build(plant_block(), tmp_path / "b", use_cache=False)
    assert not a.cached and not b.cached
    assert a.guid == b.guid
    assert a.path.read_bytes() == b.path.read_bytes()


def test_warm_rebuild_is_a_cache_hit(tmp_path, monkeypatch):
    monkeypatch.setenv("ARMCOSIM_CACHE", str(tmp_path / "cache"))
    cold = build(plant_block(), tmp_path / "cold")
    warm = build(plant_block(), tmp_path / "warm")
    assert not cold.cached and warm.cached
    assert warm.path.read_bytes() == cold.path.read_bytes()


def test_a_changed_block_gets_a_new_guid(tmp_path, monkeypatch):
    monkeypatch.setenv("ARMCOSIM_CACHE", str(tmp_path / "cache"))
    block = plant_block()
    base = build(block, tmp_path / "base")
    block.description = "a different description"
    changed = build(block, tmp_path / "changed")
    assert changed.guid != base.guid and not changed.cached


def test_fmu_carries_compilable_sources_and_only_fmi2_symbols(plant_fmu, tmp_path):
    with zipfile.ZipFile(plant_fmu) as zf:
        names = set(zf.namelist())
        zf.extractall(tmp_path)
    assert {"sources/fmi2Functions.c", "sources/model_functions.c", "sources/config.h", "sources/model.h",
            "sources/fmi2Functions.h", "binaries/linux64/arm2dof.so", "modelDescription.xml"} <= names
    nm = subprocess.run(["nm", "-D", "--defined-only", str(tmp_path / "binaries/linux64/arm2dof.so")],
                        capture_output=True, text=True, check=True).stdout
    exported = {line.split()[-1] for line in nm.splitlines() if line.strip()}
    assert exported and all(s.startswith("fmi2") for s in exported), sorted(exported)
    # fmpy's CMake build from the shipped sources works too
    from fmpy.build import build_platform_binary
    (tmp_path / "binaries/linux64/arm2dof.so").unlink()
    build_platform_binary(tmp_path)
    assert (tmp_path / "binaries/linux64/arm2dof.so").exists()


def armcosim(*args, env=None):
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True, env=env)


def test_cli_build_unknown_block_is_one_line_error(tmp_path):
    r = armcosim("build", "--out", str(tmp_path), "nosuchblock")
    assert r.returncode == 1
    assert "armcosim: error: unknown block nosuchblock; known blocks: arm2dof" in r.stderr
    assert "Traceback" not in r.stderr


def test_cli_build_without_compiler_says_so(tmp_path):
    import os
    env = dict(os.environ, CC="/nonexistent/cc", ARMCOSIM_CACHE=str(tmp_path / "cache"))
    r = armcosim("build", "--out", str(tmp_path), "arm2dof", env=env)
    assert r.returncode == 1
    assert "no C compiler found (tried /nonexistent/cc)" in r.stderr
    assert "Traceback" not in r.stderr


def test_cli_build_and_validate(tmp_path):
    r = armcosim("build", "--out", str(tmp_path), "arm2dof")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "arm2dof.fmu").exists()
    ok = armcosim("validate", str(tmp_path / "arm2dof.fmu"))
    assert ok.returncode == 0 and "arm2dof.fmu: ok" in ok.stdout


@pytest.mark.parametrize("content, message", [
    (None, "no such file"),
    (b"not a zip", "not an FMU (not a zip archive)"),
])
def test_validate_reports_unreadable_fmus(tmp_path, content, message):
    path = tmp_path / "broken.fmu"
    if content is not None:
        path.write_bytes(content)
    assert message in validate(path)[0]
    r = armcosim("validate", str(path))
    assert r.returncode == 1 and message in r.stderr and "Traceback" not in r.stderr


def test_validate_reports_a_corrupt_model_description(tmp_path, plant_fmu):
    path = tmp_path / "bad.fmu"
    with zipfile.ZipFile(plant_fmu) as src, zipfile.ZipFile(path, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b"<ModelStructure>", b"<ModelStructur>")
            dst.writestr(item, data)
    problems = validate(path)
    assert problems and "bad.fmu" in problems[0]
