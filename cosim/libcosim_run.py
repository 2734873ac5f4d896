"""Run an SSP system in libcosim (libcosimpy) for cross-checks and benchmarks.

Meant to be run in a child process (``python -m cosim.libcosim_run``):
libcosim segfaults on some inputs (see FIELD-NOTES), which must not take the
caller down. Writes an ``.npz`` with ``time`` and one array per
``component.variable`` (every Real output), sampled after every step.

Usage: ``python -m cosim.libcosim_run SYSTEM_DIR_OR_SSP STEP_NS N_STEPS OUT.npz [--no-record]``
"""

from __future__ import annotations

import sys
import time


def main(argv=None):
    import numpy as np
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    argv = sys.argv[1:] if argv is None else argv
    path, h_ns, n, out = argv[0], int(argv[1]), int(argv[2]), argv[3]
    record = "--no-record" not in argv
    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_ssp_file(ssp_path=path, step_size=h_ns)
    obs = CosimObserver.create_last_value()
    ex.add_observer(observer=obs)
    cols, refs = [], []
    for info in ex.slave_infos():
        name = info.name.decode()
        outs = [v for v in ex.slave_variables(info.index) if v.causality == 2 and v.type == 0]
        cols += [f"{name}.{v.name.decode()}" for v in outs]
        refs.append((info.index, [v.reference for v in outs]))
    data = np.empty((n, len(cols))) if record else None
    t0 = time.perf_counter()
    if record:
        for k in range(n):
            ex.step(1)
            row = []
            for idx, vr in refs:
                row += obs.last_real_values(idx, vr)
            data[k] = row
    else:
        ex.step(n)
    wall = time.perf_counter() - t0
    res = {"time": (np.arange(1, n + 1) * h_ns) / 1e9, "wall": np.array(wall)}
    if record:
        res.update({c: data[:, i] for i, c in enumerate(cols)})
    np.savez(out, **res)


if __name__ == "__main__":
    main()
