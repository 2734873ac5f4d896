"""Every load error of the master, pinned (all problems reported at once)."""

import zipfile

import pytest

import cosim
from cosim.errors import BadFileError, MissingFileError, SystemStructureError
from cosim.ssp import Binding, Component, Connection, Connector, SystemDescription, write_ssd
from cosim.ssv import write_ssv


def _desc(tiny, comps, conns=(), **kw):
    return SystemDescription("t", [Component(n, str(tiny[k])) for n, k in comps.items()],
                             [Connection(*c) for c in conns], stop_time=1.0, step_size=0.01, **kw)


def test_missing_file():
    with pytest.raises(MissingFileError, match=r"nope\.ssd: system structure file not found"):
        cosim.load("nope.ssd")


def test_unknown_scenario():
    with pytest.raises(BadFileError, match=r"unknown scenario 'pdd' \(closest: pd\); shipped scenarios: pd, ct_exact"):
        cosim.load("pdd")


def test_not_xml(tmp_path):
    p = tmp_path / "x.ssd"
    p.write_text("<ssd:")
    with pytest.raises(BadFileError, match=r"x\.ssd: not a valid XML system structure"):
        cosim.load(p)


def test_wrong_root(tmp_path):
    p = tmp_path / "x.ssd"
    p.write_text("<a/>")
    with pytest.raises(BadFileError, match=r"x\.ssd: root element is 'a', expected ssd:SystemStructureDescription"):
        cosim.load(p)


def test_bad_ssp(tmp_path):
    p = tmp_path / "x.ssp"
    p.write_text("hello")
    with pytest.raises(BadFileError, match=r"x\.ssp: not a zip archive"):
        cosim.load(p)
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("other.ssd", "")
    with pytest.raises(BadFileError, match=r"x\.ssp: archive has no SystemStructure\.ssd at its root"):
        cosim.load(p)


def test_all_problems_at_once(tmp_path, tiny_fmus):  # noqa: F811
    bad_fmu = tmp_path / "bad.fmu"
    bad_fmu.write_text("not a zip")
    d = _desc(tiny_fmus, {"r": "ramp", "g": "gain", "h": "gain", "i": "integrator"}, [
        ("r", "yy", "g", "u"),          # unknown variable
        ("g", "y", "i", "y"),           # output to output
        ("r", "y", "h", "u"),
        ("g", "y", "h", "u"),           # input driven twice
        ("x", "y", "h", "u"),           # unknown component
        ("i", "u", "h", "k"),           # start not an output, end a parameter
    ])
    d.components.append(Component("m", str(tmp_path / "missing.fmu")))
    d.components.append(Component("b", str(bad_fmu)))
    d.components[1].bindings.append(Binding(values={"kk": 1.0, "y": 2.0, "k": True}))
    d.components[0].connectors.append(Connector("y", "input", "Real"))
    p = write_ssd(d, tmp_path / "s.ssd")
    with pytest.raises(SystemStructureError) as ei:
        cosim.load(p)
    msg = str(ei.value)
    expected = [
        r"s\.ssd: 12 problems:",
        r"component 'r': connector 'y' is declared input but the FMU says output",
        r"component 'g': no variable 'kk' \(closest: k\)",
        r"component 'g'.*'y' is output \(continuous\) and cannot be set; bind parameters and inputs only",
        r"value True \(bool\) does not fit Real variable 'k'",
        r"component 'm': FMU .*missing\.fmu not found",
        r"component 'b': invalid FMU: .*bad\.fmu: not a valid FMU \(not a zip archive\)",
        r"connection r\.yy -> g\.u: component 'r' has no variable 'yy' \(closest: y\)",
        r"connection g\.y -> i\.y: end i\.y is an output \(output-to-output connection\)",
        r"connection g\.y -> h\.u: input h\.u is already driven by r\.y",
        r"connection x\.y -> h\.u: no component 'x'",
        r"connection i\.u -> h\.k: start i\.u is input, not an output",
        r"connection i\.u -> h\.k: end h\.k is parameter, not an input",
    ]
    import re

    for e in expected:
        assert re.search(e, msg), (e, msg)


def test_type_and_unit_mismatch(tmp_path):
    from fmu.build import build_fmu
    from models.block import Block, Variable, make_functions, symbols

    t, x, z, u, p = symbols({})
    f = make_functions(t, x, z, u, p, y=ca_vertcat(t))
    src = Block("src", "meters", [], [], [Variable("y", "position", "m")], **f)
    t, x, z, u, p = symbols({"u": 1})
    f2 = make_functions(t, x, z, u, p, y=u[0])
    dst = Block("dst", "integer input", [], [Variable("n", "count", "1", 0, type="Integer"),
                                             ], [Variable("w", "out", "s")], **f2)
    a, b = build_fmu(src, tmp_path), build_fmu(dst, tmp_path)
    d = SystemDescription("t", [Component("a", str(a)), Component("b", str(b))],
                          [Connection("a", "y", "b", "n")], stop_time=1.0, step_size=0.1)
    p = write_ssd(d, tmp_path / "tm.ssd")
    with pytest.raises(SystemStructureError, match=r"connection a\.y -> b\.n: type mismatch \(Real -> Integer\)"):
        cosim.load(p)


def ca_vertcat(*a):
    import casadi as ca

    return ca.vertcat(*a)


def test_missing_parameter_set_outside_build_root(tmp_path, tiny_fmus):  # noqa: F811
    d = _desc(tiny_fmus, {"g": "gain"})
    d.components[0].bindings.append(Binding(source="params/none.ssv"))
    p = write_ssd(d, tmp_path / "b.ssd")
    with pytest.raises(SystemStructureError, match=r"component 'g': parameter set .*params/none\.ssv not found"):
        cosim.load(p)


def test_missing_artifact_names_the_command(tmp_path, monkeypatch):
    monkeypatch.setenv("ARMCOSIM_BUILD", str(tmp_path / "empty_build"))
    monkeypatch.setenv("ARMCOSIM_NO_ENSURE", "1")
    with pytest.raises(SystemStructureError, match=r"component 'plant': FMU .*fmus/arm2dof\.fmu not found; "
                                                   r"make it with `armcosim build arm2dof`"):
        cosim.load("pd")
    with pytest.raises(SystemStructureError, match=r"parameter set .*params/nn_theta\.ssv not found; "
                                                   r"make it with `armcosim train`"):
        cosim.load("nn")


def test_bad_parameter_set_file(tmp_path, tiny_fmus):  # noqa: F811
    ssv = tmp_path / "p.ssv"
    ssv.write_text("<x/>")
    d = _desc(tiny_fmus, {"g": "gain"})
    d.components[0].bindings.append(Binding(source="p.ssv"))
    p = write_ssd(d, tmp_path / "b.ssd")
    with pytest.raises(BadFileError, match=r"p\.ssv: root element is 'x', expected ssv:ParameterSet"):
        cosim.load(p)


def test_binding_from_file_applies(tmp_path, tiny_fmus):  # noqa: F811
    write_ssv(tmp_path / "p.ssv", {"k": 5.0})
    d = _desc(tiny_fmus, {"r": "ramp", "g": "gain"}, [("r", "y", "g", "u")])
    d.components[1].bindings.append(Binding(source="p.ssv"))
    p = write_ssd(d, tmp_path / "b.ssd")
    s = cosim.load(p)
    assert s.start_value("g.k") == 5.0
    r = s.simulate(stop_time=0.1)
    assert r["g.y"][-1] == pytest.approx(0.5)
    s.set("g.k", 7)
    assert s.simulate(stop_time=0.1)["g.y"][-1] == pytest.approx(0.7)


def test_no_stop_time(tmp_path, tiny_fmus):  # noqa: F811
    d = _desc(tiny_fmus, {"r": "ramp"})
    d.stop_time = None
    p = write_ssd(d, tmp_path / "n.ssd")
    with pytest.raises(SystemStructureError, match=r"no stop time .*give stop_time / --stop-time"):
        cosim.load(p).simulate()


FOREIGN = """<?xml version="1.0" encoding="UTF-8"?>
<s:SystemStructureDescription xmlns:s="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:c="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:v="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="foreign">
  <s:System name="root">
    <s:Elements>
      <s:Component name="src" source="{ramp}">
        <s:Connectors><s:Connector name="y" kind="output"><c:Real/></s:Connector></s:Connectors>
        <s:ParameterBindings><s:ParameterBinding><s:ParameterValues>
          <v:ParameterSet version="1.0" name="p"><v:Parameters>
            <v:Parameter name="rate"><v:Real value="2"/></v:Parameter>
          </v:Parameters></v:ParameterSet>
        </s:ParameterValues></s:ParameterBinding></s:ParameterBindings>
      </s:Component>
      <s:Component name="dst" source="{gain}">
        <s:Connectors><s:Connector name="u" kind="input"><c:Real/></s:Connector></s:Connectors>
      </s:Component>
    </s:Elements>
    <s:Connections>
      <s:Connection startElement="src" startConnector="y" endElement="dst" endConnector="u">
        <c:LinearTransformation factor="10" offset="1"/>
      </s:Connection>
    </s:Connections>
  </s:System>
  <s:DefaultExperiment stopTime="0.1"/>
</s:SystemStructureDescription>
"""


def test_runs_ssd_it_did_not_write(tmp_path, tiny_fmus):  # noqa: F811
    p = tmp_path / "foreign.ssd"
    p.write_text(FOREIGN.format(ramp=tiny_fmus["ramp"], gain=tiny_fmus["gain"]))
    r = cosim.load(p).simulate(step=0.01)
    # dst.y = k * (10 * (rate * t) + 1), k = 2 (the FMU's default)
    import numpy as np

    np.testing.assert_allclose(r["dst.y"], 2 * (10 * 2 * r.time + 1), rtol=1e-15)


def test_unit_mismatch(tmp_path):
    import casadi as ca
    from fmu.build import build_fmu
    from models.block import Block, Variable, make_functions, symbols

    t, x, z, u, p = symbols({})
    src = Block("srcm", "meters", [], [], [Variable("y", "position", "m")],
                **make_functions(t, x, z, u, p, y=ca.vertcat(t)))
    t, x, z, u, p = symbols({"u": 1})
    dst = Block("dsts", "seconds in", [], [Variable("u", "time", "s")], [Variable("w", "out", "s")],
                **make_functions(t, x, z, u, p, y=u[0]))
    d = SystemDescription("t", [Component("a", str(build_fmu(src, tmp_path))),
                                Component("b", str(build_fmu(dst, tmp_path)))],
                          [Connection("a", "y", "b", "u")], stop_time=1.0, step_size=0.1)
    with pytest.raises(SystemStructureError, match=r"connection a\.y -> b\.u: unit mismatch \(m -> s\)"):
        cosim.load(write_ssd(d, tmp_path / "u.ssd"))


def test_stale_managed_parameter_set_names_the_command(tmp_path, monkeypatch):
    """A parameter set under the build root fitted for an older FMU (names the FMU no longer
    has) is one problem naming the command that remakes it, not one line per name."""
    from tiny_systems import standin_build

    root = standin_build(tmp_path / "build")
    write_ssv(root / "params" / "fdi_pca.ssv", {f"P[{i},{j}]": 0.1 for i in range(1, 7) for j in (1, 2, 3)}
              | {"T_threshold": 6.25})
    monkeypatch.setenv("ARMCOSIM_BUILD", str(root))
    with pytest.raises(SystemStructureError, match=r"1 problem:\n.*fdi_pca\.ssv \(bound to component 'fdi'\): "
                       r"made for another version of fdi_pca\.fmu: 18 of its names are not variables of the "
                       r"FMU \(P\[1,1\], P\[1,2\], P\[1,3\], \.\.\.\); remake it with `armcosim fit-fdi`"):
        cosim.load("fdi_paper")
