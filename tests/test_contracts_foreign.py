"""FMUs made elsewhere hold the slot contracts (check-block, the pytest plugin, --use), and
broken ones fail with the right message; the checker survives crashing and hanging FMUs.

The pythonfmu FMUs run in child processes here (check-block's child, ``armcosim run``):
their binary hosts Python inside the importing process, which this test process
should not share with them.
"""
import subprocess
import sys

import numpy as np
import pytest

import cosim
from cosim.check_block import ContractError, check_block
from cosim.cli import main

from test_contracts import contract_build  # noqa: F401  (the build root fixture)


def test_foreign_pd_controllers_pass(contract_build, foreign_fmus):  # noqa: F811
    for name in ("pypd", "cpd"):
        report = check_block("controller", foreign_fmus[name]).check()
        status = {r.name: r.status for r in report.results}
        assert status["behaviour"] == status["determinism"] == status["call-sequence"] == "pass", report.format()
    # the hand-written C FMU also checks states, refuses illegal calls and validates clean
    assert {r.name: r.status for r in report.results if r.status != "pass"} == {"parameters": "warn"}, \
        report.format()


def test_pythonfmu_threshold_detector_passes_and_says_what_it_cannot_see(contract_build, foreign_fmus):  # noqa: F811
    report = check_block("fdi", foreign_fmus["pythreshold"]).check()
    beh = report.result("behaviour")
    assert beh.status == "warn" and "never detected: z[2]" in beh.message, report.format()
    assert "false alarms on the fault-free lap 0.000" in beh.message
    assert report.result("host").status == "warn" and "needs a Python 3 interpreter" in report.result("host").message


@pytest.mark.parametrize("variant, check, message", [
    ("wrong_unit", "ports", r"ports: 'tau\[1\]' has unit 'N', the slot needs 'N.m'"),
    ("missing_port", "ports", r"ports: no output 'tau\[2\]' \(Real, N.m: torque command of joint 2\)"),
    ("crash", "call-sequence", r"call-sequence: the FMU crashed the process \(SIGSEGV\) in fmi2DoStep at t=0"),
    ("nan", "behaviour", r"behaviour: in our loop: component 'controller': output 'tau\[1\]' is nan at t=0"),
])
def test_broken_controllers_fail_with_the_right_message(variant, check, message, contract_build,  # noqa: F811
                                                        foreign_fmus):
    report = check_block("controller", foreign_fmus[f"cpd_{variant}"])
    assert not report.ok and report.result(check).status == "fail"
    with pytest.raises(ContractError, match=message):
        report.check()


def test_a_hanging_fmu_is_killed_and_the_rest_still_runs(contract_build, foreign_fmus):  # noqa: F811
    report = check_block("controller", foreign_fmus["cpd_hang"], timeout=3)
    with pytest.raises(ContractError, match=r"call-sequence: did not finish within 3 s \(hung\?\) in fmi2DoStep "
                                            r"at t=0; killed"):
        report.check()
    assert report.result("illegal-calls").status == "pass"     # ran in a fresh child after the kill


def test_our_blocks_pass_check_block(contract_build, build_block):  # noqa: F811
    for slot_name, block in (("plant", "arm2dof"), ("trajectory", "trajectory"), ("sensors", "sensors")):
        report = check_block(slot_name, build_block(block))
        assert [r for r in report.results if r.status not in ("pass", "skip")] == [], report.format()
    report = check_block("plant", build_block("pd"))
    assert report.result("ports").status == "fail" and report.result("behaviour").status == "skip"


def test_check_block_cli_report_and_exit_codes(contract_build, foreign_fmus, capsys):  # noqa: F811
    assert main(["check-block", "controller", str(foreign_fmus["cpd"])]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == f"check-block controller {foreign_fmus['cpd']}"
    assert "  PASS  behaviour      pd: max |qd - q| = " in out and "verdict: PASS (" in out
    assert main(["check-block", "controller", str(foreign_fmus["cpd_wrong_unit"])]) == 1
    out = capsys.readouterr().out
    assert "  FAIL  ports          'tau[1]' has unit 'N'" in out and "verdict: FAIL (" in out
    assert main(["check-block", "controller", "nope.fmu"]) == 1
    assert "armcosim: error: nope.fmu: FMU not found" in capsys.readouterr().err


def _run_cli(*args):
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True, timeout=300)


def _error_deg(res):
    return np.degrees(np.column_stack([res[f"trajectory.qd[{i}]"] - res[f"plant.q[{i}]"] for i in (1, 2)]))


def test_foreign_pd_tracks_like_ours_at_the_same_gains(contract_build, foreign_fmus, tmp_path):  # noqa: F811
    """pypd computes tau inside doStep (pythonfmu), so the torque applied over [t, t+h] is the one of
    the inputs at t-h: one communication step (1 ms) of delay. Our PD under the Jacobi master has exactly
    that delay (every connection one step late), so the two agree bit for bit; against our PD under
    Gauss-Seidel the delay moves the error by at most 0.1 deg (measured 0.069 / 0.029 deg, i.e. 1 % of the
    13.3 deg peak). cpd is algebraic in its inputs like ours: same tracking to rounding."""
    gs, jacobi = cosim.load("pd").simulate(progress=False), cosim.load("pd").simulate(algorithm="jacobi",
                                                                                          progress=False)
    out = tmp_path / "pypd.csv"
    proc = _run_cli("run", "pd", "--use", f"controller={foreign_fmus['pypd']}", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    theirs = cosim.read_results(out)
    np.testing.assert_array_equal(_error_deg(theirs), _error_deg(jacobi))
    assert np.max(np.abs(_error_deg(theirs) - _error_deg(gs))) <= 0.1
    c = cosim.load("pd").use("controller", foreign_fmus["cpd"]).simulate(progress=False)
    np.testing.assert_allclose(_error_deg(c), _error_deg(gs), rtol=0, atol=1e-9)


def test_foreign_detector_runs_in_fdi_paper_via_use(contract_build, foreign_fmus, tmp_path):  # noqa: F811
    out = tmp_path / "det.csv"
    proc = _run_cli("run", "fdi_paper", "--use", f"fdi={foreign_fmus['pythreshold']}", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert f"armcosim: fdi runs {foreign_fmus['pythreshold']}" in proc.stderr.splitlines()
    r = cosim.read_results(out)
    active = r["sensors.fault_active[4]"] > 0
    alarmed = active & (r["fdi.alarm"] > 0)
    assert np.mean(alarmed[active]) > 0.9 and np.mean(r["fdi.sensor"][alarmed] == 4) > 0.85


def test_pytest_plugin_runs_the_same_checks_as_items(contract_build, foreign_fmus, tmp_path):  # noqa: F811
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path),
                           "--armcosim-block", f"controller={foreign_fmus['cpd']}",
                           "--armcosim-block", f"controller={foreign_fmus['cpd_missing_port']}"],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    out = proc.stdout
    assert proc.returncode == 1, out
    assert "1 failed, 17 passed, 2 skipped" in out, out
    assert "FAILED ::armcosim-block[controller:cpd_missing_port.fmu]::ports" in out
    assert "cpd_missing_port.fmu does not fill the controller slot: ports: no output 'tau[2]'" in out


@pytest.mark.parametrize("slot_name, block", [("controller", "pd"), ("plant", "arm2dof"), ("sensors", "sensors"),
                                              ("fdi", "fdi_model")])
def test_our_fmi3_blocks_pass_check_block_in_fmi3_words(contract_build, build3, slot_name, block):  # noqa: F811
    report = check_block(slot_name, build3(block))
    assert [r for r in report.results if r.status not in ("pass", "skip", "warn")] == [], report.format()
    for name in ("call-sequence", "illegal-calls", "state"):
        assert report.result(name).status == "pass", report.format()
    illegal = report.result("illegal-calls").message
    assert "fmi3DoStep before initialization (Error)" in illegal and "fmi2" not in illegal


def test_an_fmi3_description_over_an_fmi2_binary_fails_naming_the_fmi3_functions(contract_build, build3,  # noqa: F811
                                                                                   build_block, tmp_path):
    import zipfile
    three, two = build3("pd"), build_block("pd")
    broken = tmp_path / "pd_fmi2_binary.fmu"
    with zipfile.ZipFile(three) as z3, zipfile.ZipFile(two) as z2, zipfile.ZipFile(broken, "w") as out:
        so2 = next(n for n in z2.namelist() if n.startswith("binaries/") and n.endswith(".so"))
        for n in z3.namelist():
            data = z3.read(n)
            if n.startswith("binaries/") and n.endswith(".so"):
                data = z2.read(so2)
            out.writestr(n, data)
    report = check_block("controller", broken)
    archive = report.result("archive")
    assert archive.status == "fail" and report.result("call-sequence").status == "skip"
    assert "does not export fmi3InstantiateCoSimulation" in archive.message, archive.message


def test_probe_messages_of_an_fmi3_binary_use_fmi3_names():
    from cosim.fmi_probe import Binary3
    say = Binary3.say
    assert say(None, "fmi2DoStep returned status 7 (not an fmi2Status) at t=0 (x)") == \
        "fmi3DoStep returned status 7 (not an fmi3Status) at t=0 (x)"
    assert say(None, "fmi2GetReal of an unknown value reference; FMI 2 forbids them; importers expect fmi2Error") == \
        "fmi3GetFloat64 of an unknown value reference; FMI 3 forbids them; importers expect fmi3Error"
    assert say(None, "after fmi2SetFMUstate, canGetAndSetFMUstate") == "after fmi3SetFMUState, canGetAndSetFMUState"
