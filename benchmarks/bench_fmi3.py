"""Benchmark: the FMI 3 builds against the FMI 2 builds in our master (one command, ratios from one run).

    python benchmarks/bench_fmi3.py [--seconds 5] [--repeat 5]

System: the 5-FMU ``fdi_paper`` loop (benchmarks/bench_master.py's loader: stand-in parameter
sets if the fitted ones are missing), run all-FMI 2 and all-FMI 3 in the native core, interleaved,
best of ``--repeat`` per version and length; the step loop alone (the best short run subtracted
from the best long one). Prints the cost per
base step of each and the ratio FMI 3 / FMI 2 (the FMI 3 slaves go through the core's fmi2-shaped
adapters and the fmi3 layer; the results are bit-identical, which is checked here too).
"""
from __future__ import annotations

import argparse
import importlib.util
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _bench_master():
    spec = importlib.util.spec_from_file_location("bench_master", ROOT / "benchmarks" / "bench_master.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=5.0, help="simulated seconds of the long run (default 5)")
    p.add_argument("--repeat", type=int, default=5, help="interleaved repetitions, best kept (default 5)")
    args = p.parse_args(argv)
    from workflows.artifacts import ensure
    system2, what = _bench_master().load_system()
    import cosim
    system3 = cosim.load("fdi_paper")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for c in system3.loaded.components:
            system3.use(c.name, ensure(f"fmu3:{c.fmu.stem}"))
    long_t, short_t = args.seconds, 0.1
    runs = {(v, t): [] for v in (2, 3) for t in (short_t, long_t)}
    for system in (system2, system3):   # warm: libraries loaded, schedules cached
        system.simulate(stop_time=short_t)
    for _ in range(args.repeat):
        for version, system in ((2, system2), (3, system3)):
            for stop in (short_t, long_t):
                t = time.perf_counter()
                system.simulate(stop_time=stop)
                runs[version, stop].append(time.perf_counter() - t)
    steps = (long_t - short_t) / 1e-3
    best = {v: (min(runs[v, long_t]) - min(runs[v, short_t])) / steps for v in (2, 3)}
    r2, r3 = system2.simulate(stop_time=0.5), system3.simulate(stop_time=0.5)
    same = all(np.array_equal(r2[k], r3[k]) for k in r2.columns)
    s2, s3 = best[2], best[3]
    print(f"{what}, native core, {long_t:g} s at 1 ms, best of {args.repeat} interleaved")
    print(f"  FMI 2 builds: {s2 * 1e6:8.2f} us per base step")
    print(f"  FMI 3 builds: {s3 * 1e6:8.2f} us per base step")
    print(f"  ratio FMI 3 / FMI 2: {s3 / s2:.3f}   results bit-identical: {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
