"""Hostile fmi2 calls on every shipped FMU: every status is a legal fmi2Status,
every call returns promptly, and the process never crashes.

- seeded random call sequences (:data:`SEQUENCES` per FMU) mixing legal and
  illegal orders, unknown value references, non-finite, huge and denormal
  values, huge, NaN and negative steps, stop times, states saved, restored,
  serialized and truncated;
- targeted cases: steps that no RK4 or sample loop could finish, stop times,
  states made by another FMU, and forged states (a valid tag over garbage,
  garbage without a tag).

A watchdog (faulthandler) ends the process with a traceback if any call hangs.
"""
import ctypes as C
import faulthandler
import math
import struct
import time

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi2 import (calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE, free)

from fmi_harness import unzipped
from models.registry import BLOCKS

SEQUENCES = 3_000
#: Longest a single hostile call may take (the wrapper's bound is a few seconds of work at most).
SLOW_CALL = 5.0
dbl, u32, szt, ptr, i32 = C.c_double, C.c_uint, C.c_size_t, C.c_void_p, C.c_int
TAG_BYTES = 48   # magic, size, 40-byte token (fmu/c/fmi2Functions.c StateTag)
STATE_FIELD = TAG_BYTES + 5 * 8   # Snapshot.state follows five doubles
ALL = list(BLOCKS)


def _silent(*args):
    pass


class Raw:
    """The FMU's fmi2 functions through bare ctypes (no status checks)."""

    SIGNATURES = {
        "fmi2Instantiate": (ptr, [C.c_char_p, i32, C.c_char_p, C.c_char_p, ptr, i32, i32]),
        "fmi2FreeInstance": (None, [ptr]),
        "fmi2SetupExperiment": (i32, [ptr, i32, dbl, dbl, i32, dbl]),
        "fmi2EnterInitializationMode": (i32, [ptr]), "fmi2ExitInitializationMode": (i32, [ptr]),
        "fmi2Terminate": (i32, [ptr]), "fmi2Reset": (i32, [ptr]),
        "fmi2GetReal": (i32, [ptr, ptr, szt, ptr]), "fmi2SetReal": (i32, [ptr, ptr, szt, ptr]),
        "fmi2GetInteger": (i32, [ptr, ptr, szt, ptr]), "fmi2SetInteger": (i32, [ptr, ptr, szt, ptr]),
        "fmi2GetBoolean": (i32, [ptr, ptr, szt, ptr]), "fmi2SetBoolean": (i32, [ptr, ptr, szt, ptr]),
        "fmi2DoStep": (i32, [ptr, dbl, dbl, i32]),
        "fmi2GetFMUstate": (i32, [ptr, ptr]), "fmi2SetFMUstate": (i32, [ptr, ptr]),
        "fmi2FreeFMUstate": (i32, [ptr, ptr]),
        "fmi2SerializedFMUstateSize": (i32, [ptr, ptr, ptr]),
        "fmi2SerializeFMUstate": (i32, [ptr, ptr, ptr, szt]),
        "fmi2DeSerializeFMUstate": (i32, [ptr, ptr, szt, ptr]),
        "fmi2GetDirectionalDerivative": (i32, [ptr, ptr, szt, ptr, szt, ptr, ptr]),
        "fmi2SetTime": (i32, [ptr, dbl]), "fmi2SetContinuousStates": (i32, [ptr, ptr, szt]),
        "fmi2GetDerivatives": (i32, [ptr, ptr, szt]), "fmi2GetContinuousStates": (i32, [ptr, ptr, szt]),
        "fmi2EnterEventMode": (i32, [ptr]), "fmi2EnterContinuousTimeMode": (i32, [ptr]),
        "fmi2NewDiscreteStates": (i32, [ptr, ptr]),
        "fmi2CompletedIntegratorStep": (i32, [ptr, i32, ptr, ptr]),
        "fmi2GetEventIndicators": (i32, [ptr, ptr, szt]),
        "fmi2CancelStep": (i32, [ptr]), "fmi2GetRealStatus": (i32, [ptr, i32, ptr]),
        "fmi2SetDebugLogging": (i32, [ptr, i32, szt, ptr]),
    }

    def __init__(self, path):
        directory = unzipped(path)
        self.md = read_model_description(directory)
        ident = self.md.coSimulation.modelIdentifier
        self.lib = C.CDLL(f"{directory}/binaries/linux64/{ident}.so")
        for name, (res, args) in self.SIGNATURES.items():
            f = getattr(self.lib, name)
            f.restype, f.argtypes = res, args
            setattr(self, name[4:], f)
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(_silent)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.guid = self.md.guid.encode()
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}

    def instance(self, kind=1):
        c = self.Instantiate(b"fuzz", kind, self.guid, b"", C.addressof(self.callbacks), 0, 0)
        assert c, "instantiation failed"
        return c

    def initialized(self, stop=None):
        """A co-simulation instance in StepComplete at t = 0."""
        c = self.instance()
        assert self.SetupExperiment(c, 0, 0.0, 0.0, int(stop is not None), stop or 0.0) == 0
        assert self.EnterInitializationMode(c) == 0
        assert self.ExitInitializationMode(c) == 0
        return c

    def state(self, c):
        st = C.c_void_p()
        assert self.GetFMUstate(c, C.byref(st)) == 0
        return st

    def serialized(self, c):
        st = self.state(c)
        size = C.c_size_t()
        assert self.SerializedFMUstateSize(c, st, C.byref(size)) == 0
        data = (C.c_byte * size.value)()
        assert self.SerializeFMUstate(c, st, data, size.value) == 0
        self.FreeFMUstate(c, C.byref(st))
        return bytes(data)


def timed(call, *args):
    t = time.perf_counter()
    status = call(*args)
    took = time.perf_counter() - t
    assert took < SLOW_CALL, f"{call.__name__}{args[1:]} took {took:.1f} s"
    return status


STEPS = [1e-3, 1e-2, 0.0, -1e-3, math.nan, math.inf, -math.inf, 1e22, 1e15, 1e300, 5e-324, 1e-300]
VALUES = [0.0, 1.0, -1.0, 1e-3, 0.01, math.nan, math.inf, -math.inf, 1e300, 7.0, 1e-300, 5e-324, -1e300]


def fuzz(raw: Raw, seed: int, sequences: int, other: Raw | None = None) -> tuple[set, int]:
    """Random sequences on ``raw`` (states of ``other`` thrown in); returns the statuses and the call count."""
    rng = np.random.default_rng(seed)
    nvr = len(raw.md.modelVariables)
    has_me = raw.md.modelExchange is not None
    buf, ibuf, vrs = (dbl * 64)(), (i32 * 64)(), (u32 * 64)()
    statuses, calls = set(), 0
    foreign = None
    if other is not None:
        oc = other.initialized()
        foreign = (oc, other.state(oc), other.serialized(oc))

    def fill(n):
        for i in range(n):
            vrs[i] = int(rng.integers(0, nvr + 3))
            buf[i] = VALUES[int(rng.integers(len(VALUES)))]
            ibuf[i] = int(rng.choice([-2, 0, 1, 3, 7, 2**31 - 1, -2**31]))

    for _ in range(sequences):
        kind = int(rng.integers(0, 2)) if has_me else 1
        c = raw.Instantiate(b"fuzz", kind, raw.guid, b"", C.addressof(raw.callbacks), 0, 0)
        assert c, "instantiation failed"
        states = []
        t = 0.0
        for _ in range(int(rng.integers(5, 30))):
            op = int(rng.integers(0, 24))
            n = int(rng.integers(0, 4))
            fill(n)
            calls += 1
            if op == 0:
                start = float(rng.choice([0.0, 0.0, 1e300, -5.0]))
                s = raw.SetupExperiment(c, 0, 0.0, start, int(rng.integers(0, 2)),
                                        float(rng.choice([1.0, -1.0, 0.05, math.nan, 1e300])))
                if s == 0:
                    t = start
            elif op == 1:
                s = raw.EnterInitializationMode(c)
            elif op in (2, 3):
                s = raw.ExitInitializationMode(c)
            elif op in (4, 5, 6):
                h = float(rng.choice(STEPS))
                cp = float(rng.choice([t, t, t, t + 1.0, math.nan]))
                s = timed(raw.DoStep, c, cp, h, 0)
                if s == 0:
                    t = cp + h
            elif op == 7:
                s = raw.GetReal(c, vrs, n, buf)
            elif op == 8:
                s = raw.SetReal(c, vrs, n, buf)
            elif op == 9:
                s = raw.SetInteger(c, vrs, n, ibuf) if rng.random() < 0.5 else raw.GetInteger(c, vrs, n, ibuf)
            elif op == 10:
                s = raw.GetBoolean(c, vrs, n, ibuf) if rng.random() < 0.5 else raw.SetBoolean(c, vrs, n, ibuf)
            elif op == 11:
                s = raw.Terminate(c)
            elif op == 12:
                s = raw.Reset(c)
                t = 0.0
            elif op == 13:
                st = C.c_void_p()
                s = raw.GetFMUstate(c, C.byref(st))
                if s == 0:
                    states.append(st)
            elif op == 14 and states:
                s = raw.SetFMUstate(c, states[int(rng.integers(len(states)))])
                t = math.nan  # unknown now: the next doStep may be refused, which is fine
            elif op == 15 and states:
                st = states.pop()
                size = C.c_size_t()
                s = raw.SerializedFMUstateSize(c, st, C.byref(size))
                if s == 0:
                    data = (C.c_byte * size.value)()
                    s = raw.SerializeFMUstate(c, st, data, size.value)
                    cut = size.value - int(rng.integers(0, 2))
                    out = C.c_void_p()
                    s2 = raw.DeSerializeFMUstate(c, data, cut, C.byref(out))
                    statuses.add(s2)
                    if out:
                        states.append(out)
                raw.FreeFMUstate(c, C.byref(st))
            elif op == 16:
                s = raw.GetDirectionalDerivative(c, vrs, n, vrs, n, buf, buf)
            elif op == 17:
                s = raw.SetTime(c, buf[0] if n else 0.5)
            elif op == 18:
                s = raw.SetContinuousStates(c, buf, n) if rng.random() < 0.5 else raw.GetDerivatives(c, buf, n)
            elif op == 19:
                s = raw.EnterEventMode(c) if rng.random() < 0.5 else raw.EnterContinuousTimeMode(c)
            elif op == 20:
                info = (C.c_byte * 64)()
                flags = (i32 * 2)()
                s = raw.NewDiscreteStates(c, info) if rng.random() < 0.5 else raw.CompletedIntegratorStep(
                    c, 0, C.byref(flags, 0), C.byref(flags, 4))
            elif op == 21 and foreign is not None:   # another FMU's state, in memory or serialized
                if rng.random() < 0.5:
                    s = raw.SetFMUstate(c, foreign[1])
                else:
                    data = (C.c_byte * len(foreign[2])).from_buffer_copy(foreign[2])
                    out = C.c_void_p()
                    s = raw.DeSerializeFMUstate(c, data, len(foreign[2]), C.byref(out))
                    if out:
                        states.append(out)
            elif op == 22 and states:   # forge: this FMU's tag over garbage
                data = bytearray(raw_bytes(raw, c, states[-1]))
                for _ in range(int(rng.integers(1, 6))):
                    pos = int(rng.integers(TAG_BYTES, len(data) - 8))
                    data[pos:pos + 8] = struct.pack("<d", float(rng.choice(VALUES))) if rng.random() < 0.7 \
                        else rng.bytes(8)
                if rng.random() < 0.3:
                    data[STATE_FIELD:STATE_FIELD + 4] = struct.pack("<i", int(rng.integers(-5, 1 << 10)))
                forged = (C.c_byte * len(data)).from_buffer_copy(bytes(data))
                out = C.c_void_p()
                s = raw.DeSerializeFMUstate(c, forged, len(data), C.byref(out))
                if out:
                    states.append(out)
                if s == 0:   # accepted: it must behave like any state of this FMU
                    statuses.add(raw.SetFMUstate(c, out))
                    t = math.nan
            else:
                s = raw.GetContinuousStates(c, buf, n) if rng.random() < 0.5 else raw.CancelStep(c)
            statuses.add(s)
            if math.isnan(t):
                t = 0.0
        for st in states:
            raw.FreeFMUstate(c, C.byref(st))
        raw.FreeInstance(c)
    if foreign is not None:
        other.FreeFMUstate(foreign[0], C.byref(foreign[1]))
        other.FreeInstance(foreign[0])
    return statuses, calls


def raw_bytes(raw, c, st) -> bytes:
    size = C.c_size_t()
    assert raw.SerializedFMUstateSize(c, st, C.byref(size)) == 0
    data = (C.c_byte * size.value)()
    assert raw.SerializeFMUstate(c, st, data, size.value) == 0
    return bytes(data)


@pytest.fixture
def watchdog():
    """End the process with a traceback instead of hanging CI forever."""
    faulthandler.dump_traceback_later(600, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


def _other(block):
    return ALL[(ALL.index(block) + 1) % len(ALL)]


@pytest.mark.parametrize("block", ALL)
def test_random_call_sequences_never_crash_or_hang(block, build_block, watchdog):
    raw, other = Raw(build_block(block)), Raw(build_block(_other(block)))
    statuses, calls = fuzz(raw, seed=2000 + ALL.index(block), sequences=SEQUENCES, other=other)
    assert statuses <= {0, 1, 2, 3}, statuses   # OK, warning, discard, error; never fatal or garbage
    assert {0, 3} <= statuses                   # both accepted and refused calls were exercised
    assert calls > 10 * SEQUENCES


@pytest.mark.parametrize("block", ALL)
@pytest.mark.parametrize("h", [1e22, 1e15, 1e300, math.inf, math.nan, -1e-3, 0.0])
def test_huge_and_non_finite_steps_are_refused_at_once(block, h, build_block, watchdog):
    """A step no RK4 or sample loop could finish is refused before anything changes; a block
    without states (a function of time) takes any finite step at once."""
    raw = Raw(build_block(block))
    c = raw.initialized()
    stateful = "solver_step" in raw.vr or "Ts" in raw.vr
    try:
        expected = 3 if stateful or not (math.isfinite(h) and h > 0) else 0
        assert timed(raw.DoStep, c, 0.0, h, 0) == expected   # fmi2Error: logged, nothing changed
        if expected == 3:
            assert raw.DoStep(c, 0.0, 1e-2, 0) == 0           # the instance still steps
    finally:
        raw.FreeInstance(c)


@pytest.mark.parametrize("block", ALL)
def test_a_step_below_the_time_resolution_is_refused(block, build_block):
    raw = Raw(build_block(block))
    c = raw.instance()
    try:
        assert raw.SetupExperiment(c, 0, 0.0, 1e300, 0, 0.0) == 0
        assert raw.EnterInitializationMode(c) == 0 and raw.ExitInitializationMode(c) == 0
        assert timed(raw.DoStep, c, 1e300, 1e-3, 0) == 3
    finally:
        raw.FreeInstance(c)


@pytest.mark.parametrize("block", ALL)
def test_the_stop_time_of_setup_experiment_is_enforced(block, build_block):
    raw = Raw(build_block(block))
    c = raw.initialized(stop=0.05)
    try:
        assert raw.DoStep(c, 0.0, 0.03, 0) == 0
        assert raw.DoStep(c, 0.03, 0.03, 0) == 3            # would end at 0.06 > 0.05
        assert raw.DoStep(c, 0.03, 0.02 + 1e-12, 0) == 0     # within the tolerance of the stop time
    finally:
        raw.FreeInstance(c)


@pytest.mark.parametrize("block", ALL)
def test_states_of_another_fmu_are_refused(block, build_block):
    raw, other = Raw(build_block(block)), Raw(build_block(_other(block)))
    c, oc = raw.initialized(), other.initialized()
    try:
        st = other.state(oc)
        assert raw.SetFMUstate(c, st) == 3
        assert raw.FreeFMUstate(c, C.byref(st)) == 3 and st   # not freed by the wrong FMU
        size = C.c_size_t()
        assert raw.SerializedFMUstateSize(c, st, C.byref(size)) == 3
        data = other.serialized(oc)
        buf = (C.c_byte * len(data)).from_buffer_copy(data)
        out = C.c_void_p()
        assert raw.DeSerializeFMUstate(c, buf, len(data), C.byref(out)) == 3 and not out
        mine = raw.state(c)
        assert raw.GetFMUstate(c, C.byref(st)) == 3             # will not overwrite a foreign state
        assert other.FreeFMUstate(oc, C.byref(st)) == 0
        assert raw.FreeFMUstate(c, C.byref(mine)) == 0
    finally:
        raw.FreeInstance(c)
        other.FreeInstance(oc)


@pytest.mark.parametrize("block", ALL)
def test_forged_states_are_refused(block, build_block):
    raw = Raw(build_block(block))
    c = raw.initialized()
    try:
        good = raw.serialized(c)
        out = C.c_void_p()
        garbage = (C.c_byte * len(good)).from_buffer_copy(bytes(len(good)))
        assert raw.DeSerializeFMUstate(c, garbage, len(good), C.byref(out)) == 3      # no tag
        assert raw.SetFMUstate(c, C.cast(garbage, C.c_void_p)) == 3
        for state in (0, 3, 1 << 12, -1, 1 << 3):   # not a state, two states, unknown, EventMode in CS
            forged = bytearray(good)
            forged[STATE_FIELD:STATE_FIELD + 4] = struct.pack("<i", state)
            buf = (C.c_byte * len(forged)).from_buffer_copy(bytes(forged))
            assert raw.DeSerializeFMUstate(c, buf, len(forged), C.byref(out)) == 3, state
            assert raw.SetFMUstate(c, C.cast(buf, C.c_void_p)) == 3, state
        for offset in (TAG_BYTES, TAG_BYTES + 32):   # time NaN, sample count NaN
            forged = bytearray(good)
            forged[offset:offset + 8] = struct.pack("<d", math.nan)
            buf = (C.c_byte * len(forged)).from_buffer_copy(bytes(forged))
            assert raw.DeSerializeFMUstate(c, buf, len(forged), C.byref(out)) == 3, offset
        assert not out
        assert raw.DoStep(c, 0.0, 1e-2, 0) == 0   # the instance is untouched
    finally:
        raw.FreeInstance(c)
