"""Randomized FMI call sequences: every status is a legal fmi2Status and the
process never crashes (seeded, 10^4 sequences per FMU)."""
import ctypes as C
import math

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

from fmi_harness import unzipped
from fmpy.fmi2 import calloc, free, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE

SEQUENCES = 10_000
dbl, u32, szt, ptr, i32 = C.c_double, C.c_uint, C.c_size_t, C.c_void_p, C.c_int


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


def fuzz(path, seed, sequences):
    raw = Raw(path)
    rng = np.random.default_rng(seed)
    nvr = len(raw.md.modelVariables)
    has_me = raw.md.modelExchange is not None
    guid = raw.md.guid.encode()
    buf = (dbl * 64)()
    ibuf = (i32 * 64)()
    vrs = (u32 * 64)()
    statuses = set()
    values = [0.0, 1.0, -1.0, 1e-3, 0.01, math.nan, math.inf, -math.inf, 1e300, 7.0]

    def fill(n):
        for i in range(n):
            vrs[i] = int(rng.integers(0, nvr + 3))
            buf[i] = values[int(rng.integers(len(values)))]
            ibuf[i] = int(rng.integers(-2, 8))

    for _ in range(sequences):
        kind = int(rng.integers(0, 2)) if has_me else 1
        c = raw.Instantiate(b"fuzz", kind, guid, b"", C.addressof(raw.callbacks), 0, 0)
        assert c, "instantiation failed"
        states = []
        t = 0.0
        for _ in range(int(rng.integers(5, 30))):
            op = int(rng.integers(0, 22))
            n = int(rng.integers(0, 4))
            fill(n)
            if op == 0:
                s = raw.SetupExperiment(c, 0, 0.0, 0.0, int(rng.integers(0, 2)), float(rng.choice([1.0, -1.0])))
            elif op == 1:
                s = raw.EnterInitializationMode(c)
            elif op in (2, 3):
                s = raw.ExitInitializationMode(c)
            elif op in (4, 5, 6):
                h = float(rng.choice([1e-3, 1e-2, 0.0, -1e-3, math.nan]))
                cp = t if rng.random() < 0.8 else t + 1.0
                s = raw.DoStep(c, cp, h, 0)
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
            else:
                s = raw.GetContinuousStates(c, buf, n) if rng.random() < 0.5 else raw.CancelStep(c)
            statuses.add(s)
            if math.isnan(t):
                t = 0.0
        for st in states:
            raw.FreeFMUstate(c, C.byref(st))
        raw.FreeInstance(c)
    return statuses


@pytest.mark.parametrize("block", ["arm2dof", "sensors"])
def test_random_call_sequences_never_crash(block, build_block):
    statuses = fuzz(build_block(block), seed=2000, sequences=SEQUENCES)
    assert statuses <= {0, 1, 2, 3}, statuses   # OK, warning, discard, error; never fatal or garbage
    assert {0, 3} <= statuses                   # both accepted and refused calls were exercised
