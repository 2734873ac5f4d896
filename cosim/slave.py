"""An FMI 2.0 or FMI 3.0 co-simulation slave over raw ctypes.

An FMI 3 binary (found under an FMI 3 platform tuple folder, ``binaries/x86_64-linux``)
is driven through its fmi3 functions with the same call order below: the start and
stop time given to ``setup_experiment`` go to fmi3EnterInitializationMode, the
instance is made with ``eventModeUsed = false`` (sample instants inside a step are
the FMU's business, as in FMI 2), and for the native core it is wrapped in an
``Fmi3Instance`` whose fmi2-shaped functions (core.c's ``cosim_fmi3_*``) the loop
calls as it calls an FMI 2 slave's.

Call order (enforced; a call in the wrong state raises ``RuntimeError`` naming
the expected and the actual state, like the Reference-FMUs do inside the FMU)::

    Slave(...)                          -> "instantiated"    (fmi2Instantiate)
    setup_experiment(t0)                   "instantiated"
    set_*(parameters, start values)        "instantiated"
    enter_initialization_mode()         -> "initialization"
    set_* / get_*  (initial exchange)      "initialization"
    exit_initialization_mode()          -> "step_complete"
    { set_*(inputs); get_*(outputs); do_step(t, h) }*   "step_complete"
    terminate()                         -> "terminated"
    reset()                             -> "instantiated"    (fmi2Reset: reuse for another run)
    free()                              -> "freed"

Any FMU status of Discard, Error or Fatal raises :class:`cosim.errors.ModelError`
naming the component and the fmi2 function, with the FMU's last log messages;
the slave then moves to "error" (only ``free`` is allowed).

Value references are resolved by the caller once; every get/set takes
preallocated ctypes arrays (:class:`VrArray`) so nothing is built per step.
"""

from __future__ import annotations

import ctypes
from ctypes import (CFUNCTYPE, POINTER, Structure, c_bool, c_char_p, c_double, c_int, c_size_t,
                    c_uint, c_void_p)
from urllib.parse import unquote, urlparse
from pathlib import Path

from . import binary
from .cache import display_name
from .errors import BadFileError, ModelError

fmi2Component = c_void_p
fmi2Status = c_int
STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")

LoggerT = CFUNCTYPE(None, c_void_p, c_char_p, c_int, c_char_p, c_char_p)
Logger3T = CFUNCTYPE(None, c_void_p, c_int, c_char_p, c_char_p)
AllocT = CFUNCTYPE(c_void_p, c_size_t, c_size_t)
FreeT = CFUNCTYPE(None, c_void_p)
StepFinishedT = CFUNCTYPE(None, c_void_p, c_int)


class CallbackFunctions(Structure):
    """``fmi2CallbackFunctions``; function pointers kept as raw addresses."""

    _fields_ = [("logger", c_void_p), ("allocateMemory", c_void_p), ("freeMemory", c_void_p),
                ("stepFinished", c_void_p), ("componentEnvironment", c_void_p)]


_libc = ctypes.CDLL(None)
_CALLOC = ctypes.cast(_libc.calloc, c_void_p).value
_FREE = ctypes.cast(_libc.free, c_void_p).value

#: Capacity of a run's log (older half dropped when full).
LOG_BYTES = 65536


class RunLog:
    """Where the FMUs of one run log to (the ``componentEnvironment`` of their callbacks).

    One per run, so runs in several threads (Dask workers with threads) never
    share a buffer or see each other's messages. With the native core its C
    logger formats the messages' varargs into a buffer owned here; without a
    compiler a Python logger keeps them unformatted.
    """

    def __init__(self):
        self._core = _native_core()
        self._messages: list[str] = []
        if self._core is not None:
            from .native.build import CLog

            self._buf = ctypes.create_string_buffer(LOG_BYTES)
            self._log = CLog(ctypes.cast(self._buf, c_void_p), LOG_BYTES, 0)
            self.env = ctypes.addressof(self._log)
            self.logger = ctypes.cast(self._core.cosim_logger, c_void_p).value
            self.logger3 = ctypes.cast(self._core.cosim_fmi3_logger, c_void_p).value
        else:
            self._log = None
            self.env = id(self)
            _PY_LOGS[self.env] = self
            self.logger = ctypes.cast(_py_logger, c_void_p).value
            self.logger3 = ctypes.cast(_py_logger3, c_void_p).value

    def messages(self) -> list[str]:
        """Every message kept, oldest first."""
        if self._log is not None:
            text = ctypes.string_at(self._buf, self._log.len).decode(errors="replace")
            return [m for m in text.split("\n") if m]
        return list(self._messages)

    def recent(self, instance: str | None = None, n: int = 5) -> list[str]:
        """The last ``n`` messages (of one instance, if given)."""
        msgs = self.messages()
        if instance is not None:
            msgs = [m for m in msgs if m.startswith(f"[{instance}]")]
        return msgs[-n:]

    def clear(self):
        """Forget every message (an instance reused for another run starts with a clean log)."""
        if self._log is not None:
            self._log.len = 0
            self._buf[0] = b"\0"
        self._messages.clear()

    def close(self):
        _PY_LOGS.pop(self.env, None)


def _native_core():
    try:
        from .native.build import load_core

        return load_core()
    except Exception:  # noqa: BLE001 - no compiler: fall back, messages unformatted
        return None


#: Python fallback logger (no native core): env -> its RunLog
_PY_LOGS: dict[int, RunLog] = {}


@LoggerT
def _py_logger(env, instance, status, category, message):  # pragma: no cover - FMU driven
    log = _PY_LOGS.get(env or 0)
    if log is None:
        return
    _py_append(log, instance, status, category, message)


def _py_append(log, instance, status, category, message):  # pragma: no cover - FMU driven
    log._messages.append(
        f"[{(instance or b'?').decode(errors='replace')}] {STATUS[status] if 0 <= status < 6 else status} "
        f"{(category or b'').decode(errors='replace')}: {(message or b'').decode(errors='replace')}")
    del log._messages[:-200]


#: Python fallback logger of FMI 3 instances: address of its Fmi3Instance -> (RunLog, instance name)
_PY_FMI3: dict[int, tuple] = {}


@Logger3T
def _py_logger3(env, status, category, message):  # pragma: no cover - FMU driven
    log, name = _PY_FMI3.get(env or 0, (None, None))
    if log is not None:
        _py_append(log, name, status, category, message)


_FUNCS = {
    "fmi2Instantiate": (c_void_p, [c_char_p, c_int, c_char_p, c_char_p, POINTER(CallbackFunctions), c_int, c_int]),
    "fmi2FreeInstance": (None, [c_void_p]),
    "fmi2SetupExperiment": (c_int, [c_void_p, c_int, c_double, c_double, c_int, c_double]),
    "fmi2EnterInitializationMode": (c_int, [c_void_p]),
    "fmi2ExitInitializationMode": (c_int, [c_void_p]),
    "fmi2Terminate": (c_int, [c_void_p]),
    "fmi2DoStep": (c_int, [c_void_p, c_double, c_double, c_int]),
    "fmi2GetReal": (c_int, [c_void_p, POINTER(c_uint), c_size_t, POINTER(c_double)]),
    "fmi2SetReal": (c_int, [c_void_p, POINTER(c_uint), c_size_t, POINTER(c_double)]),
    "fmi2GetInteger": (c_int, [c_void_p, POINTER(c_uint), c_size_t, POINTER(c_int)]),
    "fmi2SetInteger": (c_int, [c_void_p, POINTER(c_uint), c_size_t, POINTER(c_int)]),
    "fmi2GetBoolean": (c_int, [c_void_p, POINTER(c_uint), c_size_t, POINTER(c_int)]),
    "fmi2SetBoolean": (c_int, [c_void_p, POINTER(c_uint), c_size_t, POINTER(c_int)]),
}


_B = POINTER(c_bool)
_FUNCS3 = {
    "fmi3InstantiateCoSimulation": (c_void_p, [c_char_p, c_char_p, c_char_p, c_bool, c_bool, c_bool, c_bool,
                                               c_void_p, c_size_t, c_void_p, c_void_p, c_void_p]),
    "fmi3FreeInstance": (None, [c_void_p]),
    "fmi3EnterInitializationMode": (c_int, [c_void_p, c_bool, c_double, c_double, c_bool, c_double]),
    "fmi3ExitInitializationMode": (c_int, [c_void_p]),
    "fmi3Terminate": (c_int, [c_void_p]),
    "fmi3DoStep": (c_int, [c_void_p, c_double, c_double, c_bool, _B, _B, _B, POINTER(c_double)]),
    "fmi3GetFloat64": (c_int, [c_void_p, POINTER(c_uint), c_size_t, POINTER(c_double), c_size_t]),
    "fmi3SetFloat64": (c_int, [c_void_p, POINTER(c_uint), c_size_t, POINTER(c_double), c_size_t]),
    "fmi3GetInt32": (c_int, [c_void_p, POINTER(c_uint), c_size_t, POINTER(c_int), c_size_t]),
    "fmi3SetInt32": (c_int, [c_void_p, POINTER(c_uint), c_size_t, POINTER(c_int), c_size_t]),
    "fmi3GetBoolean": (c_int, [c_void_p, POINTER(c_uint), c_size_t, _B, c_size_t]),
    "fmi3SetBoolean": (c_int, [c_void_p, POINTER(c_uint), c_size_t, _B, c_size_t]),
}
#: What the master calls of an FMI 3 binary.
MASTER3 = tuple(_FUNCS3)
#: Folder of an FMI 3 binary for this machine (an FMI 3 platform tuple; FMI 2's is linux64).
FMI3_PLATFORM = "x86_64-linux"


def fmi_version_of(path: Path) -> int:
    """3 for a binary under an FMI 3 platform tuple folder, else 2."""
    return 3 if Path(path).parent.name == FMI3_PLATFORM else 2


class FmiLibrary:
    """The fmi2 (or fmi3) functions of one FMU binary, resolved once.

    The file is checked (:mod:`cosim.binary`) before it is mapped, so a
    truncated or garbage binary raises instead of crashing the process.
    ``version`` is 2 or 3 (:func:`fmi_version_of`).
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.version = fmi_version_of(self.path)
        name = display_name(self.path)
        bad = binary.problems(self.path, binary.MASTER if self.version == 2 else MASTER3)
        if bad:
            raise BadFileError(f"{name}: FMU binary {bad[0]}")
        try:
            self.dll = ctypes.CDLL(str(self.path))
        except OSError as exc:
            raise BadFileError(f"{name}: cannot load FMU binary ({exc})") from None
        for fname, (res, args) in (_FUNCS if self.version == 2 else _FUNCS3).items():
            try:
                f = getattr(self.dll, fname)
            except AttributeError:
                raise BadFileError(f"{name}: FMU binary does not export {fname}") from None
            f.restype, f.argtypes = res, args
            setattr(self, fname[4:], f)

    def reset_function(self):
        """``fmi2Reset``, or None if the binary does not export it (it is resolved only when asked for)."""
        f = getattr(self.dll, f"fmi{self.version}Reset", None)
        if f is not None:
            f.restype, f.argtypes = c_int, [c_void_p]
        return f

    def address(self, name: str) -> int:
        """Raw address of ``fmi2<name>`` (for the native core); of an FMI 3 binary, the core's
        fmi2-shaped adapter ``cosim_fmi3_<name>`` over its fmi3 function."""
        if self.version == 3:
            from .native.build import load_core
            return ctypes.cast(getattr(load_core(), f"cosim_fmi3_{name[4].lower()}{name[5:]}"), c_void_p).value
        return ctypes.cast(getattr(self.dll, name), c_void_p).value


class VrArray:
    """Preallocated value references and a value buffer of one FMI type."""

    def __init__(self, vrs, type_: str, vr_array=None):
        self.n = len(vrs)
        self.type = type_
        # (``vr_array``: the references as a ready C array, shared with other arrays: never written)
        self.vrs = vr_array if vr_array is not None else (c_uint * max(self.n, 1))(*vrs)
        ct = c_double if type_ == "Real" else c_int
        self.values = (ct * max(self.n, 1))()
        self._bools = None

    def bools(self):
        """A C bool buffer of the same size (FMI 3 Booleans), made on first use."""
        if self._bools is None:
            self._bools = (c_bool * max(self.n, 1))()
        return self._bools


def _resource_path(resource_uri: str) -> str:
    """FMI 3 takes the resources folder as a path ending in '/', FMI 2 as a file:// URI."""
    if resource_uri.startswith("file:"):
        return unquote(urlparse(resource_uri).path).rstrip("/") + "/"
    return resource_uri


class Slave:
    """One FMU instance (see the module docstring for the call order).

    Parameters
    ----------
    library : FmiLibrary
    name : str
        Instance (component) name, used in every message.
    guid : str
    resource_uri : str
        ``file://`` URI of the unpacked ``resources`` directory.
    logging : bool
        Ask the FMU to log (fmi2Instantiate's loggingOn).
    """

    def __init__(self, library: FmiLibrary, name: str, guid: str, resource_uri: str, logging: bool = False,
                 log: RunLog | None = None):
        self.lib = library
        self.name = name
        self.state = "instantiated"
        self.log = log if log is not None else RunLog()
        self.version = library.version
        self._start = (0.0, None)
        if self.version == 3:
            inst = self._instantiate3(library, name, guid, resource_uri, logging)
        else:
            self._callbacks = CallbackFunctions(self.log.logger, _CALLOC, _FREE, None, self.log.env)
            inst = library.Instantiate(name.encode(), 1, guid.encode(), resource_uri.encode(),
                                       ctypes.byref(self._callbacks), 0, int(logging))
        if not inst:
            self.state = "error"
            what = "fmi3InstantiateCoSimulation" if self.version == 3 else "fmi2Instantiate"
            raise ModelError(f"component {name!r}: {what} failed ({self.last_message()})", component=name)
        if self.version == 3:
            self._adapter.instance = inst
            self.fmu = inst                                  # the fmi3Instance
            self.instance = ctypes.addressof(self._adapter)   # what the native core steps
        else:
            self.fmu = self.instance = inst
        self._flags = (c_bool(), c_bool(), c_bool(), c_double())

    def _instantiate3(self, library, name, guid, resource_uri, logging):
        from .native.build import CFmi3Instance
        self._name_bytes = name.encode()
        a = self._adapter = CFmi3Instance()
        for field in ("doStep", "setFloat64", "getFloat64", "setInt32", "getInt32", "setBoolean", "getBoolean"):
            setattr(a, field, ctypes.cast(getattr(library.dll, f"fmi3{field[0].upper()}{field[1:]}"), c_void_p).value)
        a.log = self.log.env if self.log._log is not None else None
        a.name = self._name_bytes
        env = ctypes.addressof(a)
        if a.log is None:   # no native core: the Python logger finds the run's log by the address
            _PY_FMI3[env] = (self.log, self._name_bytes)
        return library.InstantiateCoSimulation(name.encode(), guid.encode(), _resource_path(resource_uri).encode(),
                                               False, bool(logging), False, False, None, 0, env,
                                               self.log.logger3, None)

    def last_message(self) -> str:
        """The FMU's last logged message, or ``"no message logged"``."""
        return "; ".join(self.log.recent(self.name, 1)) or "no message logged"

    # -- state machine ----------------------------------------------------
    def _expect(self, *states):
        if self.state not in states:
            raise RuntimeError(
                f"component {self.name!r}: call needs state {' or '.join(states)} but was {self.state}")

    def _check(self, status: int, function: str, time: float | None = None):
        if status <= 1:
            return
        self.state = "error"
        at = f" at t={time:.9g}" if time is not None else ""
        raise ModelError(
            f"component {self.name!r}: {function} returned {STATUS[status] if 0 <= status < 6 else status}{at} "
            f"({self.last_message()})", component=self.name, time=time)

    def setup_experiment(self, start_time: float, stop_time: float | None = None):
        self._expect("instantiated")
        if self.version == 3:   # FMI 3 takes them on entering initialization mode
            self._start = (start_time, stop_time)
            return
        self._check(self.lib.SetupExperiment(self.instance, 0, 0.0, start_time,
                                             int(stop_time is not None), stop_time or 0.0),
                    "fmi2SetupExperiment")

    def enter_initialization_mode(self):
        self._expect("instantiated")
        if self.version == 3:
            start, stop = self._start
            self._check(self.lib.EnterInitializationMode(self.fmu, False, 0.0, start, stop is not None,
                                                         stop or 0.0), "fmi3EnterInitializationMode")
        else:
            self._check(self.lib.EnterInitializationMode(self.instance), "fmi2EnterInitializationMode")
        self.state = "initialization"

    def exit_initialization_mode(self):
        self._expect("initialization")
        self._check(self.lib.ExitInitializationMode(self.fmu), f"fmi{self.version}ExitInitializationMode")
        self.state = "step_complete"

    def do_step(self, t: float, h: float):
        self._expect("step_complete")
        if self.version == 3:
            e, term, early, last = self._flags
            self._check(self.lib.DoStep(self.fmu, t, h, True, ctypes.byref(e), ctypes.byref(term),
                                        ctypes.byref(early), ctypes.byref(last)), "fmi3DoStep", t)
        else:
            self._check(self.lib.DoStep(self.instance, t, h, 1), "fmi2DoStep", t)

    def _call3(self, kind: str, arr: VrArray, time):
        """fmi3Get/Set<Float64|Int32|Boolean> of ``arr`` (Booleans through a C bool buffer)."""
        fmi3_type = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}[arr.type]
        f = getattr(self.lib, f"{kind}{fmi3_type}")
        if arr.type != "Boolean":
            self._check(f(self.fmu, arr.vrs, arr.n, arr.values, arr.n), f"fmi3{kind}{fmi3_type}", time)
            return
        b = arr.bools()
        if kind == "Set":
            for i in range(arr.n):
                b[i] = bool(arr.values[i])
        self._check(f(self.fmu, arr.vrs, arr.n, b, arr.n), f"fmi3{kind}Boolean", time)
        if kind == "Get":
            for i in range(arr.n):
                arr.values[i] = int(b[i])

    def set(self, arr: VrArray, time: float | None = None):
        """Set ``arr.values`` for ``arr.vrs``."""
        if arr.n == 0:
            return
        self._expect("instantiated", "initialization", "step_complete")
        if self.version == 3:
            return self._call3("Set", arr, time)
        f = {"Real": self.lib.SetReal, "Integer": self.lib.SetInteger, "Boolean": self.lib.SetBoolean}[arr.type]
        self._check(f(self.instance, arr.vrs, arr.n, arr.values), f"fmi2Set{arr.type}", time)

    def get(self, arr: VrArray, time: float | None = None):
        """Fill ``arr.values`` for ``arr.vrs``."""
        if arr.n == 0:
            return
        self._expect("initialization", "step_complete")
        if self.version == 3:
            return self._call3("Get", arr, time)
        f = {"Real": self.lib.GetReal, "Integer": self.lib.GetInteger, "Boolean": self.lib.GetBoolean}[arr.type]
        self._check(f(self.instance, arr.vrs, arr.n, arr.values), f"fmi2Get{arr.type}", time)

    def reset(self):
        """``fmi2Reset``: back to "instantiated" with the FMU's start values, for another run.

        Raises
        ------
        cosim.errors.ModelError
            If the FMU has no fmi2Reset or it fails (then only ``free`` is allowed).
        """
        f = self.lib.reset_function()
        if f is None:
            self.state = "error"
            raise ModelError(f"component {self.name!r}: the FMU has no fmi{self.version}Reset", component=self.name)
        self._check(f(self.fmu), f"fmi{self.version}Reset")
        self.state = "instantiated"

    def terminate(self):
        if self.state in ("step_complete", "initialization"):
            self.lib.Terminate(self.fmu)
            self.state = "terminated"

    def free(self):
        if getattr(self, "instance", None):
            if self.state in ("step_complete", "initialization"):
                try:
                    self.terminate()
                except Exception:  # noqa: BLE001
                    pass
            self.lib.FreeInstance(self.fmu)
            self.instance = self.fmu = None
            if self.version == 3:
                _PY_FMI3.pop(ctypes.addressof(self._adapter), None)
            self.state = "freed"

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.free()
        except Exception:  # noqa: BLE001
            pass
