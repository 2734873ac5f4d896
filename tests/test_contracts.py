"""The slot contracts as data, the master's load-time slot checks, and swapping a component."""
import warnings

import pytest

import cosim
from cosim.api import SCENARIO_DIR, SwapWarning, describe
from cosim.contracts import SLOT_NAMES, check_ports, fold_names, slot, slots
from cosim.errors import BadFileError, SystemStructureError
from cosim.fmu_file import read_fmu

SHIPPED = {"trajectory": ["trajectory"], "controller": ["pd", "computed_torque", "adaptive"],
           "plant": ["arm2dof"], "sensors": ["sensors"], "fdi": ["fdi_pca", "fdi_model"]}


@pytest.fixture(scope="module")
def contract_build(tmp_path_factory):
    """A build root with every shipped FMU and stand-in parameter sets, set as ARMCOSIM_BUILD."""
    from tiny_systems import standin_build

    root = standin_build(tmp_path_factory.mktemp("contracts") / "build",
                         names=("trajectory", "pd", "computed_torque", "adaptive", "arm2dof", "sensors", "fdi_pca",
                                "fdi_model"))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ARMCOSIM_BUILD", str(root))
        yield root


def test_every_slot_is_data_a_doc_generator_can_read():
    assert tuple(slots()) == SLOT_NAMES
    for name, s in slots().items():
        d = s.as_dict()
        assert d["name"] == name and d["ports"] and d["behaviour"]["tolerances"]
        assert all(t["why"] for t in d["behaviour"]["tolerances"])
        assert {p["causality"] for p in d["ports"]} <= {"input", "output"}
    with pytest.raises(BadFileError, match="unknown slot 'controler'; slots: trajectory, controller"):
        slot("controler")


def test_ports_the_scenarios_connect_are_in_the_contracts_and_optional_ones_say_who_needs_them():
    connected = {}   # (slot, port) -> scenarios connecting it
    for p in SCENARIO_DIR.glob("*.ssd"):
        desc = describe(p.stem)
        for c in desc.connections:
            for el, port in ((c.start_element, c.start_connector), (c.end_element, c.end_connector)):
                if el in SLOT_NAMES:
                    connected.setdefault((el, port), set()).add(p.stem)
    for (name, port), scenarios in connected.items():
        assert slot(name).port(port) is not None, f"{name}.{port} is connected but not in the contract"
    for s in slots().values():
        for p in s.ports:
            if p.needed_by:
                assert not p.required
                assert set(p.needed_by) == connected.get((s.name, p.name), set()), (s.name, p.name)
        users = {scen for (n, _), scens in connected.items() if n == s.name for scen in scens}
        assert users == set(s.scenarios), s.name


@pytest.mark.parametrize("slot_name", SLOT_NAMES)
def test_our_blocks_fill_their_slots(slot_name, build_block):
    for block in SHIPPED[slot_name]:
        md, _ = read_fmu(build_block(block))
        assert [f.message for f in check_ports(slot(slot_name), md)] == [], block


def test_fold_names_folds_arrays_one_line_each():
    names = [f"mean[{i}]" for i in range(1, 7)] + [f"P[{i},{j}]" for i in range(1, 7) for j in range(1, 4)]
    assert fold_names(names + ["alpha", "x[1]", "x[3]"]) == ["mean[1..6]", "P[1..6,1..3]", "alpha", "x[1]", "x[3]"]


def test_load_time_slot_check_names_what_is_missing(contract_build, foreign_fmus):
    system = cosim.load("pd")
    with pytest.raises(SystemStructureError,
                       match=r"component 'controller' \(cpd_missing_port.fmu\): does not fill the controller slot: "
                             r"no output 'tau\[2\]' \(Real, N.m: torque command of joint 2\)"):
        system.use("controller", foreign_fmus["cpd_missing_port"])
    with pytest.raises(SystemStructureError, match=r"'tau\[1\]' has unit 'N', the slot needs 'N.m'"):
        system.use("controller", foreign_fmus["cpd_wrong_unit"])
    with pytest.raises(SystemStructureError, match=r"no component 'controler' \(closest: controller\)"):
        system.use("controler", foreign_fmus["cpd"])


def test_use_rebinds_what_the_fmu_has_and_warns_one_line_per_parameter(contract_build, foreign_fmus):
    system = cosim.load("pd").set("controller.Kp[1]", 150.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SwapWarning)       # pd binds only Kp, Kv: cpd has both
        system.use("controller", foreign_fmus["cpd"])
    assert system.start_value("controller.Kv[2]") == 10.0 and system.start_value("controller.Kp[1]") == 150.0
    assert system.loaded.components[system.loaded.index("controller")].fmu.name == "cpd.fmu"
    nn = cosim.load("nn")
    with pytest.warns(SwapWarning, match=r"controller: cpd.fmu has no parameter theta0\[1..5\]: the system's "
                                         r"binding is not applied") as rec:
        nn.use("controller", foreign_fmus["cpd"])
    assert len(rec) == 1


def test_use_drops_optional_inputs_and_says_so(contract_build, foreign_fmus):
    system = cosim.load("fdi_model")
    with pytest.warns(SwapWarning) as rec:
        system.use("fdi", foreign_fmus["pythreshold"])
    notes = [str(w.message) for w in rec]
    assert "fdi: pythreshold.fmu has no input 'tau[1]': connection controller.tau[1] -> fdi.tau[1] dropped " \
           "(optional in the fdi slot)" in notes
    assert any("tau[2]" in n and "dropped" in n for n in notes)
    closed = cosim.load("fdi_closed_loop")
    with pytest.raises(SystemStructureError, match=r"connection fdi.zhat\[1\] -> controller.q\[1\]: component "
                                                   r"'fdi' has no variable 'zhat\[1\]'"):
        closed.use("fdi", foreign_fmus["pythreshold"])


def test_cli_run_use_prints_one_line_per_binding(contract_build, foreign_fmus, tmp_path, capsys):
    from cosim.cli import main

    out = tmp_path / "r.csv"
    assert main(["run", "nn", "--use", f"controller={foreign_fmus['cpd']}", "--stop-time", "0.1",
                 "--out", str(out)]) == 0
    err = capsys.readouterr().err.splitlines()
    assert f"armcosim: controller runs {foreign_fmus['cpd']}" in err
    assert [l for l in err if l.startswith("armcosim: note:")] == [
        "armcosim: note: controller: cpd.fmu has no parameter theta0[1..5]: the system's binding is not applied "
        "(the FMU keeps its own value)"]
    assert main(["run", "pd", "--use", "controller"]) == 1
    assert "--use 'controller': expected COMPONENT=FILE.fmu" in capsys.readouterr().err
