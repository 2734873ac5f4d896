"""Drive an FMU through fmpy's low-level classes, capturing what it logs.

Shared by the FMU contract tests of every block.
"""
from __future__ import annotations

import atexit
import contextlib
import shutil
import tempfile
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.fmi2 import calloc, free  # noqa: F401  (fmpy's own allocator callbacks)

_UNZIPPED: dict[str, str] = {}
_ROOT: list[Path] = []


def unzipped(path) -> str:
    """Extract an FMU once per process, under a directory removed when the process exits (not
    only pytest's: tests/sanitizer_driver.py drives the fuzz harness in a child Python)."""
    key = str(path)
    if key not in _UNZIPPED:
        if not _ROOT:
            _ROOT.append(Path(tempfile.mkdtemp(prefix="armcosim-tests-")))
            atexit.register(shutil.rmtree, _ROOT[0], ignore_errors=True)
        _UNZIPPED[key] = extract(key, unzipdir=tempfile.mkdtemp(dir=_ROOT[0]))
    return _UNZIPPED[key]


class Harness:
    """One FMU instance plus the messages it logged.

    ``h.fmu`` is fmpy's FMU2Slave/FMU2Model; ``h.vr[name]`` the value reference
    of a variable; ``h.log`` the list of logged messages.
    """

    def __init__(self, path, kind: str = "CS", name: str = "instance"):
        self.path = Path(path)
        directory = unzipped(path)
        self.md = read_model_description(directory)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.variables = {v.name: v for v in self.md.modelVariables}
        cls = FMU2Slave if kind == "CS" else FMU2Model
        iface = self.md.coSimulation if kind == "CS" else self.md.modelExchange
        self.fmu = cls(guid=self.md.guid, unzipDirectory=directory, modelIdentifier=iface.modelIdentifier,
                       instanceName=name)
        self.log: list[str] = []
        self._callbacks = fmi2CallbackFunctions()
        self._logger = fmi2CallbackLoggerTYPE(self._record)
        self._callbacks.logger = self._logger
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu.instantiate(callbacks=self._callbacks)

    def _record(self, env, instance, status, category, message):
        self.log.append(message.decode())

    def setup(self, start=0.0, **values):
        """setupExperiment, enterInitializationMode, set values, exitInitializationMode."""
        self.fmu.setupExperiment(startTime=start)
        self.fmu.enterInitializationMode()
        self.set(**values)
        self.fmu.exitInitializationMode()
        return self

    def set(self, **values):
        for name, value in values.items():
            name = name.replace("__", ".")
            v = self.variables[name]
            if v.type == "Real":
                self.fmu.setReal([v.valueReference], [float(value)])
            elif v.type == "Integer":
                self.fmu.setInteger([v.valueReference], [int(value)])
            else:
                self.fmu.setBoolean([v.valueReference], [bool(value)])

    def set_values(self, values: dict):
        """Like :meth:`set`, with a dict of structured names."""
        for name, value in values.items():
            self.set(**{name: value})

    def get(self, *names):
        out = []
        for name in names:
            v = self.variables[name]
            getter = {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger,
                      "Boolean": self.fmu.getBoolean}[v.type]
            out.append(getter([v.valueReference])[0])
        return out

    def last_error(self) -> str:
        return self.log[-1] if self.log else ""

    def expect_error(self, call, *args, **kwargs) -> str:
        """Run ``call``; it must fail with fmi2Error. Returns the logged reason."""
        n = len(self.log)
        try:
            call(*args, **kwargs)
        except FMICallException:
            assert len(self.log) > n, "fmi2Error without a logged reason"
            return self.log[-1]
        raise AssertionError(f"{getattr(call, '__name__', call)} did not fail")

    def close(self):
        with contextlib.suppress(Exception):
            self.fmu.terminate()
        self.fmu.freeInstance()
        # No freeLibrary: fmpy's dlclose can unload a library another open
        # instance of the same FMU still runs in.


@contextlib.contextmanager
def harness(path, kind="CS", name="instance"):
    h = Harness(path, kind, name)
    try:
        yield h
    finally:
        h.close()
