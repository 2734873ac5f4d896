"""Every shipped FMU in the tools people use, as a user of each would try it.

- fmpy's validator, VDMCheck2 (fetched from Maven Central) and the FMU
  manipulation toolbox's checker (``fmutool -check``) find nothing, and each
  reports a deliberately broken description (negative controls);
- fmpy co-simulation reproduces our master's run of the FMU alone;
- fmpy model exchange (CVode) reproduces our co-simulation (RK4) within the
  integrators' difference; sampled blocks are co-simulation only;
- the binary rebuilt from the FMU's own sources with fmpy gives the same results;
- Ecos runs the FMU alone (as a one-component SSP) with our master's results.

Every run drives the FMU's Real inputs with distinct constants (bound as
input start values), so that the comparison means something.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

import cosim
from cosim import foreign
from fmi_harness import unzipped
from interop_support import cell, fmt, vdmcheck2, vdmcheck2_jar
from tiny_systems import system_file

STEP = 1e-3
STOP = 0.2
#: our master vs fmpy (same binary, same doStep calls up to the last bit of the times)
SAME_RUN = 1e-12
#: CVode (rtol 1e-10) against RK4 at 1 ms over 0.2 s
INTEGRATORS = 1e-7


def inputs(path) -> dict:
    """Distinct constants for the FMU's Real inputs."""
    md = read_model_description(str(path))
    real = [v.name for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
    return {n: 0.1 * (i + 1) for i, n in enumerate(real)}


def alone(name, path, tmp_path):
    """A one-component system of the FMU with :func:`inputs` bound: (System, .ssp path)."""
    ssd = system_file(tmp_path / f"{name}.ssd", {name: path}, {name: name}, [], stop=STOP, step=STEP,
                      bindings={name: inputs(path)} if inputs(path) else None)
    system = cosim.load(ssd)
    return system, system.export(tmp_path / f"{name}.ssp")


def ours(name, path, tmp_path):
    system, _ = alone(name, path, tmp_path)
    return system.simulate(stop_time=STOP, step=STEP, progress=False)


def max_diff(res, other, rows=slice(None)):
    """Largest scaled difference over the Real outputs both have (``other`` is a structured array)."""
    worst = 0.0
    for c in res.columns:
        v = c.split(".", 1)[1]
        if v in other.dtype.names and res.types[res.columns.index(c)] == "Real":
            a, b = res[c][rows], np.asarray(other[v], float)
            worst = max(worst, float(np.max(np.abs(a - b) / (1 + np.abs(b)))))
    return worst


def test_fmpy_validator_finds_nothing(shipped_fmu, record_property):
    from fmpy.validation import validate_fmu
    name, path = shipped_fmu
    cell(record_property, "fmpy validator", f"{name}.fmu")
    assert validate_fmu(str(path)) == []
    cell(record_property, "fmpy validator", f"{name}.fmu", "ok")


@pytest.fixture(scope="session")
def vdmcheck():
    if not (shutil.which("java") and shutil.which("mvn")):
        pytest.skip("VDMCheck2 needs java and mvn (apt-get install default-jre-headless maven)")
    return vdmcheck2_jar()


@pytest.mark.slow
def test_vdmcheck2_finds_nothing(shipped_fmu, vdmcheck, record_property):
    name, path = shipped_fmu
    cell(record_property, "VDMCheck2", f"{name}.fmu")
    status, out = vdmcheck2(vdmcheck, path)
    assert (status, out.splitlines()[-1]) == (0, "No errors found."), out
    cell(record_property, "VDMCheck2", f"{name}.fmu", "ok")


@pytest.mark.slow
def test_vdmcheck2_catches_a_broken_description(plant_fmu, vdmcheck, tmp_path):
    """The negative control: an input turned into a continuous parameter is reported."""
    status, out = vdmcheck2(vdmcheck, _broken_plant(plant_fmu, tmp_path))
    assert status == 1 and "<continuous>/<parameter> invalid" in out, out


def _broken_plant(plant_fmu, tmp_path):
    """arm2dof.fmu with an input turned into a continuous parameter (illegal in FMI 2)."""
    xml = (unzipped(plant_fmu) / "modelDescription.xml").read_text()
    broken = xml.replace('causality="input" variability="continuous"', 'causality="parameter" '
                         'variability="continuous"', 1)
    assert broken != xml
    out = tmp_path / "broken.fmu"
    with zipfile.ZipFile(plant_fmu) as zin, zipfile.ZipFile(out, "w") as zout:
        for item in zin.infolist():
            data = broken.encode() if item.filename == "modelDescription.xml" else zin.read(item)
            zout.writestr(item, data)
    return out


def fmutool_check(path) -> tuple[int, str]:
    proc = subprocess.run([sys.executable, "-m", "fmu_manipulation_toolbox.cli.fmutool", "-input", str(path),
                           "-check"], capture_output=True, text=True, timeout=120)
    return proc.returncode, proc.stdout + proc.stderr


def test_fmu_manipulation_toolbox_checker_finds_nothing(shipped_fmu, record_property):
    name, path = shipped_fmu
    cell(record_property, "fmutool -check", f"{name}.fmu")
    status, out = fmutool_check(path)
    assert status == 0 and "No semantic error against the FMI-2 standard" in out, out
    cell(record_property, "fmutool -check", f"{name}.fmu", "ok")


def test_fmu_manipulation_toolbox_checker_catches_a_broken_description(plant_fmu, tmp_path):
    status, out = fmutool_check(_broken_plant(plant_fmu, tmp_path))
    assert status != 0 and "causality='parameter' and variability='continuous' cannot be combined" in out, out


def test_fmpy_cosimulation_reproduces_our_master(shipped_fmu, tmp_path, record_property):
    name, path = shipped_fmu
    cell(record_property, "fmpy CS", f"{name}.fmu")
    res = simulate_fmu(str(path), start_values=inputs(path), stop_time=STOP, output_interval=STEP)
    mine = ours(name, path, tmp_path)
    assert len(res) == len(mine)
    d = max_diff(mine, res)
    assert d <= SAME_RUN
    cell(record_property, "fmpy CS", f"{name}.fmu", f"= ours to {fmt(d)}")


def test_fmpy_model_exchange_reproduces_our_cosimulation(shipped_fmu, tmp_path, record_property):
    name, path = shipped_fmu
    cell(record_property, "fmpy ME", f"{name}.fmu")
    if read_model_description(str(path)).modelExchange is None:
        # sampled: tests/test_fmu_contract.py pins the clear refusal of fmi2ModelExchange
        cell(record_property, "fmpy ME", f"{name}.fmu", "n/a (CS only)")
        return
    res = simulate_fmu(str(path), fmi_type="ModelExchange", start_values=inputs(path), stop_time=STOP,
                       output_interval=STEP, relative_tolerance=1e-10)
    mine = ours(name, path, tmp_path)
    d = max_diff(mine, res)
    assert d <= INTEGRATORS
    cell(record_property, "fmpy ME", f"{name}.fmu", f"CVode = our RK4 to {fmt(d)}")


@pytest.mark.slow
def test_rebuilt_from_sources_with_fmpy_gives_the_same_results(shipped_fmu, tmp_path, record_property):
    from fmpy.build import build_platform_binary
    name, path = shipped_fmu
    cell(record_property, "fmpy rebuild", f"{name}.fmu")
    src = tmp_path / "unzipped"
    with zipfile.ZipFile(path) as z:
        z.extractall(src)
    shutil.rmtree(src / "binaries")
    build_platform_binary(str(src))
    rebuilt = simulate_fmu(str(src), start_values=inputs(path), stop_time=STOP, output_interval=STEP)
    shipped = simulate_fmu(str(path), start_values=inputs(path), stop_time=STOP, output_interval=STEP)
    worst = max(float(np.max(np.abs(rebuilt[c].astype(float) - shipped[c].astype(float))))
                for c in shipped.dtype.names)
    assert worst <= SAME_RUN
    cell(record_property, "fmpy rebuild", f"{name}.fmu", f"= shipped to {fmt(worst)}")


def test_ecos_runs_the_fmu_alone_like_our_master(shipped_fmu, tmp_path, record_property):
    name, path = shipped_fmu
    cell(record_property, "Ecos", f"{name}.fmu")
    system, ssp = alone(name, path, tmp_path)
    theirs = foreign.run("ecos", ssp, STEP, STOP, timeout=120)
    assert theirs.complete, theirs.error
    mine = system.simulate(stop_time=STOP, step=STEP, progress=False)
    assert theirs.columns and set(theirs.columns) <= set(mine.columns)
    worst = 0.0
    for c in theirs.columns:
        a, b = np.asarray(mine[c][1:], float), np.asarray(theirs[c], float)
        worst = max(worst, float(np.max(np.abs(a - b) / (1 + np.abs(a)))))
    # Ecos sums its time in floating point (t += h), we count integer steps: last-bit differences
    assert worst <= SAME_RUN
    cell(record_property, "Ecos", f"{name}.fmu", f"= ours to {fmt(worst)}")


@pytest.fixture
def watched_tmpdir(tmp_path, monkeypatch):
    """An empty directory made this process's TMPDIR (and its children's) for the test."""
    import tempfile
    watched = tmp_path / "tmp"
    watched.mkdir()
    monkeypatch.setenv("TMPDIR", str(watched))
    monkeypatch.setattr(tempfile, "tempdir", None)
    return watched


def test_ecos_leaves_no_unpacked_archive_in_the_temporary_directory(build_block, tmp_path, watched_tmpdir):
    """Ecos unpacks every archive it runs under TMPDIR and keeps it; the child's TMPDIR is ours."""
    (tmp_path / "system").mkdir()
    _, ssp = alone("pd", build_block("pd"), tmp_path / "system")
    assert foreign.run("ecos", ssp, STEP, STOP, timeout=120).complete
    assert sorted(p.name for p in watched_tmpdir.iterdir()) == []


def test_a_failed_fmpy_ssp_run_leaves_no_unpacked_archive(tmp_path, watched_tmpdir):
    """fmpy.ssp removes what it unpacked only when the run succeeds; a failed run's goes too."""
    import os
    import tempfile
    ssp = cosim.load("fdi_closed_loop").export(tmp_path / "fdi_closed_loop.ssp")
    # (fmpy.ssp starts every connector at 0: this loop's plant state becomes NaN within 0.1 s)
    with pytest.raises(foreign.EngineError, match="fmpy.ssp failed on .*discard"):
        foreign.run_fmpy_ssp(ssp, STEP, 1.0)
    assert os.listdir(watched_tmpdir) == []
    assert tempfile.gettempdir() == str(watched_tmpdir)


def test_the_harness_removes_what_it_unpacked_in_a_child_process_too(build_block, watched_tmpdir):
    """tests/sanitizer_driver.py drives the fuzz harness in a child Python, outside pytest's
    temporary directory: the harness's own extraction directory goes when that process ends."""
    code = ("import sys; sys.path.insert(0, sys.argv[2]); from fmi_harness import unzipped; "
            "print(unzipped(sys.argv[1]))")
    tests = str(Path(__file__).resolve().parent)
    out = subprocess.run([sys.executable, "-c", code, str(build_block("pd")), tests],
                         capture_output=True, text=True, check=True).stdout.strip()
    assert out.startswith(str(watched_tmpdir))
    assert list(watched_tmpdir.iterdir()) == []
