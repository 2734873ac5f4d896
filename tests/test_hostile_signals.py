"""Hostile inputs that need a process of their own: signals, concurrent writers, crashes.

Part of the hostile-input corpus (see tests/test_hostile.py). A long run (10^7
points) is started with ``python -m cosim``; after it has written rows, it is
sent SIGINT, SIGTERM or two SIGINTs. Every case asserts the exit code, no
traceback, how long the process took to exit, and that ``--out`` holds a
complete, readable file with the rows computed so far.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

import cosim
from cosim.signals import Terminated
from tiny_systems import system_file

#: Ctrl-C must end a run within a second; the bound leaves room for a busy 2-core machine.
EXIT_WITHIN = 1.0
SLACK = 1.0


@pytest.fixture(scope="module")
def long_system(tiny_fmus, tmp_path_factory):
    d = tmp_path_factory.mktemp("signals")
    return system_file(d / "long.ssd", tiny_fmus, {"r": "ramp", "g": "gain"}, ["r.y -> g.u"], stop=10_000.0,
                       step=0.001)


def start(args, cwd):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "cosim", *map(str, args)], stderr=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, text=True, cwd=cwd, env=env)
    seen = []
    for line in proc.stderr:            # wait until the run has started
        seen.append(line)
        if ": running (" in line:
            break
    return proc, seen


def wait_for_rows(out: Path, timeout=20.0):
    """Until the run has streamed rows into its temporary file."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        parts = list(out.parent.glob(f".{out.name}.*.part"))
        if parts and parts[0].stat().st_size > 10_000:
            return
        time.sleep(0.05)
    raise AssertionError("the run wrote no rows")


def stop(proc, seen, signals, gap=0.0):
    t0 = time.monotonic()
    for sig in signals:
        proc.send_signal(sig)
        if gap:
            time.sleep(gap)
    _, err = proc.communicate(timeout=60)
    return time.monotonic() - t0, "".join(seen) + err


def readable(out: Path):
    res = cosim.read_results(out)
    assert len(res) > 0 and res.time[0] == 0.0
    assert (res.time[1:] > res.time[:-1]).all()                  # every row once, in order
    assert res["g.y"][-1] == pytest.approx(2.0 * res.time[-1])   # the last row is whole
    leftovers = list(out.parent.glob(f".{out.name}.*"))
    assert not leftovers, leftovers
    return res


@pytest.mark.parametrize("loop, suffix, sig, code, word", [
    ("native", ".csv", signal.SIGINT, 130, "interrupted"),
    ("native", ".parquet", signal.SIGINT, 130, "interrupted"),
    ("python", ".csv", signal.SIGINT, 130, "interrupted"),
    ("native", ".csv", signal.SIGTERM, 143, "terminated (SIGTERM)"),
    ("python", ".parquet", signal.SIGTERM, 143, "terminated (SIGTERM)"),
])
def test_a_signal_stops_the_run_at_once_and_keeps_a_readable_file(long_system, tmp_path, loop, suffix, sig, code,
                                                                   word):
    out = tmp_path / f"r{suffix}"
    proc, seen = start(["run", long_system, "--out", out] + (["--python"] if loop == "python" else []), tmp_path)
    wait_for_rows(out)
    took, err = stop(proc, seen, [sig])
    assert proc.returncode == code, err
    assert "Traceback" not in err and f"armcosim: {word} at t=" in err and str(out) in err
    res = readable(out)
    assert f"{len(res)} rows" in err
    assert took < EXIT_WITHIN + SLACK, f"took {took:.2f} s to exit"


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_a_second_ctrl_c_still_leaves_a_readable_file(long_system, tmp_path, suffix):
    out = tmp_path / f"r{suffix}"
    proc, seen = start(["run", long_system, "--out", out], tmp_path)
    wait_for_rows(out)
    took, err = stop(proc, seen, [signal.SIGINT, signal.SIGINT, signal.SIGINT], gap=0.02)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    readable(out)
    assert took < EXIT_WITHIN + SLACK


def test_sigterm_before_the_run_starts_is_one_line(tmp_path, long_system):
    proc = subprocess.Popen([sys.executable, "-m", "cosim", "run", str(long_system), "--out", str(tmp_path / "r.csv")],
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    time.sleep(0.3)      # still importing or loading
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode in (143, -signal.SIGTERM), err    # before the handler is installed: killed
    assert "Traceback" not in err


def test_three_runs_writing_one_output_do_not_collide(tiny_fmus, tmp_path):
    p = system_file(tmp_path / "s.ssd", tiny_fmus, {"r": "ramp", "g": "gain"}, ["r.y -> g.u"], stop=20.0,
                    step=0.001)
    out = tmp_path / "shared.csv"
    procs = [subprocess.Popen([sys.executable, "-m", "cosim", "run", str(p), "--out", str(out), "--set", f"g.k={k}"],
                              stderr=subprocess.PIPE, text=True, cwd=tmp_path) for k in (1, 2, 3)]
    errs = [proc.communicate(timeout=120)[1] for proc in procs]
    assert [proc.returncode for proc in procs] == [0, 0, 0], errs
    res = cosim.read_results(out)
    assert len(res) == 20_001
    k = res["g.y"][-1] / res.time[-1]
    assert k in (1.0, 2.0, 3.0) and all(res["g.y"] == k * res.time)   # one whole run, not a mix
    assert sorted(x.name for x in tmp_path.iterdir()) == ["s.ssd", "shared.csv"]


def _truncated_fmu(src, dst):
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for info in zi.infolist():
            data = zi.read(info)
            zo.writestr(info.filename, data[:len(data) // 2] if info.filename.startswith("binaries/") else data)
    return dst


@pytest.mark.parametrize("command", ["run", "validate"])
def test_a_truncated_binary_is_a_line_not_a_crash(tiny_fmus, tmp_path, command):
    """dlopen of a truncated library used to end the process with SIGBUS."""
    fmu = _truncated_fmu(tiny_fmus["gain"], tmp_path / "gain.fmu")
    fmus = {**tiny_fmus, "gain": fmu}
    target = system_file(tmp_path / "s.ssd", fmus, {"r": "ramp", "g": "gain"}, ["r.y -> g.u"]) if command == "run" \
        else fmu
    proc = subprocess.run([sys.executable, "-m", "cosim", command, str(target)], capture_output=True, text=True,
                          cwd=tmp_path, timeout=120)
    assert proc.returncode == 1, proc
    assert "Traceback" not in proc.stderr and "gain.fmu" in proc.stderr and "truncated" in proc.stderr


@pytest.mark.parametrize("signalled", [KeyboardInterrupt, Terminated])
def test_a_signal_while_a_command_is_imported_stops_the_program(monkeypatch, capsys, signalled):
    """Python 3.11 wraps an exception raised while a class's descriptors are set up (a dataclass
    field's __set_name__) in a RuntimeError: a SIGTERM landing there while the campaign command
    was imported made it "unavailable" and the run went on (exit 0)."""
    from importlib import metadata

    from cosim import cli

    class Field:
        def __set_name__(self, owner, name):
            raise signalled("signal")

    class EntryPoint:
        name = "campaign"

        def load(self):
            class Metrics:          # noqa: F841 - the class statement is what raises
                rules = Field()

    monkeypatch.setattr(metadata, "entry_points", lambda group: [EntryPoint()])
    code = cli.main(["scenarios"])
    err = capsys.readouterr().err
    assert code == (143 if signalled is Terminated else 130)
    assert "unavailable" not in err and "Traceback" not in err


def test_a_wrapped_signal_anywhere_in_the_cli_is_an_interrupt(monkeypatch, capsys):
    """The same wrapped SIGTERM outside the guarded command loop (e.g. while a built-in command's
    module is imported) exits 143 with one line, not a traceback; other errors still propagate."""
    from cosim import cli

    def wrapped(*_):
        try:
            raise Terminated("signal")
        except Terminated as exc:
            raise RuntimeError("Error calling __set_name__") from exc

    monkeypatch.setattr(cli, "build_parser", wrapped)
    assert cli.main(["scenarios"]) == 143
    assert capsys.readouterr().err.strip() == "armcosim: terminated (SIGTERM)"

    def broken(*_):
        raise RuntimeError("a bug")

    monkeypatch.setattr(cli, "build_parser", broken)
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["scenarios"])
