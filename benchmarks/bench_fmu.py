"""Benchmark of the FMU toolchain on the plant (one command, ratios from one run).

    python benchmarks/bench_fmu.py [--steps 200000]

Prints: cold and warm build time of arm2dof.fmu (warm = cache hit), its size,
and the cost of one fmi2DoStep of 1 ms (one RK4 substep) measured
- from Python through fmpy's wrapper (FMU2Slave.doStep),
- from Python through bare ctypes,
- in a C loop through the shared library's fmi2DoStep,
against the peer measured in the same run: the same RK4 in C calling the
CasADi-generated derivatives directly (no FMI layer). The ratio C-loop/direct
is the cost of the FMI wrapper.
"""
from __future__ import annotations

import argparse
import ctypes as C
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200_000)
    args = ap.parse_args(argv)
    import os

    from fmu import codegen
    from fmu.build import build
    from models.plant import plant_block
    tmp = Path(tempfile.mkdtemp(prefix="bench-fmu-"))
    os.environ["ARMCOSIM_CACHE"] = str(tmp / "cache")
    cold = build(plant_block(), tmp / "cold")
    warm = build(plant_block(), tmp / "warm")
    size = cold.path.stat().st_size
    print(f"build arm2dof.fmu: cold {cold.seconds:.3f} s, warm {warm.seconds:.3f} s "
          f"(cache hit: {warm.cached}); ratio cold/warm {cold.seconds / warm.seconds:.1f}x; size {size / 1024:.1f} KiB")

    from fmi_harness import Harness
    n, h = args.steps, 1e-3
    hs = Harness(cold.path)
    hs.setup(**{"q0[1]": 0.3, "tau[1]": 1.0})
    t0 = time.perf_counter()
    for k in range(n // 10):
        hs.fmu.doStep(k * h, h)
    fmpy_ns = (time.perf_counter() - t0) / (n // 10) * 1e9
    lib = C.CDLL(hs.fmu.dll._name)
    step = lib.fmi2DoStep
    step.restype, step.argtypes = C.c_int, [C.c_void_p, C.c_double, C.c_double, C.c_int]
    comp = C.c_void_p(hs.fmu.component)
    base = n // 10
    t0 = time.perf_counter()
    for k in range(base, base + n // 10):
        step(comp, k * h, h, 1)
    ctypes_ns = (time.perf_counter() - t0) / (n // 10) * 1e9

    # C loops: compile the loop and the generated model functions together
    src = tmp / "src"
    src.mkdir()
    text, header = codegen.generate_c(codegen.model_functions(plant_block()))
    (src / "model_functions.c").write_text(text)
    (src / "model_functions.h").write_text(header)
    so = tmp / "loops.so"
    subprocess.run(["cc", "-O2", "-fPIC", "-shared", "-o", str(so), str(ROOT / "benchmarks" / "fmu_step_loop.c"),
                    str(src / "model_functions.c"), "-ldl", "-lm"], check=True)
    loops = C.CDLL(str(so))
    loops.fmi_loop.restype = C.c_double
    loops.fmi_loop.argtypes = [C.c_char_p, C.c_void_p, C.c_long, C.c_double]
    loops.direct_loop.restype = C.c_double
    loops.direct_loop.argtypes = [C.c_void_p, C.c_long, C.c_double, C.POINTER(C.c_double)]
    # fmi_loop starts at t = 0: use a fresh instance
    hs2 = Harness(cold.path, name="cloop")
    hs2.setup(**{"q0[1]": 0.3, "tau[1]": 1.0})
    c_ns = loops.fmi_loop(hs2.fmu.dll._name.encode(), C.c_void_p(hs2.fmu.component), n, h)
    p = (C.c_double * 10)(2, 1, 1, 1, 9.81, 0, 0, 0, 0, 1e-3)
    direct_ns = loops.direct_loop(C.cast(loops.mdl_derivatives, C.c_void_p), n, h, p)
    print(f"fmi2DoStep (1 ms, one RK4 substep), {n} steps:")
    print(f"  fmpy wrapper   {fmpy_ns:8.0f} ns  ({fmpy_ns / direct_ns:6.1f}x direct)")
    print(f"  bare ctypes    {ctypes_ns:8.0f} ns  ({ctypes_ns / direct_ns:6.1f}x direct)")
    print(f"  C loop (FMI)   {c_ns:8.0f} ns  ({c_ns / direct_ns:6.2f}x direct)")
    print(f"  direct RK4     {direct_ns:8.0f} ns  (peer: generated functions, no FMI layer)")
    hs.close()
    hs2.close()


if __name__ == "__main__":
    main()
