"""The master runs FMI 3 co-simulation FMUs next to FMI 2 ones: a mixed FMI 2 / FMI 3 system, and the
all-FMI 3 one of ``armcosim run --fmi 3``, give the all-FMI 2 results bit for bit under every schedule
(Gauss-Seidel, Jacobi, multi-rate, loop breaking), in the native core and in the Python loop."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

import cosim
from cosim.cli import main
from standin_params import standin_build_root as build_root  # noqa: F401  (fixture)

STOP = 0.25


def _run(scenario, fmi3_components=(), **kw):
    system = cosim.load(scenario)
    from workflows.artifacts import ensure
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # the FMI 3 build takes every binding: no SwapWarning
        for c in system.loaded.components:
            if c.name in fmi3_components:
                system.use(c.name, ensure(f"fmu3:{c.fmu.stem}"))
    versions = {c.name: c.md.fmi_version for c in system.loaded.components}
    return system.simulate(stop_time=STOP, **kw), versions


def _same(a, b):
    assert a.columns == b.columns and len(a) == len(b)
    for column in a.columns:
        assert np.array_equal(a[column], b[column]), column


@pytest.mark.parametrize("scenario", ["fdi_paper", "fdi_closed_loop"])
@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_mixed_fmi2_fmi3_equals_all_fmi2(build_root, scenario, algorithm):  # noqa: F811
    """fdi_paper: sensors and detector every 10 ms (multi-rate); fdi_closed_loop: two loops broken.
    Every other component (in the system's order) runs its FMI 3 build."""
    reference, versions = _run(scenario, algorithm=algorithm)
    assert set(versions.values()) == {"2.0"}
    names = list(versions)
    mixed, versions = _run(scenario, names[1::2], algorithm=algorithm)
    assert sorted(set(versions.values())) == ["2.0", "3.0"]
    _same(reference, mixed)
    oracle, _ = _run(scenario, names[::2], algorithm=algorithm, native=False)
    _same(reference, oracle)


def test_fmi3_with_loop_iteration(build_root):  # noqa: F811
    reference, _ = _run("fdi_closed_loop", loops="iterate")
    every, versions = _run("fdi_closed_loop", ["trajectory", "controller", "plant", "sensors", "fdi"],
                           loops="iterate")
    assert set(versions.values()) == {"3.0"}
    _same(reference, every)


def test_cli_run_fmi3_equals_fmi2(build_root, tmp_path, capsys):  # noqa: F811
    """``armcosim run SCENARIO --fmi 3`` builds the FMI 3 set into the build root's fmus3/ and runs it."""
    out2, out3 = tmp_path / "fmi2.csv", tmp_path / "fmi3.csv"
    assert main(["run", "pd", "--stop-time", str(STOP), "--out", str(out2)]) == 0
    assert main(["run", "pd", "--fmi", "3", "--stop-time", str(STOP), "--out", str(out3)]) == 0
    assert out2.read_bytes() == out3.read_bytes()
    assert {"arm2dof.fmu", "pd.fmu", "trajectory.fmu"} <= {p.name for p in (build_root / "fmus3").iterdir()}
    capsys.readouterr()
    assert main(["validate", str(build_root / "fmus3" / "pd.fmu"), str(build_root / "fmus" / "pd.fmu")]) == 0
    assert capsys.readouterr().out.count(": ok") == 2


def test_cli_build_fmi3(build_root, tmp_path, capsys):  # noqa: F811
    assert main(["build", "--fmi", "3", "--out", str(tmp_path), "pd"]) == 0
    from fmpy import read_model_description
    assert read_model_description(str(tmp_path / "pd.fmu")).fmiVersion == "3.0"


def test_fmi3_error_names_the_fmi3_function(build_root, tmp_path):  # noqa: F811
    """A refused FMI 3 call in a run is reported with the FMU's own message."""
    from cosim.errors import ModelError
    system = cosim.load("pd")
    from workflows.artifacts import ensure
    system.use("plant", ensure("fmu3:arm2dof"))
    system.set("plant.solver_step", -1.0)
    for native in (True, False):
        with pytest.raises(ModelError, match=r"fmi3ExitInitializationMode: solver_step must be > 0, was -1"):
            system.simulate(stop_time=STOP, native=native)


def test_fmi3_step_failure_names_fmi3(build_root):  # noqa: F811
    """A state that turns NaN in an FMI 3 plant: both loops name fmi3DoStep and keep the FMU's reason."""
    from cosim.errors import ModelError
    from workflows.artifacts import ensure
    for native in (True, False):
        system = cosim.load("pd")
        system.use("plant", ensure("fmu3:arm2dof"))
        system.set("controller.Kp[1]", 1e9)
        with pytest.raises(ModelError, match=r"component 'plant': fmi3DoStep returned Discard at t=.*"
                                             r"fmi3DoStep: state q\[1\] became NaN"):
            system.simulate(stop_time=STOP, native=native)


_MD3 = """<?xml version="1.0"?>
<fmiModelDescription fmiVersion="3.0" modelName="m" instantiationToken="{{t}}">
  <CoSimulation modelIdentifier="m"/>
  <ModelVariables>
    <Float64 name="time" valueReference="9" causality="independent" variability="continuous"/>
    {variable}
    <Float64 name="y" valueReference="1" causality="output" variability="continuous"/>
  </ModelVariables>
  <ModelStructure><Output valueReference="{output}" dependencies="0"/></ModelStructure>
</fmiModelDescription>"""


@pytest.mark.parametrize("variable, output, message", [
    ('<Float64 name="u" valueReference="0" causality="input" start="0"><Dimension start="2"/></Float64>', 1,
     r"variable 'u' is an array; the master connects scalar variables"),
    ('<Float32 name="u" valueReference="0" causality="input" start="0"/>', 1,
     r"variable 'u' is Float32; the master drives Float64, Int32 and Boolean variables"),
    ('<Float64 name="u" valueReference="0" causality="input" start="0"/>', 7,
     r"ModelStructure lists an output with valueReference 7, which no variable has"),
    ('<ScalarVariable name="u" valueReference="0" causality="input"><Real start="0"/></ScalarVariable>', 1,
     r"fmiVersion '3.0', but ModelVariables holds FMI 2 ScalarVariable elements"),
])
def test_fmi3_description_problems_are_named(variable, output, message):
    from cosim.errors import BadFileError
    from cosim.fmu_file import parse_model_description
    with pytest.raises(BadFileError, match=r"^m\.fmu: " + message):
        parse_model_description(_MD3.format(variable=variable, output=output).encode(), "m.fmu")


def test_fmi3_description_read_like_fmi2():
    from cosim.fmu_file import parse_model_description
    md = parse_model_description(_MD3.format(
        variable='<Float64 name="u" valueReference="0" causality="input" start="0.5" unit="m"/>', output=1).encode(),
        "m.fmu")
    assert (md.fmi_version, md.guid, md.model_identifier) == ("3.0", "{t}", "m")
    u = md.by_name["u"]
    assert (u.type, u.vr, u.start, u.unit, u.causality) == ("Real", 0, 0.5, "m", "input")
    assert md.feedthrough == {"y": ["u"]}
