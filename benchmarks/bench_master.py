"""Benchmark of the co-simulation master (one command, ratios from one run).

    python benchmarks/bench_master.py [--seconds 10] [--soak 1000000]

System: the 5-FMU closed loop of the ``fdi_paper`` scenario (trajectory,
controller, plant at 1 ms; sensors, fdi at 10 ms), 10 s. If the fitted
parameter sets are not built yet, stand-ins are used (true theta, the fdi
block's default parameters): the cost per step does not depend on them.

Compared, per base step, best of ``--repeat`` runs of the step loop alone
(instantiation and initialization excluded; fmpy.ssp: a short run subtracted):
- ours, native C core (Gauss-Seidel, recording every output),
- ours, pure-Python loop (same schedule),
- libcosim (libcosimpy, Jacobi, no recording; unpinned and pinned to one core),
- fmpy.ssp.simulate_ssp on the exported .ssp,
- a plain hand-written C loop over the same FMUs' fmi2 functions
  (benchmarks/c_loop.c), recording every output.
Then a soak run: ``--soak`` base steps at constant memory (one variable
recorded every 10 s, so the results stay small and any growth is a leak).
"""

from __future__ import annotations

import argparse
import atexit
import ctypes
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from ctypes import POINTER, c_char_p, c_double, c_int, c_long, c_uint, c_void_p
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cosim  # noqa: E402
from cosim.ssp import extract_ssp  # noqa: E402

#: Where a run's archives, stand-in parameter sets and the compiled C loop go; removed at exit.
SCRATCH = Path(tempfile.mkdtemp(prefix="bench-master-"))
atexit.register(shutil.rmtree, SCRATCH, ignore_errors=True)


def load_system():
    """The fdi_paper system, with stand-in parameter sets if the real ones are missing."""
    try:
        return cosim.load("fdi_paper"), "fdi_paper (fitted parameter sets)"
    except cosim.CosimError:
        pass
    from cosim.ssv import write_ssv
    from cosim.system import build_root

    tmp = Path(tempfile.mkdtemp(prefix="build-", dir=SCRATCH))
    (tmp / "params").mkdir()
    for name in ("trajectory", "adaptive", "arm2dof", "sensors", "fdi_pca"):
        src = build_root() / "fmus" / f"{name}.fmu"
        if not src.is_file():
            from workflows.artifacts import ensure

            src = ensure(f"fmu:{name}")
        (tmp / "fmus").mkdir(exist_ok=True)
        shutil.copy(src, tmp / "fmus" / f"{name}.fmu")
    write_ssv(tmp / "params" / "nn_theta.ssv", {f"theta0[{i}]": v for i, v in enumerate([1.0, 1, 1, 3, 3], 1)})
    write_ssv(tmp / "params" / "fdi_pca.ssv", {})
    os.environ["ARMCOSIM_BUILD"] = str(tmp)
    return cosim.load("fdi_paper"), "fdi_paper (stand-in parameter sets)"


def per_step(run, n_long, n_short, repeat=3):
    """Best-of-``repeat`` seconds per base step, setup cancelled."""
    best = []
    for _ in range(repeat):
        t = time.perf_counter()
        run(n_short)
        a = time.perf_counter() - t
        t = time.perf_counter()
        run(n_long)
        b = time.perf_counter() - t
        best.append((b - a) / (n_long - n_short))
    return min(best)


REPEAT = 5


def bench_ours(system, n, h, native):
    """Best-of-REPEAT step-loop time per base step (``Results.meta['loop_seconds']``)."""
    best = []
    for _ in range(REPEAT if native else 1):
        res = system.simulate(stop_time=n * h, native=native, timing=False, progress=False)
        best.append(res.meta["loop_seconds"] / n)
    return min(best)


def bench_libcosim(ssp_dir, n, h, pin):
    out = tempfile.mktemp(suffix=".npz")
    cmd = [sys.executable, "-m", "cosim.libcosim_run", str(ssp_dir), str(round(h * 1e9)), str(n), out, "--no-record"]
    if pin:
        cmd = ["taskset", "-c", "0"] + cmd
    best = None
    for _ in range(REPEAT):
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            return None, f"libcosim failed: {proc.stderr.strip().splitlines()[-1:] or proc.returncode}"
        wall = float(np.load(out)["wall"])
        best = wall if best is None else min(best, wall)
    return best / n, None


def bench_fmpy(ssp, n, h):
    try:
        from fmpy.ssp.simulation import simulate_ssp
    except ImportError as exc:
        return None, f"fmpy.ssp unavailable: {exc}"
    try:
        t = time.perf_counter()
        simulate_ssp(str(ssp), stop_time=(n // 10) * h / 10 * 10, step_size=h)
        a = time.perf_counter() - t
        t = time.perf_counter()
        simulate_ssp(str(ssp), stop_time=n * h, step_size=h)
        b = time.perf_counter() - t
        return (b - a) / (n - n // 10), None
    except Exception as exc:  # noqa: BLE001 - report, do not stop the benchmark
        return None, f"fmpy.ssp failed: {type(exc).__name__}: {str(exc)[:120]}"


def compile_c_loop():
    src = ROOT / "benchmarks" / "c_loop.c"
    out = Path(tempfile.mkdtemp(dir=SCRATCH)) / "c_loop.so"
    subprocess.run(["gcc", "-O2", "-fPIC", "-shared", "-o", str(out), str(src), "-ldl"], check=True)
    lib = ctypes.CDLL(str(out))
    lib.c_loop.restype = c_long
    return lib


def bench_c_loop(system, n, h, cpu=False, repeat=None):
    """Instantiate and initialize with cosim's slaves, then step in the plain C loop: best-of-REPEAT
    (or ``repeat``) seconds per base step (with ``cpu``, also the CPU seconds of that loop, per step)."""
    from cosim.algorithm import build_schedule, make_grid
    from cosim.execution import PythonLoop, instantiate
    from cosim.fmu_file import binary_path

    lib = compile_c_loop()
    loaded = system.loaded
    order = ["trajectory", "controller", "plant", "sensors", "fdi"]
    comps = [loaded.components[loaded.index(c)] for c in order]

    def vrs(c, names):
        a = (c_uint * len(names))(*[c.md.by_name[x].vr for x in names])
        return a

    real_out = [[v.name for v in c.md.outputs if v.type == "Real"] for c in comps]
    tr, ct, pl, se, fd = comps
    ctrl_in = vrs(ct, [f"{s}[{i}]" for s in ("qd", "dqd", "ddqd", "q", "dq") for i in (1, 2)])
    plant_tau = vrs(pl, ["tau[1]", "tau[2]"])
    sens_in = vrs(se, [f"{s}[{i}]" for s in ("q", "dq", "ddq") for i in (1, 2)])
    fdi_in = vrs(fd, [f"z[{i}]" for i in range(1, 7)])
    fdi_tau = vrs(fd, ["tau[1]", "tau[2]"]) if "tau[1]" in fd.md.by_name else None
    ib = [(3, [v.name for v in se.md.outputs if v.type == "Boolean"], 1),
          (4, [v.name for v in fd.md.outputs if v.type == "Boolean"], 1),
          (4, [v.name for v in fd.md.outputs if v.type == "Integer"], 0)]
    out_arrs = [vrs(c, names) for c, names in zip(comps, real_out)]
    row_len = sum(len(x) for x in real_out) + sum(len(x[1]) for x in ib)
    rows = np.zeros((1024, row_len))

    loop_times, cpu_times = [], []

    def run(k):
        grid = make_grid(loaded, None, k * h, h)
        sched = build_schedule(loaded, "gauss-seidel")
        slaves = instantiate(loaded, grid, {})
        try:
            py = PythonLoop(loaded, sched, grid, slaves, False)
            for s in slaves:
                s.enter_initialization_mode()
            py.exchange(0, init=True)
            for s in slaves:
                s.exit_initialization_mode()
            idx = [loaded.index(c) for c in order]
            inst = (c_void_p * 5)(*[slaves[i].instance for i in idx])
            libs = (c_char_p * 5)(*[str(binary_path(c.unpacked, c.md)).encode() for c in comps])
            outp = (POINTER(c_uint) * 5)(*[ctypes.cast(a, POINTER(c_uint)) for a in out_arrs])
            nout = (c_int * 5)(*[len(x) for x in real_out])
            ibv = (POINTER(c_uint) * 3)(*[ctypes.cast(vrs(comps[c], names), POINTER(c_uint)) for c, names, _ in ib])
            t0, c0 = time.perf_counter(), time.thread_time()
            got = lib.c_loop(inst, libs, outp, nout, ctrl_in, plant_tau, sens_in, fdi_in, fdi_tau, ibv,
                             (c_int * 3)(*[len(x[1]) for x in ib]), (c_int * 3)(*[x[0] for x in ib]),
                             (c_int * 3)(*[x[2] for x in ib]), c_long(k), c_double(h),
                             rows.ctypes.data_as(POINTER(c_double)), c_int(row_len))
            loop_times.append((time.perf_counter() - t0) / k)
            cpu_times.append((time.thread_time() - c0) / k)
            if got < 0:
                raise RuntimeError(f"c loop failed ({got})")
        finally:
            for s in slaves:
                s.free()

    for _ in range(REPEAT if repeat is None else repeat):
        run(n)
    return (min(loop_times), min(cpu_times)) if cpu else min(loop_times)


def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def soak(system, n, h):
    kw = dict(record=["plant.q[1]"], record_every=10_000, timing=False, progress=False)
    system.simulate(stop_time=20_000 * h, **kw)
    before = rss_mb()
    t = time.perf_counter()
    res = system.simulate(stop_time=n * h, **kw)
    wall = time.perf_counter() - t
    after = rss_mb()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return wall, before, after, peak, len(res)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--soak", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=5, help="best of N for the fast masters")
    args = ap.parse_args(argv)
    global REPEAT
    REPEAT = args.repeat
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    system, label = load_system()
    h = 0.001
    n = round(args.seconds / h)
    print(f"system: {label}; {len(system.components)} FMUs; {args.seconds:g} s at 1 ms = {n} base steps")
    ssp = system.export(Path(tempfile.mkdtemp(dir=SCRATCH)) / "bench.ssp")
    ssp_dir = extract_ssp(ssp)
    rows = {}
    rows["ours (native core)"] = (bench_ours(system, n, h, True), None)
    rows["plain C loop over fmi2"] = (bench_c_loop(system, n, h), None)
    rows["libcosim (unpinned)"] = bench_libcosim(ssp_dir, n, h, pin=False)
    if shutil.which("taskset"):
        rows["libcosim (pinned, 1 core)"] = bench_libcosim(ssp_dir, n, h, pin=True)
    rows["ours (pure Python loop)"] = (bench_ours(system, n, h, False), None)
    rows["fmpy.ssp"] = bench_fmpy(ssp, n, h)
    ours = rows["ours (native core)"][0]
    print(f"\n{'master':<28}{'us/step':>10}{'vs ours':>10}")
    for name, (sec, err) in rows.items():
        if sec is None:
            print(f"{name:<28}{'-':>10}{'':>10}  {err}")
        else:
            print(f"{name:<28}{sec * 1e6:>10.3f}{sec / ours:>9.2f}x")
    c = rows["plain C loop over fmi2"][0]
    lc = [v[0] for k, v in rows.items() if k.startswith("libcosim") and v[0]]
    print(f"\nours / C loop = {ours / c:.2f} (goal <= 1.1)")
    if lc:
        print(f"libcosim / ours = {min(lc) / ours:.1f} (best libcosim; goal >= 10)")
    try:  # the 3-FMU PD loop: the smallest closed loop, where a master's fixed cost per step shows most
        pd = cosim.load("pd")
        pd_ssp = extract_ssp(pd.export(Path(tempfile.mkdtemp(dir=SCRATCH)) / "pd.ssp"))
        a = bench_ours(pd, n, h, True)
        b, err = bench_libcosim(pd_ssp, n, h, pin=True)
        print(f"\npd loop (3 FMUs): ours {a * 1e6:.3f} us/step, libcosim pinned "
              + (f"{b * 1e6:.3f} us/step -> {b / a:.1f}x" if b else f"- ({err})"))
    except cosim.CosimError as exc:
        print(f"\npd loop skipped: {exc}")
    if args.soak:
        wall, before, after, peak, nrows = soak(system, args.soak, h)
        print(f"\nsoak: {args.soak} steps in {wall:.2f} s ({wall / args.soak * 1e6:.3f} us/step), "
              f"{nrows} rows (every 10 s), RSS {before:.1f} -> {after:.1f} MB "
              f"(growth {after - before:+.2f} MB), peak {peak:.1f} MB")


if __name__ == "__main__":
    main()
