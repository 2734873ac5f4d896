"""Run an SSP system in libcosim (libcosimpy) in a child process.

Used through :func:`cosim.foreign.run` (cross-checks, the interop matrix) and
by ``benchmarks/bench_master.py``. libcosim segfaults on some inputs (a slave
whose instantiation fails, an SSD without a step size), which must not take
the caller down: hence a child. Records every Real, Integer and Boolean output
after each step; a step libcosim reports as failed ends the run with
``complete=False`` (see :mod:`cosim.foreign` for the file format).

Usage: ``python -m cosim.libcosim_run SYSTEM_DIR_OR_SSP STEP_NS N_STEPS OUT.npz [--no-record]``
"""

from __future__ import annotations

import sys
import time

USAGE = "python -m cosim.libcosim_run SYSTEM_DIR_OR_SSP STEP_NS N_STEPS OUT.npz [--no-record]"


def main(argv=None):
    from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    from cosim.foreign import RowRecorder, parse_args, save_run

    path, h_ns, n, out, record = parse_args(sys.argv[1:] if argv is None else argv, USAGE)
    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_ssp_file(ssp_path=path, step_size=h_ns)
    obs = CosimObserver.create_last_value()
    ex.add_observer(observer=obs)
    kinds = {CosimVariableType.REAL.value: ("Real", obs.last_real_values),
             CosimVariableType.INTEGER.value: ("Integer", obs.last_integer_values),
             CosimVariableType.BOOLEAN.value: ("Boolean", obs.last_boolean_values)}
    columns, types, reads = [], [], []
    for info in ex.slave_infos():
        name = info.name.decode()
        outs = [v for v in ex.slave_variables(info.index)
                if v.causality == CosimVariableCausality.OUTPUT.value and v.type in kinds]
        for type_code, (type_name, getter) in kinds.items():
            group = [v for v in outs if v.type == type_code]
            if group:
                columns += [f"{name}.{v.name.decode()}" for v in group]
                types += [type_name] * len(group)
                reads.append((getter, info.index, [v.reference for v in group]))
    rec, error = RowRecorder(columns), ""
    t0 = time.perf_counter()
    if not record:
        if not ex.step(n):
            error = "libcosim reported a failed step"
    for k in range(n if record else 0):
        if not ex.step(1):
            error = f"libcosim reported a failed step at t = {k * h_ns / 1e9:.9g} s"
            break
        row = []
        for getter, index, refs in reads:
            row += [float(v) for v in getter(index, refs)]
        error = rec.add((k + 1) * h_ns / 1e9, row) or ""
        if error:
            break
    wall = time.perf_counter() - t0
    save_run(out, rec.times, rec.rows, columns, types, complete=not error, error=error, wall=wall)


if __name__ == "__main__":
    main()
