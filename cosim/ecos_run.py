"""Run an SSP system in Ecos (``ecospy``) in a child process.

Used through :func:`cosim.foreign.run`. What it does is what an Ecos user does
with one of our exported archives::

    sim = EcosSimulation(ssp_path="nn.ssp", step_size=0.001)
    sim.init(parameter_set="parameters")      # every component's bindings
    sim.step(1); sim.get_real("plant::q[1]")  # ...

Ecos's wheel dlopens ``libtbb.so.12`` without bringing it; the ``tbb`` wheel
does: :func:`load_tbb` finds it there (or in the system) and loads it first,
so no ``LD_LIBRARY_PATH`` is needed. Ecos ignores ``fmi2DoStep``'s status and
keeps stepping a failed FMU, so the run stops at the first non-finite output
(``complete=False``). Every Real, Integer and Boolean output of every
component (read from the FMUs' model descriptions) is recorded after each step.

Usage: ``python -m cosim.ecos_run SYSTEM.ssp STEP_NS N_STEPS OUT.npz [--no-record]``
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys
import time
from pathlib import Path

from cosim.ssp import EXPORT_PARAMETER_SET

USAGE = "python -m cosim.ecos_run SYSTEM.ssp STEP_NS N_STEPS OUT.npz [--no-record]"
#: The ParameterSet name ``init`` is given: the name every exported set has.
PARAMETER_SET = EXPORT_PARAMETER_SET


def tbb_library() -> str | None:
    """Path of ``libtbb.so.12`` from the ``tbb`` wheel, else the system's, else None."""
    from importlib import metadata

    try:
        for f in metadata.distribution("tbb").files or []:
            if f.name.startswith("libtbb.so.12"):
                p = Path(f.locate())
                if p.is_file():
                    return str(p)
    except metadata.PackageNotFoundError:
        pass
    candidate = Path(sys.prefix) / "lib" / "libtbb.so.12"
    return str(candidate) if candidate.is_file() else ctypes.util.find_library("tbb")


def load_tbb() -> None:
    """Load ``libtbb.so.12`` process-wide so that ecospy's library finds it.

    Raises
    ------
    cosim.foreign.EngineError
        If no libtbb is installed (``pip install tbb``).
    """
    from cosim.foreign import EngineError

    path = tbb_library()
    if path is None:
        raise EngineError("Ecos needs libtbb.so.12, which its wheel does not bring: pip install tbb")
    ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)


def recorded_outputs(ssp) -> tuple[list[str], list[str], list[str]]:
    """``(columns, types, identifiers)`` of every recorded output of the archive's components."""
    from cosim.fmu_file import read_fmu
    from cosim.foreign import RECORDED_TYPES
    from cosim.ssp import read_ssp

    columns, types, ids = [], [], []
    for comp in read_ssp(ssp).components:
        md, _ = read_fmu(comp.path)
        for v in md.variables:
            if v.causality == "output" and v.type in RECORDED_TYPES:
                columns.append(f"{comp.name}.{v.name}")
                types.append(v.type)
                ids.append(f"{comp.name}::{v.name}")
    return columns, types, ids


def main(argv=None):
    from cosim.foreign import EngineError, RowRecorder, parse_args, save_run

    path, h_ns, n, out, record = parse_args(sys.argv[1:] if argv is None else argv, USAGE)
    load_tbb()
    from ecospy import EcosLib, EcosSimulation

    EcosLib.set_log_level("warn")
    columns, types, ids = recorded_outputs(path) if record else ([], [], [])
    getters = {"Real": "get_real", "Integer": "get_integer", "Boolean": "get_bool"}
    rec, error = RowRecorder(columns), ""
    with EcosSimulation(ssp_path=str(path), step_size=h_ns / 1e9) as sim:
        reads = [getattr(sim, getters[t]) for t in types]
        if not sim.init(parameter_set=PARAMETER_SET):
            raise EngineError(f"Ecos could not initialize {path}: {EcosLib.get_last_error()}")
        t0 = time.perf_counter()
        if not record:
            sim.step(n)
        for _ in range(n if record else 0):
            error = rec.add(sim.step(1), [float(read(i)) for read, i in zip(reads, ids)]) or ""
            if error:
                error += " (Ecos does not stop at a failed fmi2DoStep)"
                break
        wall = time.perf_counter() - t0
        sim.terminate()
    save_run(out, rec.times, rec.rows, columns, types, complete=not error, error=error, wall=wall)


if __name__ == "__main__":
    main()
