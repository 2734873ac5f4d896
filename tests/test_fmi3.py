"""FMI 3.0 contract of every block: the FMI 3 build validates clean, fmpy simulates it (CS and ME),
it equals its FMI 2 build bit for bit in co-simulation, its adjoint is the transpose of its
directional derivative, and the fmi3 API keeps the FMI 2 wrapper's state machine, messages, state
round trip and robustness under random call sequences."""
from __future__ import annotations

import ctypes as C
import functools
import math
import struct

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from fmi_harness import unzipped
from models.registry import BLOCKS, make_block

ALL = list(BLOCKS)
dbl, u32, szt, ptr, i32, boo = C.c_double, C.c_uint, C.c_size_t, C.c_void_p, C.c_int, C.c_bool
LOGGER = C.CFUNCTYPE(None, ptr, i32, C.c_char_p, C.c_char_p)
TAG_BYTES = 48   # magic, size, 40-byte token (fmu/c/instance.c StateTag)


class Raw3:
    """The FMU's fmi3 functions through bare ctypes (statuses returned, never checked), with its log."""

    SIGNATURES = {
        "fmi3InstantiateCoSimulation": (ptr, [C.c_char_p, C.c_char_p, C.c_char_p, boo, boo, boo, boo, ptr, szt,
                                              ptr, LOGGER, ptr]),
        "fmi3InstantiateModelExchange": (ptr, [C.c_char_p, C.c_char_p, C.c_char_p, boo, boo, ptr, LOGGER]),
        "fmi3FreeInstance": (None, [ptr]),
        "fmi3EnterInitializationMode": (i32, [ptr, boo, dbl, dbl, boo, dbl]),
        "fmi3ExitInitializationMode": (i32, [ptr]), "fmi3Terminate": (i32, [ptr]), "fmi3Reset": (i32, [ptr]),
        "fmi3EnterEventMode": (i32, [ptr]), "fmi3EnterStepMode": (i32, [ptr]),
        "fmi3EnterContinuousTimeMode": (i32, [ptr]),
        "fmi3GetFloat64": (i32, [ptr, ptr, szt, ptr, szt]), "fmi3SetFloat64": (i32, [ptr, ptr, szt, ptr, szt]),
        "fmi3GetInt32": (i32, [ptr, ptr, szt, ptr, szt]), "fmi3SetInt32": (i32, [ptr, ptr, szt, ptr, szt]),
        "fmi3GetBoolean": (i32, [ptr, ptr, szt, ptr, szt]), "fmi3SetBoolean": (i32, [ptr, ptr, szt, ptr, szt]),
        "fmi3GetFloat32": (i32, [ptr, ptr, szt, ptr, szt]),
        "fmi3DoStep": (i32, [ptr, dbl, dbl, boo, ptr, ptr, ptr, ptr]),
        "fmi3UpdateDiscreteStates": (i32, [ptr, ptr, ptr, ptr, ptr, ptr, ptr]),
        "fmi3GetFMUState": (i32, [ptr, ptr]), "fmi3SetFMUState": (i32, [ptr, ptr]),
        "fmi3FreeFMUState": (i32, [ptr, ptr]), "fmi3SerializedFMUStateSize": (i32, [ptr, ptr, ptr]),
        "fmi3SerializeFMUState": (i32, [ptr, ptr, ptr, szt]), "fmi3DeserializeFMUState": (i32, [ptr, ptr, szt, ptr]),
        "fmi3GetDirectionalDerivative": (i32, [ptr, ptr, szt, ptr, szt, ptr, szt, ptr, szt]),
        "fmi3GetAdjointDerivative": (i32, [ptr, ptr, szt, ptr, szt, ptr, szt, ptr, szt]),
        "fmi3SetTime": (i32, [ptr, dbl]), "fmi3SetContinuousStates": (i32, [ptr, ptr, szt]),
        "fmi3GetContinuousStateDerivatives": (i32, [ptr, ptr, szt]),
        "fmi3GetContinuousStates": (i32, [ptr, ptr, szt]),
        "fmi3CompletedIntegratorStep": (i32, [ptr, boo, ptr, ptr]),
        "fmi3GetClock": (i32, [ptr, ptr, szt, ptr]), "fmi3EnterConfigurationMode": (i32, [ptr]),
    }

    def __init__(self, path):
        directory = unzipped(path)
        self.md = read_model_description(directory)
        ident = self.md.coSimulation.modelIdentifier
        self.lib = C.CDLL(f"{directory}/binaries/x86_64-linux/{ident}.so")
        for name, (res, args) in self.SIGNATURES.items():
            f = getattr(self.lib, name)
            f.restype, f.argtypes = res, args
            setattr(self, name[4:], f)
        self.log: list[str] = []
        self.logger = LOGGER(lambda env, status, category, message: self.log.append(message.decode()))
        self.token = self.md.instantiationToken.encode()
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.variables = {v.name: v for v in self.md.modelVariables}

    def cs(self, event_mode=False, early_return=False, token=None):
        return self.InstantiateCoSimulation(b"fmi3", token or self.token, b"", False, False, event_mode,
                                            early_return, None, 0, None, self.logger, None)

    def me(self, token=None):
        return self.InstantiateModelExchange(b"fmi3", token or self.token, b"", False, False, None, self.logger)

    def initialized(self, c, stop=None, **values):
        assert self.EnterInitializationMode(c, False, 0.0, 0.0, stop is not None, stop or 0.0) == 0
        self.set(c, **values)
        assert self.ExitInitializationMode(c) == 0, self.log[-1:]
        return c

    def set(self, c, **values):
        for name, value in values.items():
            assert self.SetFloat64(c, *self.vrs([name]), *self.reals([value]), 1) == 0, self.log[-1:]

    def vrs(self, names):
        return (u32 * max(1, len(names)))(*[self.vr[n] for n in names]), len(names)

    @staticmethod
    def reals(values):
        return ((dbl * max(1, len(values)))(*values),)

    def get(self, c, names):
        vrs, n = self.vrs(names)
        out = (dbl * max(1, n))()
        assert self.GetFloat64(c, vrs, n, out, n) == 0, self.log[-1:]
        return list(out)[:n]

    def step(self, c, t, h):
        flags, last = (boo * 3)(), dbl()
        status = self.DoStep(c, t, h, True, C.byref(flags, 0), C.byref(flags, 1), C.byref(flags, 2), C.byref(last))
        return status, list(flags), last.value

    def serialized(self, c):
        st = C.c_void_p()
        assert self.GetFMUState(c, C.byref(st)) == 0
        size = szt()
        assert self.SerializedFMUStateSize(c, st, C.byref(size)) == 0
        data = (C.c_ubyte * size.value)()
        assert self.SerializeFMUState(c, st, data, size.value) == 0
        assert self.FreeFMUState(c, C.byref(st)) == 0
        return bytes(data)


def _names(md, causality, type_="Float64"):
    return [v.name for v in md.modelVariables if v.causality == causality and v.type == type_]


def _inputs_signal(md, t):
    """A smooth, different signal on every Float64 input (the same for the FMI 2 and FMI 3 runs)."""
    names = [v.name for v in md.modelVariables if v.causality == "input" and v.type in ("Real", "Float64")]
    if not names:
        return None
    rows = np.zeros(len(t), dtype=[("time", float)] + [(n, float) for n in names])
    rows["time"] = t
    for k, n in enumerate(names):
        rows[n] = 0.3 * np.sin((1 + k) * 2.0 * t + k)
    return rows


@pytest.mark.parametrize("name", ALL)
def test_fmi3_validates_clean(build3, name):
    """fmpy's validator and our archive/binary checks find nothing (every fmi3 function exported)."""
    from fmu.validate import validate
    assert validate(build3(name)) == []


def test_fmi3_rebuilt_from_sources_with_fmpy(build3, tmp_path):
    """sources/buildDescription.xml lets fmpy's CMake build remake the binary; it runs the same."""
    import zipfile

    from fmpy.build import build_platform_binary
    with zipfile.ZipFile(build3("pd")) as z:
        z.extractall(tmp_path)
    names = sorted(p.name for p in (tmp_path / "binaries").rglob("*.so"))
    assert names == ["pd.so"] and (tmp_path / "binaries" / "x86_64-linux" / "pd.so").exists()
    (tmp_path / "binaries" / "x86_64-linux" / "pd.so").unlink()
    build_platform_binary(tmp_path)
    md = read_model_description(str(build3("pd")))
    kw = dict(stop_time=0.05, output_interval=0.01, input=_inputs_signal(md, np.linspace(0, 0.05, 6)))
    rebuilt, shipped = simulate_fmu(str(tmp_path), **kw), simulate_fmu(str(build3("pd")), **kw)
    for column in shipped.dtype.names:
        assert np.allclose(rebuilt[column], shipped[column], rtol=1e-12, atol=1e-12), column


@pytest.mark.parametrize("name", ALL)
def test_fmi3_cs_equals_fmi2_bit_for_bit(build3, build_block, name):
    """fmpy simulates the FMI 3 build in co-simulation; every output equals the FMI 2 build's exactly."""
    md = read_model_description(str(build_block(name)))
    signal = _inputs_signal(md, np.linspace(0.0, 0.3, 31))
    kw = dict(stop_time=0.3, output_interval=0.01, fmi_type="CoSimulation", input=signal)
    r2, r3 = simulate_fmu(str(build_block(name)), **kw), simulate_fmu(str(build3(name)), **kw)
    assert r2.dtype.names == r3.dtype.names and len(r2) == len(r3) == 31
    for column in r2.dtype.names:
        assert np.array_equal(r2[column], r3[column]), column


@pytest.mark.parametrize("name", ALL)
def test_fmi3_model_exchange_under_fmpy(build3, build_block, name):
    """Continuous blocks offer ME in the same binary: fmpy's CVode run of the FMI 3 build equals the
    FMI 2 build's ME run, and the FMI 2 build's co-simulation (RK4, h = 1 ms) to the integrators' tolerance."""
    md3 = read_model_description(str(build3(name)))
    if md3.modelExchange is None:
        assert _sampled(name), "only sampled blocks are co-simulation only"
        pytest.skip("a sampled block: co-simulation only")
    kw = dict(stop_time=0.3, output_interval=0.01, relative_tolerance=1e-8)
    me3 = simulate_fmu(str(build3(name)), fmi_type="ModelExchange", **kw)
    me2 = simulate_fmu(str(build_block(name)), fmi_type="ModelExchange", **kw)
    cs2 = simulate_fmu(str(build_block(name)), fmi_type="CoSimulation", stop_time=0.3, output_interval=0.01)
    for column in me3.dtype.names[1:]:
        assert np.array_equal(me3[column], me2[column]), column
        scale = 1.0 + np.max(np.abs(cs2[column]))
        assert np.max(np.abs(me3[column] - cs2[column])) <= 1e-6 * scale, column


@functools.lru_cache(maxsize=None)
def _sampled(name):
    return bool(make_block(name).discrete_states)


@pytest.mark.parametrize("name", ALL)
def test_fmi3_event_mode(build3, name):
    """Sampled blocks declare hasEventMode; in event mode with early return fmpy's loop stops at every
    sample instant and gets the same values at the communication points as without event mode."""
    md = read_model_description(str(build3(name)))
    assert md.coSimulation.hasEventMode == _sampled(name)
    if not _sampled(name):
        raw = Raw3(build3(name))
        assert not raw.cs(event_mode=True)
        assert "has no events (hasEventMode is false)" in raw.log[-1]
        return
    kw = dict(stop_time=0.05, output_interval=0.01, fmi_type="CoSimulation")
    plain = simulate_fmu(str(build3(name)), **kw)
    events = simulate_fmu(str(build3(name)), use_event_mode=True, early_return_allowed=True, **kw)
    assert len(events) > len(plain), "no early return at the sample instants"
    for t_row in plain:
        hits = events[events["time"] == t_row["time"]]
        assert len(hits), f"t = {t_row['time']} not in the event-mode run"
        for column in plain.dtype.names:
            assert hits[-1][column] == t_row[column], (column, t_row["time"])


@pytest.mark.parametrize("name", ALL)
def test_fmi3_adjoint_is_transpose_of_directional(build3, name):
    """v . (J u) == (J^T v) . u to 1e-12 on random vectors, J = d(outputs, derivatives)/d(states, inputs)."""
    raw = Raw3(build3(name))
    c = raw.cs()
    md = raw.md
    if not md.coSimulation.providesAdjointDerivatives:
        assert _sampled(name)
        raw.initialized(c)
        vrs, n = raw.vrs(_names(md, "output")[:1])
        assert raw.GetAdjointDerivative(c, vrs, n, vrs, n, *raw.reals([1.0]), 1, *raw.reals([0.0]), 1) == 3
        assert raw.log[-1] == "fmi3GetAdjointDerivative: not provided by this sampled block"
        raw.FreeInstance(c)
        return
    rng = np.random.default_rng(15)
    raw.initialized(c)
    inputs = _names(md, "input")
    raw.set(c, **{n: float(rng.normal()) for n in inputs})
    knowns = [d.variable.derivative.name for d in md.derivatives] + inputs
    unknowns = _names(md, "output") + [d.variable.name for d in md.derivatives if d.variable.causality != "output"]
    kv, nk = raw.vrs(knowns)
    uv, nu = raw.vrs(unknowns)
    for _ in range(5):
        u, v = rng.normal(size=nk), rng.normal(size=nu)
        ju, jtv = (dbl * nu)(), (dbl * nk)()
        assert raw.GetDirectionalDerivative(c, uv, nu, kv, nk, (dbl * nk)(*u), nk, ju, nu) == 0, raw.log[-1:]
        assert raw.GetAdjointDerivative(c, uv, nu, kv, nk, (dbl * nu)(*v), nu, jtv, nk) == 0, raw.log[-1:]
        lhs, rhs = float(np.dot(v, list(ju))), float(np.dot(list(jtv), u))
        scale = np.linalg.norm(v) * np.linalg.norm(list(ju)) + np.linalg.norm(list(jtv)) * np.linalg.norm(u)
        assert abs(lhs - rhs) <= 1e-12 * max(scale, 1.0), (lhs, rhs)
    assert raw.GetAdjointDerivative(c, uv, nu, kv, nk, (dbl * nu)(), nu - 1, (dbl * nk)(), nk) == 3
    assert raw.log[-1].startswith("fmi3GetAdjointDerivative: expected")
    raw.FreeInstance(c)


@pytest.mark.parametrize("name", ALL)
def test_fmi3_state_machine_and_messages(build3, name):
    """Illegal calls return fmi3Error with the FMI 2 wrapper's messages, named after the fmi3 entry point."""
    raw = Raw3(build3(name))
    assert not raw.cs(token=b"{not-this-fmu}")
    assert raw.log[-1].startswith("fmi3InstantiateCoSimulation: instantiation token {not-this-fmu} does not match")
    if _sampled(name):
        assert not raw.me()
        assert raw.log[-1] == f"fmi3InstantiateModelExchange: {name} is a sampled block and offers co-simulation only"
    c = raw.cs()
    assert raw.step(c, 0.0, 1e-3)[0] == 3
    assert raw.log[-1] == "fmi3DoStep: expected state StepComplete but was Instantiated"
    out = (dbl * 1)()
    assert raw.GetFloat64(c, *raw.vrs(_names(raw.md, "output")[:1]), out, 1) == 3
    assert raw.log[-1].startswith("fmi3GetFloat64: expected state InitializationMode or EventMode")
    assert raw.ExitInitializationMode(c) == 3
    assert raw.log[-1] == "fmi3ExitInitializationMode: expected state InitializationMode but was Instantiated"
    assert raw.EnterInitializationMode(c, False, 0.0, 0.0, True, -1.0) == 3
    assert raw.log[-1] == "fmi3EnterInitializationMode: stop time -1 is not a finite time after the start time 0"
    raw.initialized(c, stop=0.01)
    assert raw.EnterStepMode(c) == 3
    assert raw.log[-1] == "fmi3EnterStepMode: expected state EventMode but was StepComplete"
    assert raw.EnterEventMode(c) == 3
    assert raw.log[-1] == "fmi3EnterEventMode: the instance was made with eventModeUsed = false"
    fixed = [v.name for v in raw.md.modelVariables if v.causality == "parameter" and v.variability == "fixed"
             and v.type == "Float64"]
    if fixed:
        assert raw.SetFloat64(c, *raw.vrs(fixed[:1]), *raw.reals([1.0]), 1) == 3
        assert raw.log[-1] == f"fmi3SetFloat64: parameter {fixed[0]} is fixed; set it before fmi3ExitInitializationMode"
    vrs, n = raw.vrs(_names(raw.md, "output")[:1])
    assert raw.GetFloat64(c, vrs, n, out, 2) == 3
    assert raw.log[-1] == "fmi3GetFloat64: 2 values for 1 value references (every variable of this FMU is a scalar)"
    assert raw.GetFloat32(c, vrs, n, out, 1) == 3
    assert raw.log[-1].startswith("fmi3GetFloat32: this FMU has no Float32 variables")
    time_vr = max(raw.vr.values())
    assert raw.md.modelVariables[0].name == "time" and raw.vr["time"] == time_vr
    assert raw.SetFloat64(c, *raw.vrs(["time"]), *raw.reals([1.0]), 1) == 3
    assert raw.log[-1] == "fmi3SetFloat64: variable time is the independent variable and cannot be set"
    assert raw.step(c, 0.0, 0.02)[0] == 3
    assert raw.log[-1] == ("fmi3DoStep: the step to t = 0.02 goes past the stop time 0.01 given to "
                           "fmi3EnterInitializationMode")
    status, flags, last = raw.step(c, 0.0, 0.005)
    assert (status, flags, last) == (0, [False, False, False], 0.005)
    assert raw.get(c, ["time"]) == [0.005]
    assert raw.UpdateDiscreteStates(c, *[C.byref((boo * 1)()) for _ in range(5)], C.byref(dbl())) == 3
    assert raw.log[-1] == "fmi3UpdateDiscreteStates: expected state EventMode but was StepComplete"
    assert raw.GetClock(c, vrs, n, (boo * 1)()) == 3
    assert raw.EnterConfigurationMode(c) == 3
    assert raw.Terminate(c) == 0 and raw.Terminate(c) == 3
    assert raw.Reset(c) == 0
    raw.FreeInstance(c)


@pytest.mark.parametrize("name", ALL)
def test_fmi3_state_round_trip(build3, build_block, name):
    """A serialized state restored into a fresh instance continues bit for bit; an FMI 2 build's state
    (another token) and a cut buffer are refused."""
    raw = Raw3(build3(name))
    md = raw.md
    outputs = _names(md, "output")
    a = raw.initialized(raw.cs())
    for k in range(7):
        assert raw.step(a, k * 3e-3, 3e-3)[0] == 0
    data = raw.serialized(a)
    b = raw.initialized(raw.cs())
    st = C.c_void_p()
    blob = (C.c_ubyte * len(data)).from_buffer_copy(data)
    assert raw.DeserializeFMUState(b, blob, len(data) - 1, C.byref(st)) == 3
    assert "is not a serialized state of this FMU" in raw.log[-1]
    assert raw.DeserializeFMUState(b, blob, len(data), C.byref(st)) == 0
    assert raw.SetFMUState(b, st) == 0 and raw.FreeFMUState(b, C.byref(st)) == 0
    for k in range(7, 12):
        assert raw.step(a, k * 3e-3, 3e-3)[0] == 0 and raw.step(b, k * 3e-3, 3e-3)[0] == 0
        assert raw.get(a, outputs + ["time"]) == raw.get(b, outputs + ["time"])
    from fmi_harness import Harness
    h = Harness(build_block(name)).setup()
    state2 = h.fmu.serializeFMUstate(h.fmu.getFMUstate())
    other = (C.c_ubyte * len(state2)).from_buffer_copy(bytes(state2))
    assert raw.DeserializeFMUState(b, other, len(state2), C.byref(st)) == 3
    assert raw.log[-1] in ("fmi3DeserializeFMUState: the serialized state belongs to another FMU (its GUID differs)",
                           f"fmi3DeserializeFMUState: {len(state2)} bytes is not a serialized state of this FMU "
                           f"(expected {len(data)})")
    raw.FreeInstance(a)
    raw.FreeInstance(b)


STEPS = [1e-3, 1e-2, 0.0, -1e-3, math.nan, math.inf, 1e22, 1e300, 5e-324]
VALUES = [0.0, 1.0, -1.0, 1e-3, math.nan, math.inf, -math.inf, 1e300, 7.0, 5e-324]


def fuzz3(raw: Raw3, seed: int, sequences: int, sampled: bool) -> set:
    """Random fmi3 call sequences on ``raw`` (both interfaces, event mode, hostile values, forged
    states); every call must return a status, never Fatal, a refusal with a message. Returns the
    statuses seen (also run under the sanitizers, tests/test_fmi3_sanitizers.py)."""
    rng = np.random.default_rng(seed)
    nvr = len(raw.md.modelVariables)
    buf, vrs, bools, ints = (dbl * 8)(), (u32 * 8)(), (boo * 8)(), (i32 * 8)()
    flags, last = (boo * 6)(), dbl()
    statuses = set()
    for _ in range(sequences):
        me = raw.md.modelExchange is not None and rng.random() < 0.3
        c = raw.me() if me else raw.cs(event_mode=sampled and rng.random() < 0.5, early_return=rng.random() < 0.5)
        assert c
        t, states = 0.0, []
        for _ in range(int(rng.integers(5, 25))):
            n = int(rng.integers(0, 4))
            for i in range(n):
                vrs[i] = int(rng.integers(0, nvr + 2))
                buf[i] = VALUES[int(rng.integers(len(VALUES)))]
            op = int(rng.integers(0, 16))
            before = len(raw.log)
            if op == 0:
                s = raw.EnterInitializationMode(c, False, 0.0, 0.0, bool(rng.integers(2)),
                                                float(rng.choice([1.0, 0.02, math.nan])))
            elif op in (1, 2):
                s = raw.ExitInitializationMode(c)
            elif op in (3, 4, 5):
                h = float(rng.choice(STEPS))
                s = raw.DoStep(c, t, h, True, C.byref(flags, 0), C.byref(flags, 1), C.byref(flags, 2),
                               C.byref(last))
                if s == 0:
                    t = last.value
            elif op == 6:
                s = raw.GetFloat64(c, vrs, n, buf, n)
            elif op == 7:
                s = raw.SetFloat64(c, vrs, n, buf, int(rng.choice([n, n + 1])))
            elif op == 8:
                s = raw.GetBoolean(c, vrs, n, bools, n) if rng.random() < 0.5 else raw.SetInt32(c, vrs, n, ints, n)
            elif op == 9:
                s = raw.EnterEventMode(c) if rng.random() < 0.5 else raw.EnterStepMode(c)
            elif op == 10:
                s = raw.UpdateDiscreteStates(c, *[C.byref(flags, i) for i in range(5)], C.byref(last))
            elif op == 11:
                st = C.c_void_p()
                s = raw.GetFMUState(c, C.byref(st))
                if s == 0:
                    states.append(st)
            elif op == 12 and states:
                data = bytearray(raw.serialized(c))
                pos = int(rng.integers(TAG_BYTES, len(data) - 8))
                data[pos:pos + 8] = struct.pack("<d", float(rng.choice(VALUES)))
                forged, st = (C.c_ubyte * len(data)).from_buffer_copy(bytes(data)), C.c_void_p()
                s = raw.DeserializeFMUState(c, forged, len(data), C.byref(st))
                if st:
                    statuses.add(raw.SetFMUState(c, st))
                    states.append(st)
                t = float(raw.get(c, ["time"])[0]) if raw.GetFloat64(c, *raw.vrs(["time"]), buf, 1) == 0 else t
            elif op == 13:
                s = raw.GetDirectionalDerivative(c, vrs, n, vrs, n, buf, n, buf, n) if rng.random() < 0.5 else \
                    raw.GetAdjointDerivative(c, vrs, n, vrs, n, buf, n, buf, n)
            elif op == 14:
                s = raw.SetTime(c, buf[0] if n else 0.5) if rng.random() < 0.5 else \
                    raw.GetContinuousStateDerivatives(c, buf, n)
            else:
                s = raw.Terminate(c) if rng.random() < 0.7 else raw.Reset(c)
                t = 0.0
            assert s in (0, 1, 2, 3), s
            if s == 3:
                assert len(raw.log) > before, f"op {op} refused without a message"
            statuses.add(s)
        for st in states:
            raw.FreeFMUState(c, C.byref(st))
        raw.FreeInstance(c)
    return statuses


@pytest.mark.parametrize("name", ALL)
def test_fmi3_fuzz(build3, name):
    """Random fmi3 call sequences: no crash, no Fatal, every refusal explained (see :func:`fuzz3`)."""
    assert {0, 3} <= fuzz3(Raw3(build3(name)), sum(map(ord, name)), 150, _sampled(name))


@pytest.mark.parametrize("name", ["arm2dof", "adaptive", "trajectory"])
def test_casadi_imports_the_fmi3_build(build3, build_block, name):
    """CasADi's DaeBuilder loads the FMI 3 build (its InitialUnknowns list their dependencies): the ODE,
    its Jacobian and its reverse mode through the FMU equal those of the FMI 2 build to 1e-12."""
    import casadi
    rng = np.random.default_rng(3)
    results = []
    for path in (build3(name), build_block(name)):
        dae = casadi.DaeBuilder(name, str(unzipped(path)))
        f = dae.create("f", ["x", "u"], ["ode"])
        x, u = rng.normal(size=len(dae.x())) * 0.3, rng.normal(size=len(dae.u())) * 0.3
        rng = np.random.default_rng(3)   # the same point for both builds
        v = np.arange(1.0, len(dae.x()) + 1)
        ode = np.array(f(x, u)).ravel()
        jx, ju = (np.array(j) for j in f.jacobian()(x, u, ode))
        bx, bu = (np.array(b).ravel() for b in f.reverse(1)(x, u, ode, v))
        assert np.allclose(bx, jx.T @ v, rtol=1e-12, atol=1e-12) and np.allclose(bu, ju.T @ v, rtol=1e-12, atol=1e-12)
        results.append((ode, jx, ju))
    for a, b in zip(*results):
        assert np.allclose(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["sensors", "fdi_pca", "fdi_model"])
def test_fmi3_event_mode_takes_each_sample_with_the_inputs_set_there(build3, build_block, name):
    """Event mode with early return: one fmi3DoStep over many sample periods ends at each sample instant,
    fmi3UpdateDiscreteStates announces the next one, and the inputs set in event mode are the ones the
    sample is taken with, so the outputs equal those of the FMI 2 build stepped once per period with the
    same inputs, bit for bit."""
    from fmi_harness import Harness
    rng = np.random.default_rng(7)
    raw = Raw3(build3(name))
    md = raw.md
    ts = next(v.start for v in md.modelVariables if v.name == make_block(name).sample_period)
    ts = float(ts)
    inputs = _names(md, "input")
    outputs = _names(md, "output")
    n = 12
    values = rng.normal(scale=0.2, size=(n, len(inputs)))
    ref = Harness(build_block(name)).setup()
    expected = []
    for k in range(n):
        ref.set(**{i.replace(".", "__"): float(v) for i, v in zip(inputs, values[k])})
        expected.append(ref.get(*outputs))
        ref.fmu.doStep(currentCommunicationPoint=k * ts, communicationStepSize=ts)
    c = raw.cs(event_mode=True, early_return=True)
    assert raw.EnterInitializationMode(c, False, 0.0, 0.0, False, 0.0) == 0
    assert raw.ExitInitializationMode(c) == 0
    t, end = 0.0, (n + 0.5) * ts
    flags, next_time = (boo * 5)(), dbl()
    for k in range(n):
        raw.set(c, **dict(zip(inputs, map(float, values[k]))))   # in event mode, at the instant
        assert raw.get(c, outputs) == expected[k], k
        assert raw.UpdateDiscreteStates(c, *[C.byref(flags, i) for i in range(5)], C.byref(next_time)) == 0
        assert list(flags) == [False, False, False, False, True] and next_time.value == pytest.approx((k + 1) * ts)
        assert raw.EnterStepMode(c) == 0
        status, (event, terminate, early), t = raw.step(c, t, end - t)
        assert (status, event, terminate, early) == (0, True, False, True), k
        assert t == pytest.approx((k + 1) * ts, rel=1e-12)
        assert raw.EnterEventMode(c) == 0
    raw.FreeInstance(c)


def test_fmi3_binary_exports_only_fmi3_symbols(build3):
    """The shared core and the generated code stay hidden: only the fmi3 API is exported, and the
    sources needed to rebuild it travel in the archive."""
    import subprocess
    import zipfile
    path = build3("arm2dof")
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
    assert {"sources/fmi3Functions.c", "sources/instance.c", "sources/instance.h", "sources/model.h",
            "sources/config.h", "sources/model_functions.c", "sources/fmi3Functions.h",
            "sources/buildDescription.xml", "binaries/x86_64-linux/arm2dof.so"} <= names
    assert not any(n.startswith("sources/fmi2") for n in names)
    lib = f"{unzipped(path)}/binaries/x86_64-linux/arm2dof.so"
    nm = subprocess.run(["nm", "-D", "--defined-only", lib], capture_output=True, text=True, check=True).stdout
    exported = {line.split()[-1] for line in nm.splitlines() if line.strip()}
    assert exported and all(s.startswith("fmi3") for s in exported), sorted(exported)
    raw = Raw3(path)
    raw.lib.fmi3GetVersion.restype = C.c_char_p
    assert raw.lib.fmi3GetVersion() == b"3.0"
