"""The CLI documents itself: every subcommand and option has help, and the help tells the truth.

Also the behaviour the issue asked for that a newcomer meets first: ``--plot`` does not eat
the scenario and is checked before the run, progress shows on a terminal and never in a
pipe, ``| head`` ends quietly, and one error handler serves every subcommand.
"""
from __future__ import annotations

import argparse
import fcntl
import os
import pty
import struct
import subprocess
import sys
import termios
import time

import pytest

from cosim.cli import build_parser, main, plot_names


def _subparsers(parser):
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action


def test_every_subcommand_has_a_help_line_and_a_description():
    sub = _subparsers(build_parser())
    helps = {a.dest: a.help for a in sub._choices_actions}
    missing = [name for name in sub.choices if not helps.get(name)]
    assert not missing, f"subcommands without a help line in `armcosim --help`: {missing}"
    bare = [name for name, p in sub.choices.items() if not p.description]
    assert not bare, f"subcommands without a description in `armcosim NAME --help`: {bare}"


def test_every_option_and_positional_has_help():
    sub = _subparsers(build_parser())
    missing = []
    for name, p in sub.choices.items():
        for a in p._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            if not a.help or a.help == argparse.SUPPRESS:
                missing.append(f"{name} {'/'.join(a.option_strings) or a.dest}")
    assert not missing, f"options without help: {missing}"


def test_every_subcommand_help_prints(capsys):
    sub = _subparsers(build_parser())
    for name in sub.choices:
        with pytest.raises(SystemExit) as exc:
            main([name, "--help"])
        assert exc.value.code == 0
        out = capsys.readouterr().out
        assert out.startswith(f"usage: armcosim {name}"), out[:200]


def test_plot_names_take_repeats_and_comma_lists_but_not_commas_inside_an_index():
    assert plot_names(["plant.q[1],trajectory.qd[1]", "plant.dq[1]"]) == \
        ["plant.q[1]", "trajectory.qd[1]", "plant.dq[1]"]
    assert plot_names(["fdi.V[1,2], fdi.T"]) == ["fdi.V[1,2]", "fdi.T"]
    assert plot_names(None) == []


def test_plot_does_not_eat_the_scenario():
    args = build_parser().parse_args(["run", "--plot", "plant.q[1]", "pd"])
    assert args.system == "pd" and args.plot == ["plant.q[1]"]


def test_an_unknown_plot_variable_is_one_line_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "r.csv"
    code = main(["run", "pd", "--plot", "plant.q[1],plant.qq[1]", "--out", str(out), "--stop-time", "0.05"])
    err = capsys.readouterr().err
    assert code == 1
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "--plot plant.qq[1]" in lines[0] and "closest: q[1]" in lines[0], err
    assert "running" not in err and not out.exists()    # nothing simulated, nothing written


def test_a_plot_goes_where_the_rule_says_and_is_not_blank(tmp_path, monkeypatch, capsys):
    """Outside a checkout (and without --plot-out) the plot goes to the per-user results directory."""
    from PIL import Image

    from cosim.locations import build_root

    monkeypatch.setenv("ARMCOSIM_BUILD", str(build_root().resolve()))   # keep this checkout's FMUs
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    code = main(["run", "pd", "--stop-time", "0.2", "--plot", "plant.q[1],trajectory.qd[1]",
                 "--plot", "controller.tau[1]"])
    assert code == 0, capsys.readouterr().err
    png = tmp_path / "data" / "armcosim" / "results" / "plots" / "pd.png"
    assert png.is_file() and not list(tmp_path.glob("*.png"))
    with Image.open(png) as im:
        assert im.size[0] > 600 and im.size[1] > 400
        assert len(im.convert("L").getcolors(maxcolors=1 << 16)) > 20      # not blank


def test_the_plot_panels_group_by_unit():
    from cosim.plot import unit_groups
    groups = unit_groups(["plant.q[1]", "trajectory.qd[1]", "controller.tau[1]", "fdi.alarm"],
                         {"plant.q[1]": "rad", "trajectory.qd[1]": "rad", "controller.tau[1]": "N.m"})
    assert groups == {"rad": ["plant.q[1]", "trajectory.qd[1]"], "N.m": ["controller.tau[1]"],
                      "": ["fdi.alarm"]}


# ---------------------------------------------------------------- progress
_PROGRESS = """
import sys, time
from cosim.observers import Progress
bar = Progress(1000, None)
for _ in range(10):
    time.sleep({pause})
    bar.update(100)
bar.close()
print("done", file=sys.stderr)
"""


def _run_on(stderr_kind: str, pause: float) -> str:
    code = _PROGRESS.format(pause=pause)
    if stderr_kind == "pipe":
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
        return p.stderr
    pid, fd = pty.fork()
    if pid == 0:                                      # child: stdio on an 80 x 24 pseudo-terminal
        fcntl.ioctl(0, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
        os.execv(sys.executable, [sys.executable, "-c", code])
    chunks = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            data = os.read(fd, 4096)
        except OSError:                               # the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.waitpid(pid, 0)
    return b"".join(chunks).decode(errors="replace")


def test_progress_shows_on_a_terminal_for_a_long_run():
    out = _run_on("tty", pause=0.35)                 # 3.5 s: past the delay
    assert "step" in out and "%" in out, out


def test_progress_stays_quiet_on_a_terminal_for_a_short_run():
    out = _run_on("tty", pause=0.01)
    assert "%" not in out and "done" in out, out


def test_progress_never_goes_into_a_pipe():
    out = _run_on("pipe", pause=0.35)
    assert out.strip() == "done", out


# ---------------------------------------------------------------- pipes and errors
def test_output_cut_by_a_closed_pipe_ends_quietly():
    """``armcosim ... | head``: no BrokenPipeError traceback, exit 141 like a program killed by SIGPIPE."""
    code = ("import sys\nfrom cosim.cli import main\n"
            "for _ in range(100000):\n    rc = main(['scenarios'])\n    if rc:\n        sys.exit(rc)\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.read(100)
    p.stdout.close()                                  # the reader goes away, as head does
    err = p.stderr.read().decode()
    rc = p.wait(timeout=120)
    assert "Traceback" not in err and "BrokenPipe" not in err, err
    assert rc == 141, (rc, err)


def test_every_workflow_error_is_a_cosim_error_and_a_value_error():
    from cosim.errors import CosimError
    from workflows import errors

    for name in errors.__all__:
        cls = getattr(errors, name)
        assert issubclass(cls, CosimError) and issubclass(cls, ValueError), name


def test_no_subcommand_carries_its_own_error_handler():
    """One handler in cosim.cli serves every subcommand: none prints 'armcosim: error' itself."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "workflows"
    offenders = [p.name for p in root.rglob("*.py") if 'print(f"armcosim: error' in p.read_text()]
    assert not offenders, offenders
