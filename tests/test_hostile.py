"""Hostile inputs at every edge: one line naming the culprit, a non-zero exit, no traceback,
and the rows computed so far kept.

Each case builds a bad input (command line, output path, system file, FMU,
connection, parameter set, archive, environment, any subcommand) and calls
``cosim.cli.main`` in this process with stderr captured. Every case asserts

- the exit code (1 for a bad file, system or value; 2 for a bad command line),
- no traceback on stderr,
- exactly one error line, naming the culprit (file, component, variable, option),
- for a run that fails after it started: the rows recorded so far are in ``--out``.

Signals, concurrent writers and crashes need their own processes:
``tests/test_hostile_signals.py``.
"""
from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import struct
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import pytest

import cosim
from cosim.cli import main
from tiny_systems import system_file


# --------------------------------------------------------------------------- harness

@dataclass
class Expect:
    """What a hostile case must produce."""

    names: list            # substrings the error line must contain
    code: int = 1
    rows: int | None = None    # a run that failed after it started keeps this many rows in --out
    out: str | None = None     # where those rows are


@dataclass
class Case:
    category: str
    name: str
    make: object            # (world, tmp) -> (argv, Expect)
    env: dict = field(default_factory=dict)

    @property
    def id(self):
        return f"{self.category}:{self.name}"


CASES: list[Case] = []


def case(category, name, env=None):
    def register(fn):
        CASES.append(Case(category, name, fn, env or {}))
        return fn
    return register


def cases(category, table, env=None):
    """Register one case per (name, maker) pair."""
    for name, fn in table:
        CASES.append(Case(category, name, fn, env or {}))


def run_cli(argv):
    err = io.StringIO()
    out = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:   # argparse's --help and friends
            code = exc.code
    return code, out.getvalue(), err.getvalue()


def check(code, stderr, expect: Expect):
    assert "Traceback" not in stderr, stderr
    assert code == expect.code, f"exit {code}, expected {expect.code}: {stderr}"
    errors = [line for line in stderr.splitlines() if "error:" in line]
    assert len(errors) == 1, stderr
    for name in expect.names:
        assert str(name) in errors[0], f"{name!r} not in {errors[0]!r}"
    if expect.rows is not None:
        res = cosim.read_results(expect.out)
        assert len(res) == expect.rows, (len(res), expect.rows)


# --------------------------------------------------------------------------- the world

@dataclass
class World:
    fmus: dict
    dir: Path
    ssd: Path           # r (ramp) -> g (gain), 1 s at 10 ms
    ssp: Path           # the same, exported with g.k = 3 bound (resources/g.ssv)
    build: Path         # a build root with the shipped FMUs and stand-in parameter sets

    def system(self, path, components=None, connections=None, **kw) -> Path:
        return system_file(path, self.fmus, components or {"r": "ramp", "g": "gain"},
                           ["r.y -> g.u"] if connections is None else connections, **kw)


@pytest.fixture(scope="module")
def world(tiny_fmus, tmp_path_factory):
    from tiny_systems import standin_build
    d = tmp_path_factory.mktemp("hostile")
    ssd = system_file(d / "s.ssd", tiny_fmus, {"r": "ramp", "g": "gain"}, ["r.y -> g.u"], stop=1.0)
    ssp = cosim.load(ssd).set("g.k", 3.0).export(d / "s.ssp")
    build = standin_build(d / "build", names=("trajectory", "pd", "computed_torque", "adaptive", "arm2dof",
                                              "sensors", "fdi_pca", "fdi_model"))
    return World(dict(tiny_fmus), d, ssd, ssp, build)


@pytest.mark.parametrize("c", CASES, ids=lambda c: c.id)
def test_hostile_input(c, world, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("ARMCOSIM_BUILD", str(world.build))
    for key, value in c.env.items():
        monkeypatch.setenv(key, str(value).replace("{tmp}", str(tmp_path)))
    argv, expect = c.make(world, tmp_path)
    code, _, err = run_cli(argv)
    check(code, err, expect)


def test_the_corpus_is_large_and_covers_every_category():
    cats = {c.category for c in CASES}
    assert len(CASES) >= 150, len(CASES)
    assert {"cli", "output", "ssd", "connection", "fmu", "binary", "ssv", "ssp", "env", "command",
            "run-failure"} <= cats, cats


# --------------------------------------------------------------------------- helpers

def write(path: Path, text) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


def rezip(src, dst, edit=None, drop=(), add=None, stored=()):
    """Copy the zip ``src`` to ``dst``, ``edit(name, data) -> data`` on every member."""
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zo:
        for info in zi.infolist():
            if info.filename in drop:
                continue
            data = zi.read(info)
            if edit is not None:
                data = edit(info.filename, data)
            zo.writestr(info.filename, data,
                        compress_type=zipfile.ZIP_STORED if info.filename in stored else zipfile.ZIP_DEFLATED)
        for name, data in (add or {}).items():
            zo.writestr(name, data)
    return Path(dst)


def edit_xml(src, dst, old, new):
    def edit(name, data):
        if name == "modelDescription.xml":
            assert old.encode() in data, old
            return data.replace(old.encode(), new.encode(), 1)
        return data
    return rezip(src, dst, edit)


def edit_binary(src, dst, fn):
    return rezip(src, dst, lambda name, data: fn(data) if name.startswith("binaries/") else data)


def patch_central(path, member, offset, fmt, value):
    """Overwrite a field of ``member``'s central-directory entry (offset from its signature)."""
    data = bytearray(Path(path).read_bytes())
    pos = 0
    while True:
        pos = data.index(b"PK\x01\x02", pos)
        n = struct.unpack_from("<H", data, pos + 28)[0]
        if data[pos + 46:pos + 46 + n].decode() == member:
            struct.pack_into(fmt, data, pos + offset, value)
            Path(path).write_bytes(bytes(data))
            return path
        pos += 4


def corrupt_member(path, member):
    """Flip a byte inside a stored member's data: its CRC no longer matches."""
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(member)
        payload = zf.read(member)
    data = bytearray(Path(path).read_bytes())
    start = data.index(payload[:64], info.header_offset)
    data[start + len(payload) // 2] ^= 0xFF
    Path(path).write_bytes(bytes(data))
    return path


def gain_with(w, inner: str) -> str:
    """The world's .ssd text with XML ``inner`` inside the gain's ssd:Component."""
    return w.ssd.read_text().replace(f'source="{w.fmus["gain"]}" />',
                                     f'source="{w.fmus["gain"]}">{inner}</ssd:Component>', 1)


def with_fmu(world, tmp, fmu_path, comp="g", key="gain"):
    """A system ramp -> gain with the gain's FMU replaced by ``fmu_path``."""
    fmus = dict(world.fmus)
    fmus[key] = fmu_path
    return system_file(tmp / "sys.ssd", fmus, {"r": "ramp", comp: key}, [f"r.y -> {comp}.u"], stop=0.1)


def ssd_replacing(world, tmp, old, new, name="bad.ssd"):
    text = world.ssd.read_text()
    assert old in text, old
    return write(tmp / name, text.replace(old, new, 1))


RUN = "run"


# --------------------------------------------------------------------------- command line (run)

def _run_opts(*opts, names, code=1):
    return lambda w, t: ([RUN, w.ssd, *opts], Expect(names, code))


cases("cli", [
    ("stop-time nan", _run_opts("--stop-time", "nan", names=["stop time nan", "s.ssd"])),
    ("stop-time inf", _run_opts("--stop-time", "inf", names=["stop time inf"])),
    ("stop-time -inf", _run_opts("--stop-time=-inf", names=["stop time -inf"])),
    ("stop-time 1e12", _run_opts("--stop-time", "1e12", names=["stop time 1e+12", "nanosecond"])),
    ("stop-time 1e300", _run_opts("--stop-time", "1e300", names=["stop time 1e+300"])),
    ("stop-time negative", _run_opts("--stop-time", "-1", names=["stop time -1 is not after start time 0"])),
    ("stop-time zero", _run_opts("--stop-time", "0", names=["stop time 0 is not after start time 0"])),
    ("stop-time not a number", _run_opts("--stop-time", "abc", names=["--stop-time", "abc"], code=2)),
    ("stop-time empty", _run_opts("--stop-time", "", names=["--stop-time"], code=2)),
    ("stop-time huge run", _run_opts("--stop-time", "4e9", "--step", "0.001", names=["GiB", "record fewer"])),
    ("stop-time off grid", _run_opts("--stop-time", "0.015", names=["not a whole number of base steps"])),
    ("step nan", _run_opts("--step", "nan", names=["step size nan"])),
    ("step inf", _run_opts("--step", "inf", names=["step size inf"])),
    ("step zero", _run_opts("--step", "0", names=["step size 0.0 is not positive"])),
    ("step negative", _run_opts("--step", "-0.01", names=["step size -0.01 is not positive"])),
    ("step below 1 ns", _run_opts("--step", "1e-12", names=["below 1 ns"])),
    ("step 1e300", _run_opts("--step", "1e300", names=["step size 1e+300"])),
    ("step not a number", _run_opts("--step", "fast", names=["--step", "fast"], code=2)),
    ("algorithm unknown", _run_opts("--algorithm", "newton", names=["--algorithm", "newton"], code=2)),
    ("option unknown", _run_opts("--stoptime", "1", names=["--stoptime"], code=2)),
    ("option missing value", _run_opts("--out", names=["--out"], code=2)),
    ("record-every zero", _run_opts("--record-every", "0", names=["record_every must be a positive integer, not 0"])),
    ("record-every negative", _run_opts("--record-every", "-3", names=["record_every", "-3"])),
    ("record-every not a number", _run_opts("--record-every", "1.5", names=["--record-every", "1.5"], code=2)),
    ("plot unknown variable", _run_opts("--plot", "g.yy", names=["'yy'", "closest: y"])),
    ("plot not component.variable", _run_opts("--plot", "gy", names=["'gy'", "COMPONENT.VARIABLE"])),
])


@case("cli", "run without a system")
def _(w, t):
    return [RUN], Expect(["required: SCENARIO|FILE.ssd|FILE.ssp"], 2)


@case("cli", "no command")
def _(w, t):
    return [], Expect(["COMMAND"], 2)


@case("cli", "unknown command")
def _(w, t):
    return ["simulate", "pd"], Expect(["simulate"], 2)


@case("cli", "unknown scenario")
def _(w, t):
    return [RUN, "pdd"], Expect(["unknown scenario 'pdd'", "closest: pd"])


@case("cli", "scenario with a slash")
def _(w, t):
    return [RUN, "x/pd"], Expect(["unknown scenario 'x/pd'"])


def _set(text, names):
    return lambda w, t: ([RUN, w.ssd, "--set", text], Expect(names))


cases("cli", [
    ("set without =", _set("g.k", ["--set 'g.k'", "COMPONENT.VARIABLE=VALUE"])),
    ("set without component", _set("k=3", ["'k'", "COMPONENT.VARIABLE"])),
    ("set unknown component", _set("gg.k=3", ["no component 'gg'", "closest: g"])),
    ("set unknown variable", _set("g.kk=3", ["component 'g' has no variable 'kk'", "closest: k"])),
    ("set an output", _set("g.y=3", ["g.y is output", "only parameters and inputs"])),
    ("set Real not a number", _set("g.k=three", ["'three' is not a valid Real for 'k'"])),
    ("set Real nan", _set("g.k=nan", ["nan is not a finite number for 'k'"])),
    ("set Real inf", _set("g.k=inf", ["inf is not a finite number for 'k'"])),
    ("set Real -inf", _set("g.k=-inf", ["-inf is not a finite number for 'k'"])),
    ("set Real empty", _set("g.k=", ["'' is not a valid Real for 'k'"])),
    ("set input not a number", _set("g.u=1,5", ["'1,5' is not a valid Real for 'u'"])),
])


def _set_fdi(text, names):
    return lambda w, t: (["run", "fdi_paper", "--stop-time", "0.01", "--set", text], Expect(names))


cases("cli", [
    ("set Integer seed too large", _set_fdi("sensors.seed=99999999999",
                                            ["99999999999 is outside the range of an FMI Integer", "'seed'"])),
    ("set Integer seed too small", _set_fdi("sensors.seed=-99999999999", ["-99999999999", "'seed'"])),
    ("set Integer not whole", _set_fdi("sensors.seed=1.5", ["'1.5' is not a valid Integer for 'seed'"])),
    ("set Integer hex", _set_fdi("sensors.seed=0x10", ["'0x10' is not a valid Integer"])),
    ("set Integer out of range by checks", _set_fdi("sensors.seed=-1", ["sensors: seed=-1", "sensors"])),
    ("set Boolean maybe", _set_fdi("fdi.accommodate=maybe", ["'maybe' is not a valid Boolean for 'accommodate'"])),
    ("set Boolean number", _set_fdi("fdi.accommodate=2", ["'2' is not a valid Boolean"])),
    ("set Integer fault kind", _set_fdi("sensors.fault[1].kind=9", ["fault[1].kind=9"])),
    ("set sample period zero", _set_fdi("sensors.Ts=0", ["Ts"])),
])


def _set_pd(text, names):
    return lambda w, t: (["run", "pd", "--stop-time", "0.01", "--set", text], Expect(names))


cases("cli", [
    ("set plant mass negative", _set_pd("plant.m1=-1", ["component 'plant'", "arm2dof: m1=-1 kg must be positive"])),
    ("set plant mass zero", _set_pd("plant.m2=0", ["arm2dof: m2=0 kg must be positive"])),
    ("set plant length zero", _set_pd("plant.l1=0", ["arm2dof: l1=0 m must be positive"])),
    ("set plant length negative", _set_pd("plant.l2=-2", ["arm2dof: l2=-2 m must be positive"])),
    ("set trajectory length zero", _set_pd("trajectory.l1=0", ["trajectory: l1=0 m must be positive"])),
    ("set trajectory off workspace", _set_pd("trajectory.a=5", ["leaves the workspace"])),
    ("set trajectory elbow", _set_pd("trajectory.elbow=0.5", ["elbow=0.5 must be +1 or -1"])),
    ("set solver step zero", _set_pd("plant.solver_step=0", ["solver_step must be > 0"])),
    ("set solver step tiny", _set_pd("plant.solver_step=1e-300", ["RK4 substeps", "solver_step"])),
])


@case("cli", "set computed torque mass negative")
def _(w, t):
    return ["run", "ct_exact", "--stop-time", "0.01", "--set", "controller.m1_hat=-2"], \
        Expect(["computed_torque: m1_hat=-2 kg must be positive"])


@case("cli", "set computed torque mass scale zero")
def _(w, t):
    return ["run", "ct_mismatch", "--stop-time", "0.01", "--set", "controller.mass_scale=0"], \
        Expect(["mass_scale=0"])


# --------------------------------------------------------------------------- output paths

def _out(option, value, names, code=1, cmd=None):
    def make(w, t):
        v = value.replace("{tmp}", str(t))
        argv = cmd(w, t) if cmd else [RUN, w.ssd]
        return [*argv, option, v], Expect(names, code)
    return make


def _dir(t, name="adir"):
    (t / name).mkdir(exist_ok=True)
    return t / name


def _file(t, name="afile"):
    return write(t / name, "x")


cases("output", [
    ("run --out .txt", _out("--out", "{tmp}/r.txt", ["--out", "r.txt", "unknown extension '.txt'", ".csv"])),
    ("run --out no extension", _out("--out", "{tmp}/results", ["unknown extension '(none)'"])),
    ("run --out .CSV.bak", _out("--out", "{tmp}/r.csv.bak", ["'.bak'"])),
    ("run --out /proc", _out("--out", "/proc/self/x.csv", ["/proc/self/x.csv"])),
    ("run --plot-out .jpg", _out("--plot-out", "{tmp}/p.jpg", ["--plot-out", "'.jpg'", ".png"])),
    ("run --plot-out no extension", _out("--plot-out", "{tmp}/plot", ["--plot-out", "'(none)'"])),
    ("export --out .zip", _out("--out", "{tmp}/s.zip", ["'.zip'", ".ssp"], cmd=lambda w, t: ["export", w.ssd])),
    ("train --out .txt", _out("--out", "{tmp}/t.txt", ["train", "'.txt'", ".ssv"], cmd=lambda w, t: ["train"])),
    ("train --plot .gif", _out("--plot", "{tmp}/p.gif", ["train", "'.gif'"], cmd=lambda w, t: ["train"])),
    ("fit-fdi --out .csv", _out("--out", "{tmp}/f.csv", ["fit-fdi", "'.csv'", ".ssv"], cmd=lambda w, t: ["fit-fdi"])),
    ("fit-fdi --model-out none", _out("--model-out", "{tmp}/m", ["--model-out"], cmd=lambda w, t: ["fit-fdi"])),
])


def _out_at(option, where, names, cmd=None):
    """``where(tmp)`` -> the path given to ``option``."""
    def make(w, t):
        argv = cmd(w, t) if cmd else [RUN, w.ssd]
        return [*argv, option, where(t)], Expect(names)
    return make


cases("output", [
    ("run --out is a directory", _out_at("--out", lambda t: _dir(t, "r.csv"), ["r.csv", "is a directory"])),
    ("run --out parent is a file", _out_at("--out", lambda t: _file(t) / "r.csv", ["afile is a file"])),
    ("run --out grandparent is a file", _out_at("--out", lambda t: _file(t) / "d" / "r.csv", ["afile is a file"])),
    ("run --plot-out is a directory", _out_at("--plot-out", lambda t: _dir(t, "p.png"), ["p.png", "is a directory"])),
    ("run --plot-out parent is a file", _out_at("--plot-out", lambda t: _file(t) / "p.png", ["afile is a file"])),
    ("export --out is a directory", _out_at("--out", lambda t: _dir(t, "x.ssp"), ["x.ssp", "is a directory"],
                                            cmd=lambda w, t: ["export", w.ssd])),
    ("export --out parent is a file", _out_at("--out", lambda t: _file(t) / "x.ssp", ["afile is a file"],
                                              cmd=lambda w, t: ["export", w.ssd])),
    ("train --out is a directory", _out_at("--out", lambda t: _dir(t, "x.ssv"), ["train", "is a directory"],
                                           cmd=lambda w, t: ["train"])),
    ("train --out parent is a file", _out_at("--out", lambda t: _file(t) / "x.ssv", ["train", "afile is a file"],
                                             cmd=lambda w, t: ["train"])),
    ("fit-fdi --out is a directory", _out_at("--out", lambda t: _dir(t, "x.ssv"), ["fit-fdi", "is a directory"],
                                             cmd=lambda w, t: ["fit-fdi"])),
    ("reproduce --out is a file", _out_at("--out", _file, ["reproduce", "afile", "is a file"],
                                          cmd=lambda w, t: ["reproduce"])),
    ("reproduce --out under a file", _out_at("--out", lambda t: _file(t) / "r", ["reproduce", "afile is a file"],
                                             cmd=lambda w, t: ["reproduce"])),
    ("campaign --out is a file", _out_at("--out", _file, ["campaign", "afile", "is a file"],
                                         cmd=lambda w, t: ["campaign"])),
    ("build --out is a file", _out_at("--out", _file, ["build", "afile", "is a file"],
                                      cmd=lambda w, t: ["build", "pd"])),
])


def test_a_missing_output_directory_is_created_and_said(world, tmp_path):
    out = tmp_path / "new" / "sub" / "r.csv"
    code, _, err = run_cli([RUN, world.ssd, "--out", out, "--stop-time", "0.05"])
    assert code == 0 and "Traceback" not in err
    assert f"armcosim: creating directory {out.parent}" in err
    assert len(cosim.read_results(out)) == 6
    assert [p.name for p in out.parent.iterdir()] == ["r.csv"]     # no temporary left behind


def test_an_existing_output_is_replaced_whole(world, tmp_path):
    out = write(tmp_path / "r.csv", "old,contents\n")
    assert run_cli([RUN, world.ssd, "--out", out, "--stop-time", "0.05"])[0] == 0
    assert len(cosim.read_results(out)) == 6 and sorted(p.name for p in tmp_path.iterdir()) == ["r.csv"]


def test_a_refused_output_leaves_no_directory_and_no_work(world, tmp_path):
    code, _, err = run_cli([RUN, world.ssd, "--out", tmp_path / "new" / "r.txt"])
    assert code == 1 and not (tmp_path / "new").exists() and "running" not in err


# --------------------------------------------------------------------------- system files (.ssd)

def _ssd(text_or_fn, names):
    def make(w, t):
        text = text_or_fn(w) if callable(text_or_fn) else text_or_fn
        return [RUN, write(t / "bad.ssd", text)], Expect(["bad.ssd", *names])
    return make


def _ssd_edit(old, new, names):
    def make(w, t):
        return [RUN, ssd_replacing(w, t, old, new)], Expect(["bad.ssd", *names])
    return make


SSD_NS = 'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"'

cases("ssd", [
    ("missing", lambda w, t: ([RUN, t / "none.ssd"], Expect(["none.ssd", "not found"]))),
    ("a directory", lambda w, t: ([RUN, _dir(t, "d.ssd")], Expect(["d.ssd", "is a directory"]))),
    ("empty", _ssd("", ["not a valid XML"])),
    ("binary garbage", _ssd(bytes(range(256)) * 4, ["not a valid XML"])),
    ("not XML", _ssd("hello world", ["not a valid XML"])),
    ("truncated XML", _ssd(lambda w: w.ssd.read_text()[:400], ["not a valid XML"])),
    ("wrong root", _ssd(f"<ssd:System {SSD_NS} name='x'/>", ["ssd:SystemStructureDescription"])),
    ("no namespace", _ssd("<SystemStructureDescription name='x'/>", ["SystemStructureDescription"])),
    ("no System", _ssd(f"<ssd:SystemStructureDescription {SSD_NS} version='1.0' name='x'/>", ["no ssd:System"])),
    ("billion laughs", _ssd('<?xml version="1.0"?><!DOCTYPE l [<!ENTITY a "aaaaaaaaaa">'
                            + "".join(f'<!ENTITY {chr(98 + i)} "{("&" + chr(97 + i) + ";") * 10}">'
                                      for i in range(8))
                            + ']><l>&i;</l>', ["not a valid XML"])),
    ("component without source", _ssd_edit('source="', 'src="', ["lacks its name or source"])),
    ("component of another type", _ssd_edit('type="application/x-fmu-sharedlibrary"',
                                            'type="application/x-ssp-definition"', ["component 'r'", "not supported"])),
    ("component source missing", _ssd_edit("ramp.fmu", "nothere.fmu", ["component 'r'", "nothere.fmu", "not found"])),
    ("component source a directory", lambda w, t: ([RUN, ssd_replacing(w, t, str(w.fmus["ramp"]), str(_dir(t, "x.fmu")))],
                                                   Expect(["component 'r'", "x.fmu"]))),
    ("component twice", _ssd_edit('name="g"', 'name="r"', ["component name 'r' is used twice"])),
    ("stopTime not a number", _ssd_edit('stopTime="1.0"', 'stopTime="soon"', ["stopTime='soon' is not a number"])),
    ("stopTime nan", _ssd_edit('stopTime="1.0"', 'stopTime="nan"', ["stop time nan"])),
    ("stopTime inf", _ssd_edit('stopTime="1.0"', 'stopTime="inf"', ["stop time inf"])),
    ("startTime after stop", _ssd_edit('startTime="0.0"', 'startTime="5"', ["not after start time 5"])),
    ("baseStepSize zero", _ssd_edit('baseStepSize="0.01"', 'baseStepSize="0"', ["step size 0.0 is not positive"])),
    ("baseStepSize text", _ssd_edit('baseStepSize="0.01"', 'baseStepSize="1ms"', ["baseStepSize='1ms'"])),
    ("baseStepSize nan", _ssd_edit('baseStepSize="0.01"', 'baseStepSize="nan"', ["step size nan"])),
    ("nested system", _ssd_edit("<ssd:Elements>", "<ssd:Elements><ssd:System name='inner'/>", ["nested ssd:System"])),
])


def _hint(value):
    def make(w, t):
        text = gain_with(w, '<ssd:Annotations><ssc:Annotation type="com.opensimulationplatform">'
                            f'<osp:StepSizeHint value="{value}"/></ssc:Annotation></ssd:Annotations>')
        return [RUN, write(t / "bad.ssd", text)], Expect(["bad.ssd", "'g'"])
    return make


cases("ssd", [(f"StepSizeHint {v}", _hint(v)) for v in ("fast", "-0.01", "0", "nan", "inf", "0.015")])


def _conn(conn_attrs, names):
    def make(w, t):
        text = w.ssd.read_text().replace(
            '<ssd:Connection startElement="r" startConnector="y" endElement="g" endConnector="u" />',
            f"<ssd:Connection {conn_attrs} />", 1)
        return [RUN, write(t / "bad.ssd", text)], Expect(["bad.ssd", *names])
    return make


cases("connection", [
    ("unknown start component", _conn('startElement="rr" startConnector="y" endElement="g" endConnector="u"',
                                      ["no component 'rr'", "closest: r"])),
    ("unknown end component", _conn('startElement="r" startConnector="y" endElement="gg" endConnector="u"',
                                    ["no component 'gg'"])),
    ("unknown start variable", _conn('startElement="r" startConnector="yy" endElement="g" endConnector="u"',
                                     ["component 'r' has no variable 'yy'", "closest: y"])),
    ("unknown end variable", _conn('startElement="r" startConnector="y" endElement="g" endConnector="uu"',
                                   ["component 'g' has no variable 'uu'"])),
    ("output to output", _conn('startElement="r" startConnector="y" endElement="g" endConnector="y"',
                               ["output-to-output"])),
    ("input as start", _conn('startElement="g" startConnector="u" endElement="g" endConnector="u"',
                             ["start g.u is input, not an output"])),
    ("parameter as end", _conn('startElement="r" startConnector="y" endElement="g" endConnector="k"',
                               ["end g.k is parameter, not an input"])),
    ("no start connector", _conn('startElement="r" endElement="g" endConnector="u"', ["lacks startConnector"])),
    ("to the boundary", _conn('startConnector="y" endElement="g" endConnector="u"', ["system boundary"])),
    ("self loop algebraic", _conn('startElement="g" startConnector="y" endElement="g" endConnector="u"',
                                  ["algebraic loop", "g.u", "g.y"])),
])


@case("connection", "input driven twice")
def _(w, t):
    return [RUN, w.system(t / "bad.ssd", {"r": "ramp", "r2": "ramp", "g": "gain"}, ["r.y -> g.u", "r2.y -> g.u"])], \
        Expect(["bad.ssd", "input g.u is already driven by r.y"])


@case("connection", "type mismatch")
def _(w, t):
    fmus = {**w.fmus, "fdi": w.build / "fmus" / "fdi_pca.fmu"}
    return [RUN, system_file(t / "bad.ssd", fmus, {"d": "fdi", "g": "gain"}, ["d.sensor -> g.u"])], \
        Expect(["bad.ssd", "connection d.sensor -> g.u", "type mismatch (Integer -> Real)"])


@case("connection", "Boolean into Real")
def _(w, t):
    fmus = {**w.fmus, "s": w.build / "fmus" / "sensors.fmu"}
    return [RUN, system_file(t / "bad.ssd", fmus, {"s": "s", "g": "gain"}, ["s.fault_active[1] -> g.u"])], \
        Expect(["bad.ssd", "type mismatch (Boolean -> Real)"])


@case("connection", "unit mismatch")
def _(w, t):
    fmus = {**w.fmus, "p": w.build / "fmus" / "arm2dof.fmu"}
    return [RUN, system_file(t / "bad.ssd", fmus, {"p": "p", "q": "p"}, ["p.q[1] -> q.tau[1]"])], \
        Expect(["bad.ssd", "unit mismatch (rad -> N.m)"])


@case("connection", "transformation factor text")
def _(w, t):
    text = w.ssd.read_text().replace(
        'endConnector="u" />', 'endConnector="u"><ssc:LinearTransformation factor="x2" offset="0"/>'
                                '</ssd:Connection>', 1)
    return [RUN, write(t / "bad.ssd", text)], Expect(["bad.ssd", "factor='x2' is not a number"])


@case("connection", "algebraic loop of two")
def _(w, t):
    return [RUN, w.system(t / "bad.ssd", {"a": "gain", "b": "gain"}, ["a.y -> b.u", "b.y -> a.u"])], \
        Expect(["bad.ssd", "algebraic loop", "BreakLoop"])


def _connector(name, kind, message):
    def make(w, t):
        text = gain_with(w, f'<ssd:Connectors><ssd:Connector name="{name}" kind="{kind}"><ssc:Real/>'
                            '</ssd:Connector></ssd:Connectors>')
        return [RUN, write(t / "bad.ssd", text)], Expect(["bad.ssd", message])
    return make


cases("connection", [
    ("connector declared wrong kind", _connector("u", "output", "connector 'u' is declared output")),
    ("connector not a variable", _connector("v", "input", "connector 'v' is not a variable")),
])


# --------------------------------------------------------------------------- parameter sets (.ssv)

SSV_HEAD = ('<?xml version="1.0" encoding="UTF-8"?><ssv:ParameterSet '
            'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="p">'
            '<ssv:Parameters>')


def _bound(ssv_text, names, comp="g"):
    def make(w, t):
        ssv = write(t / "p.ssv", ssv_text) if ssv_text is not None else t / "absent.ssv"
        text = w.ssd.read_text().replace(
            f'source="{w.fmus["gain" if comp == "g" else "ramp"]}" />',
            f'source="{w.fmus["gain" if comp == "g" else "ramp"]}"><ssd:ParameterBindings>'
            f'<ssd:ParameterBinding source="{ssv.name}"/></ssd:ParameterBindings></ssd:Component>', 1)
        return [RUN, write(t / "sys.ssd", text)], Expect([*names])
    return make


def _param(name, element):
    return SSV_HEAD + f'<ssv:Parameter name="{name}">{element}</ssv:Parameter></ssv:Parameters></ssv:ParameterSet>'


cases("ssv", [
    ("missing", _bound(None, ["component 'g'", "absent.ssv", "not found"])),
    ("empty", _bound("", ["p.ssv"])),
    ("not XML", _bound("k = 3", ["p.ssv", "not a valid XML"])),
    ("binary", _bound(bytes(range(200)), ["p.ssv"])),
    ("wrong root", _bound(SSV_HEAD.replace("ParameterSet", "ParameterValues") + "</ssv:Parameters>"
                          "</ssv:ParameterValues>", ["p.ssv"])),
    ("unknown parameter", _bound(_param("kk", '<ssv:Real value="3"/>'), ["p.ssv", "no variable 'kk'", "closest: k"])),
    ("binding an output", _bound(_param("y", '<ssv:Real value="3"/>'), ["p.ssv", "'y' is output"])),
    ("Real not a number", _bound(_param("k", '<ssv:Real value="three"/>'), ["p.ssv", "three"])),
    ("Real nan", _bound(_param("k", '<ssv:Real value="nan"/>'), ["p.ssv", "'k'"])),
    ("Real inf", _bound(_param("k", '<ssv:Real value="INF"/>'), ["p.ssv", "'k'"])),
    ("Boolean for a Real", _bound(_param("k", '<ssv:Boolean value="true"/>'), ["p.ssv", "'k'"])),
    ("value missing", _bound(_param("k", '<ssv:Real/>'), ["p.ssv", "k"])),
    ("no type element", _bound(_param("k", ''), ["p.ssv", "k"])),
])


@case("ssv", "Integer seed out of range")
def _(w, t):
    ssv = write(t / "s.ssv", _param("seed", '<ssv:Integer value="99999999999"/>'))
    fmus = {**w.fmus, "s": w.build / "fmus" / "sensors.fmu"}
    p = system_file(t / "sys.ssd", fmus, {"sensors": "s"}, [])
    text = p.read_text().replace('sensors.fmu" />', 'sensors.fmu"><ssd:ParameterBindings><ssd:ParameterBinding '
                                 'source="s.ssv"/></ssd:ParameterBindings></ssd:Component>', 1)
    return [RUN, write(p, text)], Expect(["s.ssv (bound to component 'sensors')", "99999999999", "'seed'"])


@case("ssv", "Integer not whole")
def _(w, t):
    ssv = write(t / "s.ssv", _param("seed", '<ssv:Real value="1.5"/>'))
    fmus = {**w.fmus, "s": w.build / "fmus" / "sensors.fmu"}
    p = system_file(t / "sys.ssd", fmus, {"sensors": "s"}, [])
    text = p.read_text().replace('sensors.fmu" />', 'sensors.fmu"><ssd:ParameterBindings><ssd:ParameterBinding '
                                 'source="s.ssv"/></ssd:ParameterBindings></ssd:Component>', 1)
    return [RUN, write(p, text)], Expect(["s.ssv", "1.5", "'seed'"])


@case("ssv", "inline parameter set bad value")
def _(w, t):
    text = gain_with(w, '<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
                     + _param("k", '<ssv:Real value="x"/>').split("?>", 1)[1]
                     + '</ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>')
    return [RUN, write(t / "sys.ssd", text)], Expect(["sys.ssd", "component g"])


@case("ssv", "binding with prefix")
def _(w, t):
    text = gain_with(w, '<ssd:ParameterBindings><ssd:ParameterBinding prefix="g." source="k.ssv"/>'
                        '</ssd:ParameterBindings>')
    return [RUN, write(t / "sys.ssd", text)], Expect(["sys.ssd", "prefix is not supported"])


@case("ssv", "binding without source or values")
def _(w, t):
    text = gain_with(w, '<ssd:ParameterBindings><ssd:ParameterBinding/></ssd:ParameterBindings>')
    return [RUN, write(t / "sys.ssd", text)], Expect(["sys.ssd", "without source"])


# --------------------------------------------------------------------------- FMUs

def _fmu(make_fmu, names, comp="g"):
    def make(w, t):
        fmu = make_fmu(w.fmus["gain"], t / "gain.fmu", t)
        return [RUN, with_fmu(w, t, fmu, comp)], Expect([f"component '{comp}'", "gain.fmu", *names])
    return make


def _xml(old, new):
    return lambda src, dst, t: edit_xml(src, dst, old, new)


cases("fmu", [
    ("not a zip", _fmu(lambda s, d, t: write(d, "PK not really"), ["not a valid FMU (not a zip archive)"])),
    ("empty file", _fmu(lambda s, d, t: write(d, b""), ["not a zip archive"])),
    ("a directory", _fmu(lambda s, d, t: _dir(t, "gain.fmu"), [])),
    ("no modelDescription", _fmu(lambda s, d, t: rezip(s, d, drop={"modelDescription.xml"}),
                                 ["no modelDescription.xml"])),
    ("modelDescription not XML", _fmu(lambda s, d, t: rezip(s, d, lambda n, b: b"<oops" if n.endswith(".xml") else b),
                                      ["modelDescription.xml is not valid XML"])),
    ("fmiVersion 1.0", _fmu(_xml('fmiVersion="2.0"', 'fmiVersion="1.0"'), ["fmiVersion '1.0'"])),
    ("fmiVersion 3.0", _fmu(_xml('fmiVersion="2.0"', 'fmiVersion="3.0"'), ["fmiVersion '3.0'"])),
    ("model exchange only", _fmu(lambda s, d, t: rezip(s, d, lambda n, b: re.sub(
        rb"<CoSimulation .*?</CoSimulation>", b"", b, flags=re.S) if n.endswith(".xml") else b),
        ["no CoSimulation interface"])),
    ("modelIdentifier ../", _fmu(_xml('<CoSimulation modelIdentifier="gain"', '<CoSimulation modelIdentifier="../gain"'),
                                 ["modelIdentifier '../gain' is not a plain identifier"])),
    ("modelIdentifier absolute", _fmu(_xml('<CoSimulation modelIdentifier="gain"',
                                           '<CoSimulation modelIdentifier="/usr/lib/libm"'), ["'/usr/lib/libm'"])),
    ("modelIdentifier empty", _fmu(_xml('<CoSimulation modelIdentifier="gain"', '<CoSimulation modelIdentifier=""'),
                                   ["modelIdentifier ''"])),
    ("modelIdentifier other binary", _fmu(_xml('<CoSimulation modelIdentifier="gain"',
                                               '<CoSimulation modelIdentifier="ramp"'), ["binaries/linux64/ramp.so"])),
    ("valueReference negative", _fmu(_xml('valueReference="1"', 'valueReference="-1"'),
                                     ["variable 'u': valueReference is -1"])),
    ("valueReference text", _fmu(_xml('valueReference="1"', 'valueReference="one"'),
                                 ["variable 'u': valueReference is 'one', not an integer"])),
    ("valueReference too large", _fmu(_xml('valueReference="1"', 'valueReference="8589934592"'),
                                      ["valueReference is 8589934592"])),
    ("valueReference missing", _fmu(_xml('valueReference="1"', ''), ["variable 'u' has no valueReference"])),
    ("variable name twice", _fmu(_xml('name="u"', 'name="k"'), ["variable name 'k' is used twice"])),
    ("variable without name", _fmu(_xml('name="u"', ''), ["has no name"])),
    ("variable without type", _fmu(_xml('<Real start="0.0" unit="1"/>', ''), ["variable 'u' has no type element"])),
    ("start not a number", _fmu(_xml('<Real start="2.0"', '<Real start="two"'), ["variable 'k': start 'two'"])),
    ("causality unknown", _fmu(_xml('causality="input"', 'causality="sideways"'), ["causality 'sideways'"])),
    ("variability unknown", _fmu(_xml('variability="tunable"', 'variability="wobbly"'), ["variability 'wobbly'"])),
    ("stepSize text", _fmu(_xml('stepSize="0.001"', 'stepSize="small"'), ["stepSize 'small'"])),
    ("stepSize negative", _fmu(_xml('stepSize="0.001"', 'stepSize="-1"'), ["stepSize '-1'"])),
    ("stepSize nan", _fmu(_xml('stepSize="0.001"', 'stepSize="nan"'), ["stepSize 'nan'"])),
    ("ModelStructure index text", _fmu(_xml('<Unknown index="3" dependencies="2"/>', '<Unknown index="y"/>'),
                                       ["ModelStructure/Outputs index is 'y'"])),
    ("ModelStructure index zero", _fmu(_xml('<Unknown index="3" dependencies="2"/>', '<Unknown index="0"/>'),
                                       ["index is 0"])),
    ("ModelStructure index past the end", _fmu(_xml('<Unknown index="3" dependencies="2"/>', '<Unknown index="99"/>'),
                                               ["index is 99"])),
    ("dependency text", _fmu(_xml('dependencies="2"', 'dependencies="u"'), ["dependency of 'y' is 'u'"])),
    ("dependency past the end", _fmu(_xml('dependencies="2"', 'dependencies="2 40"'), ["is 40"])),
    ("GUID mismatch", _fmu(_xml('guid="{', 'guid="{0'), ["fmi2Instantiate failed", "GUID"])),
    ("billion laughs", _fmu(lambda s, d, t: rezip(s, d, lambda n, b: (
        b'<?xml version="1.0"?><!DOCTYPE l [<!ENTITY a "aaaaaaaaaa">'
        + b"".join(f'<!ENTITY {chr(98 + i)} "{("&" + chr(97 + i) + ";") * 10}">'.encode() for i in range(8))
        + b']><fmiModelDescription>&i;</fmiModelDescription>') if n.endswith(".xml") else b),
        ["not valid XML"])),
])


# --------------------------------------------------------------------------- FMU binaries and archives

def _so(fn, names):
    return _fmu(lambda s, d, t: edit_binary(s, d, fn), ["binaries/linux64/gain.so", *names])


cases("binary", [
    ("truncated to half", _so(lambda b: b[:len(b) // 2], ["is truncated"])),
    ("truncated to 100 bytes", _so(lambda b: b[:100], ["is truncated"])),
    ("truncated by one byte", _so(lambda b: b[:-1], ["is truncated"])),
    ("empty", _so(lambda b: b"", ["no ELF header"])),
    ("garbage", _so(lambda b: os.urandom(len(b)), ["no ELF header"])),
    ("a shell script", _so(lambda b: b"#!/bin/sh\necho hi\n", ["no ELF header"])),
    ("32-bit class", _so(lambda b: b[:4] + b"\x01" + b[5:], ["32-bit"])),
    ("big endian", _so(lambda b: b[:5] + b"\x02" + b[6:], ["byte order"])),
    ("another machine", _so(lambda b: b[:18] + struct.pack("<H", 183 if os.uname().machine == "x86_64" else 62) + b[20:],
                            ["another processor"])),
    ("not a shared object", _so(lambda b: b[:16] + struct.pack("<H", 1) + b[18:], ["ELF type 1"])),
    ("program headers past the end", _so(lambda b: b[:32] + struct.pack("<Q", len(b) + 4096) + b[40:],
                                          ["program header table"])),
    ("sections past the end", _so(lambda b: b[:40] + struct.pack("<Q", len(b) - 8) + b[48:],
                                  ["section header table"])),
    ("without fmi2 functions", _fmu(lambda s, d, t: edit_binary(
        s, d, lambda b: Path("/lib/x86_64-linux-gnu/libm.so.6").read_bytes()
        if Path("/lib/x86_64-linux-gnu/libm.so.6").exists() else b"\x7fELF"),
        ["binaries/linux64/gain.so"])),
    ("missing", _fmu(lambda s, d, t: rezip(s, d, drop={"binaries/linux64/gain.so"}),
                     ["no binary for this platform", "binaries/linux64/gain.so"])),
])


def _zip_fmu(fn, names):
    return _fmu(fn, names)


def _bad_crc(src, dst, t):
    rezip(src, dst, stored={"modelDescription.xml"})
    return corrupt_member(dst, "modelDescription.xml")


def _bad_crc_binary(src, dst, t):
    rezip(src, dst, stored={"binaries/linux64/gain.so"})
    return corrupt_member(dst, "binaries/linux64/gain.so")


cases("fmu", [
    ("bad CRC in modelDescription", _zip_fmu(_bad_crc, ["modelDescription.xml is corrupt", "Bad CRC"])),
    ("bad CRC in binary", _zip_fmu(_bad_crc_binary, ["binaries/linux64/gain.so is corrupt"])),
    ("huge declared size", _zip_fmu(lambda s, d, t: patch_central(rezip(s, d), "sources/model_functions.c", 24, "<I",
                                                                  0xFFFFFFF0), ["declares 4294967280 bytes"])),
    ("encrypted member", _zip_fmu(lambda s, d, t: patch_central(rezip(s, d), "modelDescription.xml", 8, "<H", 1),
                                  ["modelDescription.xml is encrypted"])),
    ("member escaping upwards", _zip_fmu(lambda s, d, t: rezip(s, d, add={"../evil.txt": b"x"}),
                                         ["unsafe member name '../evil.txt'"])),
    ("absolute member", _zip_fmu(lambda s, d, t: rezip(s, d, add={"/etc/evil": b"x"}), ["unsafe member name"])),
    ("zip truncated", _zip_fmu(lambda s, d, t: write(d, Path(s).read_bytes()[:3000]), ["not a zip archive"])),
])


# --------------------------------------------------------------------------- SSP archives

def _ssp(fn, names):
    def make(w, t):
        return [RUN, fn(w, t)], Expect(["s.ssp", *names])
    return make


def _ssp_member(member_edit):
    def fn(w, t):
        return rezip(w.ssp, t / "s.ssp", member_edit)
    return fn


def _fmu_inside(edit):
    """The gain FMU inside the .ssp, edited."""
    def fn(w, t):
        def outer(name, data):
            if name == "resources/gain.fmu":
                inner = t / "inner.fmu"
                write(inner, data)
                edit(inner, t / "inner2.fmu", t)
                return (t / "inner2.fmu").read_bytes()
            return data
        return rezip(w.ssp, t / "s.ssp", outer)
    return fn


cases("ssp", [
    ("not a zip", _ssp(lambda w, t: write(t / "s.ssp", "not a zip"), ["not a zip archive"])),
    ("missing", lambda w, t: ([RUN, t / "s.ssp"], Expect(["s.ssp", "not found"]))),
    ("a directory", lambda w, t: ([RUN, _dir(t, "s.ssp")], Expect(["s.ssp", "is a directory"]))),
    ("no SystemStructure.ssd", _ssp(lambda w, t: rezip(w.ssp, t / "s.ssp", drop={"SystemStructure.ssd"}),
                                    ["no SystemStructure.ssd"])),
    ("bad .ssd inside", _ssp(_ssp_member(lambda n, b: b"<broken" if n == "SystemStructure.ssd" else b),
                             ["s.ssp!SystemStructure.ssd", "not a valid XML"])),
    ("bad .ssv inside", _ssp(_ssp_member(lambda n, b: b"<broken" if n.endswith(".ssv") else b),
                             ["s.ssp!resources/g.ssv", "not a valid XML"])),
    ("FMU inside missing", _ssp(lambda w, t: rezip(w.ssp, t / "s.ssp", drop={"resources/gain.fmu"}),
                                ["component 'g'", "s.ssp!resources/gain.fmu", "not found"])),
    ("truncated binary inside", _ssp(_fmu_inside(lambda s, d, t: edit_binary(s, d, lambda b: b[:len(b) // 2])),
                                     ["component 'g'", "s.ssp!resources/gain.fmu", "binaries/linux64/gain.so",
                                      "truncated"])),
    ("bad XML in FMU inside", _ssp(_fmu_inside(_xml('fmiVersion="2.0"', 'fmiVersion="9"')),
                                   ["component 'g'", "s.ssp!resources/gain.fmu", "fmiVersion '9'"])),
    ("bad CRC", _ssp(lambda w, t: corrupt_member(rezip(w.ssp, t / "s.ssp", stored={"SystemStructure.ssd"}),
                                                 "SystemStructure.ssd"), ["SystemStructure.ssd is corrupt"])),
    ("huge declared size", _ssp(lambda w, t: patch_central(rezip(w.ssp, t / "s.ssp"), "resources/gain.fmu", 24, "<I",
                                                           0xFFFFFFF0), ["declares"])),
    ("member escaping upwards", _ssp(lambda w, t: rezip(w.ssp, t / "s.ssp", add={"resources/../../x": b"x"}),
                                     ["unsafe member name"])),
])


# --------------------------------------------------------------------------- environment

@case("env", "ARMCOSIM_CACHE is a file", env={"ARMCOSIM_CACHE": "{tmp}/cachefile"})
def _(w, t):
    write(t / "cachefile", "x")
    return [RUN, w.ssd, "--stop-time", "0.05"], Expect(["ARMCOSIM_CACHE", "cachefile"])


@case("env", "ARMCOSIM_CACHE under a file", env={"ARMCOSIM_CACHE": "{tmp}/cachefile/sub"})
def _(w, t):
    write(t / "cachefile", "x")
    return [RUN, w.ssd, "--stop-time", "0.05"], Expect(["ARMCOSIM_CACHE", "cachefile"])


@case("env", "ARMCOSIM_CACHE in /proc", env={"ARMCOSIM_CACHE": "/proc/self/armcosim"})
def _(w, t):
    return [RUN, w.ssd, "--stop-time", "0.05"], Expect(["ARMCOSIM_CACHE", "/proc/self/armcosim"])


@case("env", "ARMCOSIM_BUILD is a file", env={"ARMCOSIM_BUILD": "{tmp}/buildfile", "ARMCOSIM_NO_ENSURE": "1"})
def _(w, t):
    write(t / "buildfile", "x")
    return [RUN, "pd"], Expect(["component 'trajectory'", "buildfile", "armcosim build"])


@case("env", "build with ARMCOSIM_CACHE a file", env={"ARMCOSIM_CACHE": "{tmp}/cachefile"})
def _(w, t):
    write(t / "cachefile", "x")
    return ["build", "--out", t / "fmus", "pd"], Expect(["ARMCOSIM_CACHE", "cachefile"])


def test_no_compiler_for_the_native_core_is_one_line(world, tmp_path, monkeypatch):
    import cosim.native.build as native
    monkeypatch.setattr(native, "_core", None)     # as in a fresh process
    monkeypatch.setenv("CC", "/nonexistent/cc")
    monkeypatch.setenv("ARMCOSIM_CACHE", str(tmp_path / "cache"))
    code, _, err = run_cli([RUN, world.ssd, "--stop-time", "0.05"])
    check(code, err, Expect(["/nonexistent/cc", "--python"]))
    code, _, err = run_cli([RUN, world.ssd, "--stop-time", "0.05", "--python"])   # the way out it names
    assert code == 0, err


# --------------------------------------------------------------------------- other subcommands

def _cmd(*argv, names, code=1):
    return lambda w, t: (list(argv), Expect(names, code))


cases("command", [
    ("scenarios with an argument", _cmd("scenarios", "pd", names=["unrecognized arguments: pd"], code=2)),
    ("export unknown scenario", _cmd("export", "pdd", "--out", "x.ssp", names=["unknown scenario 'pdd'"])),
    ("export without --out", _cmd("export", "pd", names=["--out"], code=2)),
    ("export bad --set", _cmd("export", "pd", "--out", "x.ssp", "--set", "plant.mm=1",
                              names=["has no variable 'mm'"])),
    ("export bad value", _cmd("export", "pd", "--out", "x.ssp", "--set", "plant.m1=heavy",
                              names=["'heavy' is not a valid Real for 'm1'"])),
    ("build unknown block", _cmd("build", "plant", names=["unknown block plant", "arm2dof"])),
    ("train noise text", _cmd("train", "--noise", "loud", names=["--noise", "loud"], code=2)),
    ("train forgetting out of range", _cmd("train", "--forgetting", "2", names=["forgetting"])),
    ("train samples zero", _cmd("train", "--samples", "0", names=["samples"])),
    ("train interval nan", _cmd("train", "--interval", "nan", names=["interval"])),
    ("fit-fdi runs zero", _cmd("fit-fdi", "--runs", "0", names=["runs"])),
    ("fit-fdi alpha out of range", _cmd("fit-fdi", "--alpha", "2", names=["alpha"])),
    ("fit-fdi unknown scenario", _cmd("fit-fdi", "--scenario", "pdd", "--runs", "1", names=["pdd"])),
    ("reproduce stop-time zero", _cmd("reproduce", "--stop-time", "0", "--out", "o", names=["--stop-time 0"])),
    ("campaign unknown kind", _cmd("campaign", "--kinds", "bogus", names=["unknown fault kind 'bogus'"])),
    ("campaign sizes text", _cmd("campaign", "--sizes", "big", names=["big"])),
    ("campaign seeds zero", _cmd("campaign", "--seeds", "0", names=["seeds"])),
    ("campaign unknown detector", _cmd("campaign", "--detectors", "fdi_x", names=["fdi_x"])),
    ("evaluate missing file", _cmd("evaluate", "none.csv", names=["none.csv"])),
    ("check-block unknown slot", _cmd("check-block", "actuator", "x.fmu", names=["SLOT", "'actuator'"], code=2)),
    ("check-block missing FMU", _cmd("check-block", "controller", "none.fmu", names=["none.fmu", "not found"])),
])


def _evaluate(make_file, names):
    def make(w, t):
        return ["evaluate", make_file(w, t)], Expect(names)
    return make


def _our_parquet(w, t):
    res = cosim.load(w.ssd).simulate(stop_time=0.05, progress=False)
    return res.to_parquet(t / "r.parquet")


cases("command", [
    ("evaluate a directory", _evaluate(lambda w, t: _dir(t, "r.csv"), ["r.csv", "is a directory"])),
    ("evaluate binary data", _evaluate(lambda w, t: w.fmus["gain"], ["gain.fmu", "binary data"])),
    ("evaluate a truncated Parquet file", _evaluate(lambda w, t: write(t / "r.parquet", _our_parquet(w, t)
                                                                      .read_bytes()[:300]),
                                                    ["r.parquet", "unreadable results file"])),
    ("evaluate our Parquet without a detector", _evaluate(_our_parquet, ["r.parquet", "no column",
                                                                         "sensors.fault_active[1]"])),
    ("run --use without =", _cmd("run", "pd", "--use", "controller", names=["--use 'controller'",
                                                                            "COMPONENT=FILE.fmu"])),
    ("run --use unknown component", lambda w, t: ([RUN, w.ssd, "--use", f"gg={w.fmus['gain']}"],
                                                  Expect(["no component 'gg'", "closest: g"]))),
    ("run --use missing FMU", lambda w, t: ([RUN, w.ssd, "--use", "g=none.fmu"], Expect(["none.fmu", "not found"]))),
    ("run --use an FMU without the ports", lambda w, t: ([RUN, w.ssd, "--use", f"g={w.fmus['ramp']}"],
                                                         Expect(["component 'g' has no variable 'u'"]))),
])


@pytest.mark.parametrize("name, make_fmu, problem", [
    ("truncated binary", lambda s, d, t: edit_binary(s, d, lambda b: b[:len(b) // 2]), "is truncated"),
    ("garbage binary", lambda s, d, t: edit_binary(s, d, lambda b: b"garbage" * 100), "no ELF header"),
    ("../ identifier", _xml('<CoSimulation modelIdentifier="gain"', '<CoSimulation modelIdentifier="../gain"'),
     "not a plain identifier"),
    ("bad CRC", _bad_crc, "bad CRC"),
    ("not a zip", lambda s, d, t: write(d, "x"), "not a zip archive"),
    ("missing", lambda s, d, t: d, "no such file"),
    ("a directory", lambda s, d, t: _dir(t, "gain.fmu"), "is a directory"),
    ("huge declared size", lambda s, d, t: patch_central(rezip(s, d), "sources/model_functions.c", 24, "<I",
                                                         0xFFFFFFF0), "declare"),
])
def test_validate_names_each_bad_fmu(world, tmp_path, name, make_fmu, problem):
    fmu = make_fmu(world.fmus["gain"], tmp_path / "gain.fmu", tmp_path)
    code, out, err = run_cli(["validate", world.fmus["ramp"], fmu])
    assert code == 1 and "Traceback" not in err and f"{world.fmus['ramp']}: ok" in out
    assert len(err.splitlines()) == 1 and str(fmu) in err and problem in err


# --------------------------------------------------------------------------- runs that fail part-way

def _sqrt_run(args, names, rows, T="0.5", algorithm=()):
    def make(w, t):
        p = system_file(t / "e.ssd", w.fmus, {"s": "sqrtblk"}, [], stop=1.0, step=0.01,
                        bindings={"s": {"T": float(T), "T2": 0.3}})
        out = t / f"partial{'.parquet' if '--parquet' in args else '.csv'}"
        argv = [RUN, p, "--out", out, *[a for a in args if a != "--parquet"], *algorithm]
        return argv, Expect(names, 1, rows, out)
    return make


cases("run-failure", [
    ("NaN output, native, csv", _sqrt_run([], ["component 's'", "output 'y2' is nan at t=0.31"], 31)),
    ("NaN output, python loop", _sqrt_run(["--python"], ["component 's'", "'y2'", "t=0.31"], 31)),
    ("NaN output, parquet", _sqrt_run(["--parquet"], ["'y2'", "t=0.31", "31 rows"], 31)),
    ("NaN output, jacobi", _sqrt_run([], ["'y2'"], None, algorithm=("--algorithm", "jacobi"))),
])


def _state_nan(args, rows):
    def make(w, t):
        p = system_file(t / "e.ssd", w.fmus, {"s": "sqrtblk"}, [], stop=1.0, step=0.01, bindings={"s": {"T": 0.5}})
        out = t / "partial.csv"
        return [RUN, p, "--out", out, *args], Expect(
            ["component 's'", "fmi2DoStep returned Discard at t=0.5", "state xs became NaN", "51 rows"], 1, rows, out)
    return make


cases("run-failure", [
    ("NaN state, native", _state_nan([], 51)),
    ("NaN state, python loop", _state_nan(["--python"], 51)),
])


@case("run-failure", "sensor index refused by its check")
def _(w, t):
    return ["run", "fdi_paper", "--stop-time", "0.02", "--set", "sensors.fault[1].sensor=7"], \
        Expect(["fault[1].sensor=7"])


@case("run-failure", "initialization failure keeps a readable file")
def _(w, t):
    out = t / "r.csv"
    return ["run", "pd", "--stop-time", "0.01", "--set", "plant.m1=-1", "--out", out], \
        Expect(["arm2dof: m1=-1", "no rows recorded"], 1, 0, out)


@pytest.mark.parametrize("name, content, message", [
    ("a directory", None, "is a directory"),
    ("binary data", bytes(range(256)) * 8, "binary data, neither a results CSV nor Parquet"),
    ("a truncated Parquet file", b"PAR1" + bytes(100), "unreadable results file (corrupt Parquet"),
    ("no time column", b"t,x\n0,1\n", "expected 'time'"),
    ("text in a number", b"time,x\n0,one\n", "not a numeric results table (line 2, column 'x': 'one')"),
    ("ragged rows", b"time,x\n0,1\n1\n", "line 3 has 1 field, the header 2"),
    ("a column twice", b"time,x,x\n0,1,2\n", "column 'x' appears twice (columns 2 and 3)"),
    ("time going back", b"time,x\n0.1,1\n0,2\n", "time goes back on line 3 (0 s after 0.1 s)"),
    ("a time that is not a number", b"time,x\n0,1\nnan,2\n", "time is nan on line 3; every row needs a finite time"),
    ("empty", b"", "empty results file"),
])
def test_reading_results_refuses_hostile_files(tmp_path, name, content, message):
    path = tmp_path / "r.csv"
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    with pytest.raises(cosim.CosimError, match=re.escape(message)) as err:
        cosim.read_results(path)
    assert str(path) in str(err.value)


def test_reading_results_reads_what_a_run_wrote(world, tmp_path):
    for suffix in (".csv", ".parquet"):
        out = tmp_path / f"r{suffix}"
        assert run_cli([RUN, world.ssd, "--out", out, "--stop-time", "0.05"])[0] == 0
        assert cosim.read_results(out)["g.y"][-1] == pytest.approx(0.1)


def test_corpus_ids_are_unique():
    ids = [c.id for c in CASES]
    assert len(ids) == len(set(ids)), [i for i in ids if ids.count(i) > 1]


def test_threads_unpacking_one_archive_at_once_all_get_it_whole(world, tmp_path, monkeypatch):
    """A temporary directory named by the process only was shared (and deleted) by a second thread."""
    import threading

    from cosim.fmu_file import read_fmu
    monkeypatch.setenv("ARMCOSIM_CACHE", str(tmp_path / "cache"))
    errors = []
    for round_ in range(8):
        fmu = rezip(world.fmus["sqrtblk"], tmp_path / f"s{round_}.fmu", add={f"resources/r{round_}": b"x"})
        barrier = threading.Barrier(4)

        def load():
            barrier.wait()
            try:
                read_fmu(fmu)
            except Exception as exc:  # noqa: BLE001 - collected for the assertion
                errors.append(exc)
        threads = [threading.Thread(target=load) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert not errors, errors[0]
    assert not list((tmp_path / "cache" / "fmu").glob("*.tmp"))
