"""FMI call-sequence probes of one FMU binary, over bare ctypes (no state checks of ours).

The probes are written in FMI 2's calls; an FMI 3 binary is driven through
:class:`Binary3`, which maps each onto its FMI 3 counterpart (``fmi2SetupExperiment``
keeps the times for ``fmi3EnterInitializationMode``, Reals are Float64, Integers
Int32, Booleans C ``bool``) and words every message in FMI 3's names.

Run in the child process of :mod:`cosim.check_block` (a crash here must not
take the checker down). Each probe returns ``(status, message)`` with status
``"pass"``, ``"warn"``, ``"fail"`` or ``"skip"``; ``mark(text)`` is called
before every FMI call so the parent can say where a crash happened.

Probes
------
:func:`call_sequence`
    instantiate, setupExperiment, enter/exit initialization, steps (outputs
    read and finite after each), terminate, reset, the same again (it must
    repeat the first run bit for bit), terminate, free.
:func:`illegal_calls`
    calls FMI 2 forbids in the instance's state (doStep before
    initialization, exitInitializationMode without enter, enter twice,
    doStep after terminate), an unknown value reference and setting an
    output. Refused (Discard/Error/Fatal) passes; accepted (OK/Warning) is a
    warning; a status outside fmi2Status fails; a crash fails (in the parent).
:func:`state_round_trip`
    where ``canGetAndSetFMUstate``: get the state, step, set it back, step
    again: the outputs must repeat bit for bit.
"""

from __future__ import annotations

import ctypes as C
import math

import re

from .fmu_file import binary_path
from .slave import CallbackFunctions, Logger3T, _CALLOC, _FREE, RunLog, _resource_path

STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
_dbl, _ptr, _i32, _szt = C.c_double, C.c_void_p, C.c_int, C.c_size_t
_SIGNATURES = {
    "fmi2Instantiate": (_ptr, [C.c_char_p, _i32, C.c_char_p, C.c_char_p, _ptr, _i32, _i32]),
    "fmi2FreeInstance": (None, [_ptr]),
    "fmi2SetupExperiment": (_i32, [_ptr, _i32, _dbl, _dbl, _i32, _dbl]),
    "fmi2EnterInitializationMode": (_i32, [_ptr]), "fmi2ExitInitializationMode": (_i32, [_ptr]),
    "fmi2Terminate": (_i32, [_ptr]), "fmi2Reset": (_i32, [_ptr]),
    "fmi2GetReal": (_i32, [_ptr, _ptr, _szt, _ptr]), "fmi2SetReal": (_i32, [_ptr, _ptr, _szt, _ptr]),
    "fmi2GetInteger": (_i32, [_ptr, _ptr, _szt, _ptr]), "fmi2GetBoolean": (_i32, [_ptr, _ptr, _szt, _ptr]),
    "fmi2DoStep": (_i32, [_ptr, _dbl, _dbl, _i32]),
}
_STATE_SIGNATURES = {
    "fmi2GetFMUstate": (_i32, [_ptr, _ptr]), "fmi2SetFMUstate": (_i32, [_ptr, _ptr]),
    "fmi2FreeFMUstate": (_i32, [_ptr, _ptr]),
}
STEPS = 20


class ProbeError(Exception):
    """A call returned a bad status (the probe's verdict is fail with this message)."""


def _bind(lib, path, required: dict, optional: dict) -> dict:
    """The functions of ``lib`` named in ``required`` and ``optional`` ({name: (restype,
    argtypes)}), typed; a missing required one is a ProbeError naming the binary ``path``."""
    functions, missing = {}, []
    for name, (res, args) in {**required, **optional}.items():
        try:
            fn = getattr(lib, name)
        except AttributeError:
            if name in required:
                missing.append(name)
            continue
        fn.restype, fn.argtypes = res, args
        functions[name] = fn
    if missing:
        raise ProbeError(f"{path.name} does not export {', '.join(missing)}")
    return functions


class Binary:
    """The fmi2 functions of one FMU, resolved once; every call goes through :meth:`call`."""

    def __init__(self, unpacked, md, mark):
        self.md, self.mark = md, mark
        self.resources = (unpacked / "resources").resolve().as_uri().encode()
        path = binary_path(unpacked, md)
        self.lib = C.CDLL(str(path))
        self.f = _bind(self.lib, path, _SIGNATURES, _STATE_SIGNATURES)
        self.log = RunLog()   # this binary's own log (the logger's componentEnvironment)
        self.callbacks = CallbackFunctions(self.log.logger, _CALLOC, _FREE, None, self.log.env)
        self.instances = 0

    def call(self, name, *args, what=None):
        self.mark(self.say(what or name))
        return self.f[name](*args)

    def say(self, text: str) -> str:
        """``text`` in this binary's FMI version's names (FMI 2: as it is)."""
        return text

    def last_message(self, instance) -> str:
        return "; ".join(self.log.recent(instance, 1)) or "no message logged"

    def instantiate(self):
        self.instances += 1
        inst_name = f"probe{self.instances}"
        inst = self.call("fmi2Instantiate", inst_name.encode(), 1, self.md.guid.encode(), self.resources,
                         C.addressof(self.callbacks), 0, 0)
        if not inst:
            raise ProbeError(f"fmi2Instantiate returned NULL ({self.last_message(inst_name)})")
        return inst, inst_name




#: FMI 2 names the probes use -> FMI 3's, for the messages of an FMI 3 binary
_FMI3_WORDS = {
    "fmi2Instantiate": "fmi3InstantiateCoSimulation", "fmi2GetReal": "fmi3GetFloat64",
    "fmi2SetReal": "fmi3SetFloat64", "fmi2GetInteger": "fmi3GetInt32", "fmi2GetBoolean": "fmi3GetBoolean",
    "fmi2GetFMUstate": "fmi3GetFMUState", "fmi2SetFMUstate": "fmi3SetFMUState",
    "fmi2FreeFMUstate": "fmi3FreeFMUState", "canGetAndSetFMUstate": "canGetAndSetFMUState",
    "fmi2Status": "fmi3Status", "fmi2Error": "fmi3Error", "FMI 2": "FMI 3",
    "fmi2SetupExperiment": "setting the start time (for fmi3EnterInitializationMode)",
}
_FMI3_PATTERN = re.compile("|".join(sorted(map(re.escape, _FMI3_WORDS), key=len, reverse=True)) + r"|fmi2(?=[A-Z])")
_B = C.POINTER(C.c_bool)
_SIGNATURES3 = {
    "fmi3InstantiateCoSimulation": (_ptr, [C.c_char_p, C.c_char_p, C.c_char_p, C.c_bool, C.c_bool, C.c_bool,
                                           C.c_bool, _ptr, _szt, _ptr, _ptr, _ptr]),
    "fmi3FreeInstance": (None, [_ptr]),
    "fmi3EnterInitializationMode": (_i32, [_ptr, C.c_bool, _dbl, _dbl, C.c_bool, _dbl]),
    "fmi3ExitInitializationMode": (_i32, [_ptr]), "fmi3Terminate": (_i32, [_ptr]), "fmi3Reset": (_i32, [_ptr]),
    "fmi3GetFloat64": (_i32, [_ptr, _ptr, _szt, _ptr, _szt]), "fmi3SetFloat64": (_i32, [_ptr, _ptr, _szt, _ptr, _szt]),
    "fmi3GetInt32": (_i32, [_ptr, _ptr, _szt, _ptr, _szt]), "fmi3GetBoolean": (_i32, [_ptr, _ptr, _szt, _B, _szt]),
    "fmi3DoStep": (_i32, [_ptr, _dbl, _dbl, C.c_bool, _B, _B, _B, C.POINTER(_dbl)]),
}
_STATE_SIGNATURES3 = {
    "fmi3GetFMUState": (_i32, [_ptr, _ptr]), "fmi3SetFMUState": (_i32, [_ptr, _ptr]),
    "fmi3FreeFMUState": (_i32, [_ptr, _ptr]),
}


class Binary3(Binary):
    """The fmi3 functions of one FMU behind the FMI 2 calls the probes make (see the module docstring)."""

    def __init__(self, unpacked, md, mark):
        self.md, self.mark = md, mark
        self.resources = _resource_path((unpacked / "resources").resolve().as_uri()).encode()
        path = binary_path(unpacked, md)
        self.lib = C.CDLL(str(path))
        fn3 = _bind(self.lib, path, _SIGNATURES3, _STATE_SIGNATURES3)
        self.messages: list[str] = []
        self.logger = Logger3T(self._log)
        self.times: dict[int, tuple] = {}
        self.instances = 0
        flags = (C.c_bool(), C.c_bool(), C.c_bool(), _dbl())
        step_flags = [C.byref(x) for x in flags]

        def get_bool(inst, vrs, n, out):
            buf = (C.c_bool * max(1, n))()
            status = fn3["fmi3GetBoolean"](inst, vrs, n, buf, n)
            for k in range(n):
                out[k] = int(buf[k])
            return status

        def setup(inst, tol_defined, tol, start, stop_defined, stop):
            self.times[inst] = (start, bool(stop_defined), stop)
            return 0

        def enter(inst):
            start, stop_defined, stop = self.times.get(inst, (0.0, False, 0.0))
            return fn3["fmi3EnterInitializationMode"](inst, False, 0.0, start, stop_defined, stop)

        self.f = {
            "fmi2FreeInstance": fn3["fmi3FreeInstance"],
            "fmi2SetupExperiment": setup, "fmi2EnterInitializationMode": enter,
            "fmi2ExitInitializationMode": fn3["fmi3ExitInitializationMode"],
            "fmi2Terminate": fn3["fmi3Terminate"], "fmi2Reset": fn3["fmi3Reset"],
            "fmi2GetReal": lambda i, v, n, x: fn3["fmi3GetFloat64"](i, v, n, x, n),
            "fmi2SetReal": lambda i, v, n, x: fn3["fmi3SetFloat64"](i, v, n, x, n),
            "fmi2GetInteger": lambda i, v, n, x: fn3["fmi3GetInt32"](i, v, n, x, n),
            "fmi2GetBoolean": get_bool,
            "fmi2DoStep": lambda i, t, h, _no_set_prior: fn3["fmi3DoStep"](i, t, h, True, *step_flags),
        }
        for two, three in (("fmi2GetFMUstate", "fmi3GetFMUState"), ("fmi2SetFMUstate", "fmi3SetFMUState"),
                           ("fmi2FreeFMUstate", "fmi3FreeFMUState")):
            if three in fn3:
                self.f[two] = fn3[three]
        self._instantiate = fn3["fmi3InstantiateCoSimulation"]

    def _log(self, env, status, category, message):  # pragma: no cover - FMU driven
        self.messages.append((message or b"").decode("utf-8", "replace"))

    def say(self, text: str) -> str:
        return _FMI3_PATTERN.sub(lambda m: _FMI3_WORDS.get(m.group(0), "fmi3"), text)

    def last_message(self, instance) -> str:
        return self.messages[-1] if self.messages else "no message logged"

    def instantiate(self):
        self.instances += 1
        inst_name = f"probe{self.instances}"
        self.mark("fmi3InstantiateCoSimulation")
        inst = self._instantiate(inst_name.encode(), self.md.guid.encode(), self.resources, False, True, False,
                                 False, None, 0, None, self.logger, None)
        if not inst:
            raise ProbeError(f"fmi3InstantiateCoSimulation returned NULL ({self.last_message(inst_name)})")
        return inst, inst_name


def binary(unpacked, md, mark) -> Binary:
    """The probes' view of the FMU's binary: :class:`Binary` (FMI 2) or :class:`Binary3` (FMI 3)."""
    return (Binary3 if md.fmi_version.startswith("3") else Binary)(unpacked, md, mark)


class Values:
    """Preallocated value references and buffers of the slot's ports present in the FMU."""

    def __init__(self, md, contract):
        ports = [p for p in contract.ports if p.name in md.by_name]
        ins = [md.by_name[p.name] for p in ports if md.by_name[p.name].causality == "input"
               and md.by_name[p.name].type == "Real"]
        outs = [md.by_name[p.name] for p in ports if md.by_name[p.name].causality == "output"]
        self.in_vrs = (C.c_uint * max(1, len(ins)))(*[v.vr for v in ins])
        self.in_vals = (C.c_double * max(1, len(ins)))(*[float(v.start or 0.0) for v in ins])
        self.n_in = len(ins)
        self.groups = []
        for t in ("Real", "Integer", "Boolean"):
            vs = [v for v in outs if v.type == t]
            if vs:
                ct = C.c_double if t == "Real" else C.c_int
                self.groups.append((t, vs, (C.c_uint * len(vs))(*[v.vr for v in vs]), (ct * len(vs))()))
        self.outputs = outs


def _ok(b: Binary, status, function, instance, t=None):
    if status in (0, 1):
        return
    at = f" at t={t:.6g}" if t is not None else ""
    label = STATUS[status] if 0 <= status < len(STATUS) else f"status {status} (not an fmi2Status)"
    raise ProbeError(f"{function} returned {label}{at} ({b.last_message(instance)})")


def _init(b: Binary, vals: Values):
    inst, name = b.instantiate()
    _ok(b, b.call("fmi2SetupExperiment", inst, 0, 0.0, 0.0, 0, 0.0), "fmi2SetupExperiment", name)
    if vals.n_in:
        _ok(b, b.call("fmi2SetReal", inst, vals.in_vrs, vals.n_in, vals.in_vals, what="fmi2SetReal (inputs)"),
            "fmi2SetReal", name)
    _ok(b, b.call("fmi2EnterInitializationMode", inst), "fmi2EnterInitializationMode", name)
    _ok(b, b.call("fmi2ExitInitializationMode", inst), "fmi2ExitInitializationMode", name)
    return inst, name


def _read(b: Binary, vals: Values, inst, name, t) -> list:
    out = []
    getter = {"Real": "fmi2GetReal", "Integer": "fmi2GetInteger", "Boolean": "fmi2GetBoolean"}
    for t_, vs, vrs, buf in vals.groups:
        _ok(b, b.call(getter[t_], inst, vrs, len(vs), buf), getter[t_], name, t)
        for v, x in zip(vs, buf):
            if t_ == "Real" and not math.isfinite(x):
                raise ProbeError(f"output {v.name!r} is {x} at t={t:.6g} (read with fmi2GetReal)")
            out.append(x)
    return out


def _steps(b, vals, inst, name, h, t0=0.0, n=STEPS):
    rows = []
    for k in range(n):
        t = t0 + k * h
        _ok(b, b.call("fmi2DoStep", inst, t, h, 1, what=f"fmi2DoStep at t={t:.6g}"), "fmi2DoStep", name, t)
        rows.append(_read(b, vals, inst, name, t + h))
    return rows


def call_sequence(b: Binary, contract) -> tuple[str, str]:
    vals = Values(b.md, contract)
    h = contract.step
    try:
        inst, name = _init(b, vals)
        first = [_read(b, vals, inst, name, 0.0)] + _steps(b, vals, inst, name, h)
        _ok(b, b.call("fmi2Terminate", inst), "fmi2Terminate", name)
        _ok(b, b.call("fmi2Reset", inst), "fmi2Reset", name)
        _ok(b, b.call("fmi2SetupExperiment", inst, 0, 0.0, 0.0, 0, 0.0, what="fmi2SetupExperiment after reset"),
            "fmi2SetupExperiment after fmi2Reset", name)
        if vals.n_in:
            _ok(b, b.call("fmi2SetReal", inst, vals.in_vrs, vals.n_in, vals.in_vals), "fmi2SetReal", name)
        _ok(b, b.call("fmi2EnterInitializationMode", inst), "fmi2EnterInitializationMode after fmi2Reset", name)
        _ok(b, b.call("fmi2ExitInitializationMode", inst), "fmi2ExitInitializationMode after fmi2Reset", name)
        again = [_read(b, vals, inst, name, 0.0)] + _steps(b, vals, inst, name, h)
        _ok(b, b.call("fmi2Terminate", inst), "fmi2Terminate", name)
        b.call("fmi2FreeInstance", inst)
    except ProbeError as exc:
        return "fail", str(exc)
    if again != first:
        k = next(i for i, (a, c) in enumerate(zip(first, again)) if a != c)
        return "fail", (f"after fmi2Reset the run does not repeat: outputs differ at t={k * h:.6g} "
                        "(fmi2Reset must return the FMU to its state after fmi2Instantiate)")
    return "pass", (f"instantiate, setup, initialize, {STEPS} steps of {h:g} s (outputs finite), terminate, reset, "
                    "the same again (identical), terminate, free")


def illegal_calls(b: Binary, contract) -> tuple[str, str]:
    vals = Values(b.md, contract)
    h = contract.step
    accepted, refused = [], []
    bad_vr = (C.c_uint * 1)(max((v.vr for v in b.md.variables), default=0) + 100000)
    buf = (C.c_double * 1)(1.0)
    real_out = next((v for v in vals.outputs if v.type == "Real"), None)

    def fresh(init):
        inst, name = _init(b, vals) if init else b.instantiate()
        if not init:
            _ok(b, b.call("fmi2SetupExperiment", inst, 0, 0.0, 0.0, 0, 0.0), "fmi2SetupExperiment", name)
        return inst, name

    cases = [
        ("fmi2DoStep before initialization", False,
         lambda i: b.call("fmi2DoStep", i, 0.0, h, 1, what="fmi2DoStep before initialization")),
        ("fmi2ExitInitializationMode without fmi2EnterInitializationMode", False,
         lambda i: b.call("fmi2ExitInitializationMode", i, what="fmi2ExitInitializationMode without enter")),
        ("fmi2EnterInitializationMode twice", False,
         lambda i: (b.call("fmi2EnterInitializationMode", i),
                    b.call("fmi2EnterInitializationMode", i, what="fmi2EnterInitializationMode twice"))[1]),
        ("fmi2DoStep after fmi2Terminate", True,
         lambda i: (b.call("fmi2Terminate", i),
                    b.call("fmi2DoStep", i, 0.0, h, 1, what="fmi2DoStep after fmi2Terminate"))[1]),
        (f"fmi2GetReal of an unknown value reference ({bad_vr[0]})", True,
         lambda i: b.call("fmi2GetReal", i, bad_vr, 1, buf, what="fmi2GetReal of an unknown value reference")),
    ]
    if real_out is not None:
        vr = (C.c_uint * 1)(real_out.vr)
        cases.append((f"fmi2SetReal on output {real_out.name!r}", True,
                      lambda i: b.call("fmi2SetReal", i, vr, 1, buf, what=f"fmi2SetReal on output {real_out.name}")))
    try:
        for label, init, call in cases:
            inst, name = fresh(init)
            status = call(inst)
            if not isinstance(status, int) or not 0 <= status <= 4:
                return "fail", f"{label} returned {status!r}, which is not an fmi2Status"
            (refused if status >= 2 else accepted).append(f"{label} ({STATUS[status]})")
            b.call("fmi2FreeInstance", inst, what=f"fmi2FreeInstance after {label}")
    except ProbeError as exc:
        return "fail", str(exc)
    if accepted:
        return "warn", (f"accepted {len(accepted)} of {len(cases)} illegal calls: {'; '.join(accepted)} "
                        "(FMI 2 forbids them in that state; importers expect fmi2Error); no crash")
    return "pass", f"refused all {len(cases)} illegal calls without crashing: {'; '.join(refused)}"


def state_round_trip(b: Binary, contract) -> tuple[str, str]:
    if not b.md.can_get_set_state:
        return "skip", "canGetAndSetFMUstate is not claimed"
    missing = [n for n in _STATE_SIGNATURES if n not in b.f]
    if missing:
        return "fail", f"claims canGetAndSetFMUstate but does not export {', '.join(missing)}"
    vals = Values(b.md, contract)
    h, n = contract.step, 5
    try:
        inst, name = _init(b, vals)
        _steps(b, vals, inst, name, h, 0.0, n)
        state = C.c_void_p()
        _ok(b, b.call("fmi2GetFMUstate", inst, C.byref(state)), "fmi2GetFMUstate", name)
        first = _steps(b, vals, inst, name, h, n * h, n)
        _ok(b, b.call("fmi2SetFMUstate", inst, state), "fmi2SetFMUstate", name)
        again = _steps(b, vals, inst, name, h, n * h, n)
        _ok(b, b.call("fmi2FreeFMUstate", inst, C.byref(state)), "fmi2FreeFMUstate", name)
        b.call("fmi2FreeInstance", inst)
    except ProbeError as exc:
        return "fail", str(exc)
    if first != again:
        return "fail", "after fmi2SetFMUstate the steps do not repeat the ones taken from that state"
    return "pass", f"get state at t={n * h:g}, {n} steps, set it back, the same {n} steps repeat bit for bit"


PROBES = {"call-sequence": call_sequence, "illegal-calls": illegal_calls, "state": state_round_trip}
