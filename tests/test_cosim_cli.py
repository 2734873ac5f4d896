"""The armcosim CLI: thin layer over the API, one-line errors, exit codes."""

import subprocess
import sys

import pytest

import cosim
from cosim.cli import main
from tiny_systems import system_file


def test_scenarios_lists_all(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [l.split()[0] for l in out] == ["pd", "ct_exact", "ct_mismatch", "adaptive", "nn", "fdi_paper",
                                          "fdi_model", "fdi_closed_loop"]


def test_run_with_set_out_and_plot(tmp_path, tiny_fmus, capsys):  # noqa: F811
    p = system_file(tmp_path / "s.ssd", tiny_fmus, {"r": "ramp", "g": "gain"}, ["r.y -> g.u"], stop=0.1)
    out = tmp_path / "r.csv"
    code = main(["run", str(p), "--set", "g.k=3", "--out", str(out), "--stop-time", "0.05",
                 "--plot", "g.y", "--plot-out", str(tmp_path / "p.png"), "--timing"])
    assert code == 0
    r = cosim.read_results(out)
    assert r["g.y"][-1] == pytest.approx(0.15) and r.time[-1] == 0.05
    assert (tmp_path / "p.png").stat().st_size > 1000
    err = capsys.readouterr().err
    assert "6 rows x 2 columns" in err and "component" in err


@pytest.mark.parametrize("args, msg", [
    (["run", "nope.ssd"], "armcosim: error: nope.ssd: system structure file not found"),
    (["run", "pdd"], "armcosim: error: unknown scenario 'pdd' (closest: pd)"),
])
def test_user_errors_are_one_line(args, msg, capsys):
    assert main(args) == 1
    err = [l for l in capsys.readouterr().err.splitlines() if "warning" not in l]
    assert len(err) == 1 and err[0].startswith(msg)


def test_bad_set_and_multi_problem_one_line(tmp_path, tiny_fmus, capsys):  # noqa: F811
    p = system_file(tmp_path / "s.ssd", tiny_fmus, {"r": "ramp", "g": "gain"}, ["r.yy -> g.u", "r.y -> g.k"])
    assert main(["run", str(p)]) == 1
    err = [l for l in capsys.readouterr().err.splitlines() if "warning" not in l]
    assert len(err) == 1 and "2 problems:" in err[0] and "'yy' (closest: y)" in err[0]
    p = system_file(tmp_path / "t.ssd", tiny_fmus, {"g": "gain"}, [])
    assert main(["run", str(p), "--set", "g.k"]) == 1
    assert "expected COMPONENT.VARIABLE=VALUE" in capsys.readouterr().err


def test_python_m_cosim(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "cosim", "scenarios"], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.startswith("pd ")


def test_ctrl_c_flushes_and_exits_130(tmp_path, tiny_fmus):  # noqa: F811
    import signal
    import time

    p = system_file(tmp_path / "s.ssd", tiny_fmus, {"r": "ramp", "g": "gain"}, ["r.y -> g.u"], stop=2000.0,
                    step=0.001)
    out = tmp_path / "part.csv"
    proc = subprocess.Popen([sys.executable, "-m", "cosim", "run", str(p), "--python", "--out", str(out)],
                            stderr=subprocess.PIPE, text=True)
    seen = []
    for line in proc.stderr:             # wait until the run has started
        seen.append(line)
        if ": running (" in line:
            break
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    err = "".join(seen) + err
    assert proc.returncode == 130, err
    assert "interrupted at t=" in err
    r = cosim.read_results(out)
    assert 0 < len(r) < 2000001 and r.time[-1] > 0
