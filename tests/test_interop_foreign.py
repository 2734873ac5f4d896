"""cosim.foreign: running an archive in another engine fails clearly, and keeps what it has."""
from __future__ import annotations

import io
import re
import zipfile

import numpy as np
import pytest

import cosim
from cosim import foreign
from cosim.errors import MissingFileError
from tiny_systems import system_file


@pytest.fixture
def tiny_ssp(tmp_path, tiny_fmus):
    ssd = system_file(tmp_path / "s.ssd", tiny_fmus, {"r": "ramp", "g": "gain"}, ["r.y -> g.u"], stop=0.05,
                      step=0.01, bindings={"g": {"k": 3.0}})
    return cosim.load(ssd).export(tmp_path / "s.ssp")


def _with_wrong_guid(ssp, out):
    """A copy of ``ssp`` whose first FMU announces a GUID its binary does not have."""
    with zipfile.ZipFile(ssp) as zin, zipfile.ZipFile(out, "w") as zout:
        done = False
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename.endswith(".fmu") and not done:
                buf = io.BytesIO()
                with zipfile.ZipFile(io.BytesIO(data)) as fin, zipfile.ZipFile(buf, "w") as fout:
                    for f in fin.infolist():
                        x = fin.read(f)
                        if f.filename == "modelDescription.xml":
                            x = re.sub(rb'guid="[^"]*"', b'guid="{00000000-0000-0000-0000-000000000000}"', x)
                        fout.writestr(f, x)
                data, done = buf.getvalue(), True
            zout.writestr(item, data)
    return out


@pytest.mark.parametrize("engine", ["libcosim", "ecos"])
def test_engines_run_a_tiny_archive_with_its_bindings(engine, tiny_ssp):
    res = foreign.run(engine, tiny_ssp, 0.01, 0.05)
    assert res.complete and res.error is None
    np.testing.assert_allclose(res.time, [0.01, 0.02, 0.03, 0.04, 0.05])
    ours = cosim.load(tiny_ssp).simulate(stop_time=0.05, algorithm="jacobi")
    np.testing.assert_array_equal(res["r.y"], ours["r.y"][1:])
    if engine == "libcosim":   # Jacobi: the gain's output under the input held over the step
        np.testing.assert_array_equal(res["g.y"], ours["g.y"][1:])
        np.testing.assert_allclose(res["g.y"][1:], 3.0 * res["r.y"][:-1])   # its binding k = 3 applied
    else:                      # Ecos re-reads feedthrough outputs after its exchange (docs/INTEROP.md)
        np.testing.assert_allclose(res["g.y"], 3.0 * res["r.y"])


def test_unknown_engine_and_missing_archive_are_named(tiny_ssp, tmp_path):
    with pytest.raises(foreign.EngineError, match=r"unknown engine 'omsimulator'; known: libcosim, ecos"):
        foreign.run("omsimulator", tiny_ssp, 0.01, 0.05)
    with pytest.raises(MissingFileError, match=r"nope\.ssp: SSP archive not found"):
        foreign.run("libcosim", tmp_path / "nope.ssp", 0.01, 0.05)


def test_an_engine_that_fails_is_reported_with_its_last_words(tiny_ssp, tmp_path):
    bad = _with_wrong_guid(tiny_ssp, tmp_path / "bad.ssp")
    with pytest.raises(foreign.EngineError, match=r"libcosim failed on .*bad\.ssp \((exit status 1|crashed with "
                                                  r"SIGSEGV)\): .+"):
        foreign.run("libcosim", bad, 0.01, 0.05)


def test_flat_parameters_names_component_and_variable(tiny_ssp):
    """The binding of g's parameter and the initial value of its connected input (the ramp's
    output at the start), each named component.variable."""
    assert foreign.flat_parameters(tiny_ssp) == {"g.k": 3.0, "g.u": 0.0}
