"""Per-FMU cost breakdown: each shipped block's step against the generated functions it calls.

    python benchmarks/bench_fmu.py [--repeat 5] [--blocks arm2dof,adaptive] [--no-callgrind]

For every shipped block, in the scenario that uses it (``fdi_paper`` for the
plant, trajectory, adaptive controller, sensors and fdi_pca; ``fdi_model``,
``pd``, ``ct_exact`` for the others):

1. The scenario runs once (Gauss-Seidel, one lap) recording every output;
   from it come the block's input values at each of its communication points
   and the master's ops on it (which fmi2Get*/fmi2Set* calls, in which order:
   the plant's ``q, dq`` are read before its torque is set, ``ddq`` after).
2. **FMU step**: a fresh instance is driven by a C loop
   (``benchmarks/fmu_step_loop.c``) exactly as the master drives it (those
   ops with the recorded inputs, then ``fmi2DoStep``), nothing else in the
   loop; best of ``--repeat``. The outputs it reads are checked against the
   loop's recording (``replay`` column: ``exact`` when bit for bit).
3. **bare**: the CasADi-generated functions the FMU called per step (the
   counts come from callgrind), each timed alone in a C loop with
   arguments from the run (no FMI layer): calls x ns per call, summed. The
   ratio FMU/bare is the cost of the wrapper and the integrator around the
   generated code.
4. **Instructions** (``valgrind --tool=callgrind``, repeatable on a noisy
   machine): per step, everything inside the FMU's fmi2 functions, and the
   part inside the generated functions (with the libm calls they make).
5. **--timing**: what ``armcosim run --timing`` reports for the component in
   the same scenario (the time inside its fmi2 calls per step of it; best of
   ``--repeat`` runs), to compare with the FMU step: the same quantity, measured
   inside the master with the other FMUs sharing the caches.
6. Per generated function: calls per step, ns and instructions per call, and
   CasADi's operation count (``Function.n_instructions``) with the
   transcendental calls among them (sin, cos, atan2, acos, sqrt, ...).

Times are nanoseconds per communication step of the FMU (its own step: 1 ms
or 10 ms); the machine is shared, so wall times vary run to run (``--repeat``
takes the best), instruction counts do not.
"""
from __future__ import annotations

import argparse
import atexit
import ctypes as C
import os
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: block -> (scenario, component) that drives it
CASES = {
    "trajectory": ("fdi_paper", "trajectory"),
    "adaptive": ("fdi_paper", "controller"),
    "arm2dof": ("fdi_paper", "plant"),
    "sensors": ("fdi_paper", "sensors"),
    "fdi_pca": ("fdi_paper", "fdi"),
    "fdi_model": ("fdi_model", "fdi"),
    "pd": ("pd", "controller"),
    "computed_torque": ("ct_exact", "controller"),
}
TYPE_CODE = {"Real": 0, "Integer": 1, "Boolean": 2}
#: CasADi operations counted as transcendental (library calls in the generated C)
TRANSCENDENTAL = ("OP_SIN", "OP_COS", "OP_TAN", "OP_ASIN", "OP_ACOS", "OP_ATAN", "OP_ATAN2", "OP_SQRT", "OP_EXP",
                  "OP_LOG", "OP_POW", "OP_CONSTPOW", "OP_ERF", "OP_TANH", "OP_SINH", "OP_COSH", "OP_FLOOR",
                  "OP_CEIL", "OP_FMOD", "OP_ERFINV", "OP_LOG1P", "OP_EXPM1", "OP_HYPOT")


class CFmi(C.Structure):
    _fields_ = [(n, C.c_void_p) for n in ("doStep", "setReal", "getReal", "setInteger", "getInteger",
                                          "setBoolean", "getBoolean")]


class CBenchOp(C.Structure):
    _fields_ = [("set", C.c_int), ("type", C.c_int), ("n", C.c_int), ("vrs", C.POINTER(C.c_uint)),
                ("col", C.c_int)]


class CBare(C.Structure):
    _fields_ = [("out0", C.c_void_p), ("out1", C.c_void_p), ("step", C.c_void_p), ("sample", C.c_void_p),
                ("nx", C.c_int), ("nz", C.c_int), ("ny0", C.c_int), ("iw", C.c_void_p), ("w", C.c_void_p)]


def _dbl(a: np.ndarray):
    return a.ctypes.data_as(C.POINTER(C.c_double))


@dataclass
class Case:
    """One block in its scenario: how the master drives it and with which inputs."""

    block: str
    scenario: str
    component: str
    step: float                 # its communication step, s
    ops: list                   # (set, type, vrs, col)
    trace: np.ndarray           # points x set values
    got_ref: np.ndarray         # points x got values, as the loop recorded them
    times: np.ndarray           # points + 1
    guid: str
    library: Path               # shipped binary
    uri: str
    starts: list                # (vr, type, value)
    t0: float
    stop: float
    mid: dict = field(default_factory=dict)   # input name -> value at the middle of the run
    timing_ns: float = float("nan")          # armcosim run --timing, per FMU step


def prepare(block: str, system, res) -> Case:
    """The master's ops on the block's component and the inputs it received in ``res``."""
    from cosim.algorithm import OP_GET, OP_PREFETCH, OP_SET, build_schedule, make_grid
    from cosim.fmu_file import binary_path

    scenario, comp = CASES[block]
    loaded = system.loaded
    ci = loaded.index(comp)
    lc = loaded.components[ci]
    grid = make_grid(loaded, None, None, None)
    sched = build_schedule(loaded, "gauss-seidel")
    slot_col = {}
    for cj, c in enumerate(loaded.components):
        for v in c.md.outputs:
            slot_col[len(slot_col)] = res.columns.index(f"{c.name}.{v.name}")
    k = grid.k[ci]
    points = np.arange(0, grid.n_total, k)
    data = res.data
    ops, set_cols, got_cols = [], [], []
    for op in sched.ops:
        if op.slave != ci or op.kind not in (OP_SET, OP_GET, OP_PREFETCH):
            continue
        if op.kind == OP_SET:
            vals = data[np.ix_(points, [slot_col[s] for s in op.idx])]
            if op.factor is not None:
                vals = vals * np.asarray(op.factor) + np.asarray(op.offset)
            ops.append((1, TYPE_CODE[op.type], list(op.vrs), sum(len(c) for c in set_cols)))
            set_cols.append(vals.T)
        else:
            ops.append((0, TYPE_CODE[op.type], list(op.vrs), sum(len(c) for c in got_cols)))
            got_cols.append(data[np.ix_(points, [slot_col[s] for s in op.idx])].T)
    trace = np.ascontiguousarray(np.vstack(set_cols).T) if set_cols else np.zeros((len(points), 1))
    got = np.ascontiguousarray(np.vstack(got_cols).T) if got_cols else np.zeros((len(points), 1))
    times = np.array([grid.time(n) for n in points] + [grid.time(min(points[-1] + k, grid.n_total))])
    starts = [(lc.md.by_name[n].vr, lc.md.by_name[n].type, v) for n, v in lc.starts.items()]
    mid = {}
    j = len(points) // 2
    for op, cols in zip([o for o in sched.ops if o.slave == ci and o.kind == OP_SET], set_cols):
        for name, vals in zip(op.names, cols):
            mid[name] = float(vals[j])
    return Case(block, scenario, comp, k * grid.h_ns / 1e9, ops, trace, got, times, lc.md.guid,
                binary_path(lc.unpacked, lc.md), (lc.unpacked / "resources").resolve().as_uri(), starts,
                grid.time(0), grid.stop_time, mid)


# ---------------------------------------------------------------- the C loops
def compile_loops(tmp: Path) -> C.CDLL:
    so = tmp / "loops.so"
    subprocess.run(["cc", "-O2", "-fPIC", "-shared", "-o", str(so), str(ROOT / "benchmarks" / "fmu_step_loop.c")],
                   check=True)
    return _load_loops(so)


def _load_loops(so: Path) -> C.CDLL:
    lib = C.CDLL(str(so))
    lib.replay.restype = C.c_double
    lib.replay.argtypes = [C.POINTER(CFmi), C.c_void_p, C.POINTER(CBenchOp), C.c_int, C.POINTER(C.c_double),
                           C.c_int, C.POINTER(C.c_double), C.c_long, C.POINTER(C.c_double), C.c_int]
    lib.time_function.restype = C.c_double
    lib.time_function.argtypes = [C.c_void_p, C.c_void_p, C.c_void_p, C.c_void_p, C.c_void_p, C.c_long]
    lib.null_replay.restype = C.c_double
    lib.null_replay.argtypes = lib.replay.argtypes[2:]
    lib.bare_loop.restype = C.c_double
    lib.bare_loop.argtypes = [C.POINTER(CBare), C.POINTER(C.c_double), C.c_long] + [C.POINTER(C.c_double)] * 9
    return lib


def new_instance(case: Case, library: Path):
    """An initialized instance of the case's FMU from ``library`` (its inputs at the first point set)."""
    from cosim.slave import FmiLibrary, Slave, VrArray

    lib = FmiLibrary(library)
    s = Slave(lib, case.component, case.guid, case.uri)
    s.setup_experiment(case.t0, case.stop)
    for t in ("Real", "Integer", "Boolean"):
        items = [(vr, v) for vr, ty, v in case.starts if ty == t]
        if items:
            arr = VrArray([vr for vr, _ in items], t)
            for i, (_, v) in enumerate(items):
                arr.values[i] = float(v) if t == "Real" else int(v)
            s.set(arr)
    s.enter_initialization_mode()
    for set_, ty, vrs, col in case.ops:
        if set_:
            t = ("Real", "Integer", "Boolean")[ty]
            arr = VrArray(vrs, t)
            for i in range(len(vrs)):
                v = case.trace[0, col + i]
                arr.values[i] = v if t == "Real" else int(v)
            s.set(arr)
    s.exit_initialization_mode()
    return s


def _ops(case: Case):
    keep = []
    ops = (CBenchOp * max(1, len(case.ops)))()
    for i, (set_, ty, vrs, col) in enumerate(case.ops):
        v = (C.c_uint * len(vrs))(*vrs)
        keep.append(v)
        ops[i] = CBenchOp(set_, ty, len(vrs), v, col)
    return ops, keep


def replay(loops, case: Case, library: Path | None, n_points: int | None = None):
    """ns per point of the C replay on a fresh instance (``library`` None: the null FMU), and the values
    it read."""
    ops, keep = _ops(case)
    n = len(case.trace) if n_points is None else min(n_points, len(case.trace))
    got = np.zeros((n, case.got_ref.shape[1]))
    tail = (ops, len(case.ops), _dbl(case.trace), case.trace.shape[1], _dbl(case.times), n, _dbl(got), got.shape[1])
    if library is None:
        return loops.null_replay(*tail), got
    s = new_instance(case, library)
    try:
        fmi = CFmi(*[s.lib.address(f"fmi2{n[0].upper()}{n[1:]}") for n, _ in CFmi._fields_])
        ns = loops.replay(C.byref(fmi), s.instance, *tail)
        if ns < 0:
            raise RuntimeError(f"{case.block}: replay failed at point {int(-1 - ns)} ({s.last_message()})")
        return ns, got
    finally:
        s.free()


# ---------------------------------------------------------------- generated functions alone
def fmu_sources(case: Case, system, tmp: Path) -> Path:
    """The case's FMU sources (from the FMU file the scenario loaded)."""
    lc = system.loaded.components[system.loaded.index(case.component)]
    src = tmp / case.block / "sources"
    src.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(lc.fmu) as zf:
        for name in zf.namelist():
            if name.startswith("sources/"):
                (src / Path(name).name).write_bytes(zf.read(name))
    return src


def bare_library(src: Path, tmp: Path) -> C.CDLL:
    """model_functions.c compiled as the FMU compiles it, symbols visible."""
    from fmu.compiler import GENERATED_FLAGS
    flags = [f for f in GENERATED_FLAGS if f not in ("-fvisibility=hidden", "-Werror")]
    so = tmp / f"bare-{src.parent.name}.so"
    subprocess.run(["cc", *flags, "-shared", "-o", str(so), str(src / "model_functions.c"), "-lm"], check=True)
    return C.CDLL(str(so))


def function_arguments(block, case: Case) -> dict:
    """Named argument values for the generated functions: the component's parameters, its inputs at
    the middle of the run, and the initial states."""
    import casadi as ca
    p = block.default_vector("p")
    starts = {n: v for n, v in ((next(r.name for r in _table(block).rows if r.vr == vr), v)
                                for vr, _, v in case.starts)}
    for i, v in enumerate(block.parameters):
        p[i] = float(starts.get(v.name, p[i]))
    u = block.default_vector("u")
    for i, v in enumerate(block.inputs):
        u[i] = case.mid.get(v.name, u[i])
    t = float(case.times[len(case.times) // 2])
    x0, z0 = block.initial(t, ca.DM.zeros(len(block.states)), ca.DM.zeros(len(block.discrete_states)), u, p)
    values = {"t": [t], "x": list(ca.DM(x0).full().ravel()), "z": list(ca.DM(z0).full().ravel()), "u": u, "p": p,
              "h": [case.step]}
    return values


def _table(block):
    from fmu.variables import VariableTable
    return VariableTable(block)


def time_generated(loops, lib, functions, values, budget=0.05) -> dict:
    """ns per call of every generated function (except the checks), alone, with ``values``."""
    out = {}
    for f in functions:
        if f.name() == "mdl_checks":
            continue
        args = []
        for i in range(f.n_in()):
            v = values.get(f.name_in(i))
            n = f.nnz_in(i)
            v = (list(v) + [1.0] * n)[:n] if v is not None else [1.0] * n   # seeds (jvp) = 1
            args.append((C.c_double * max(1, n))(*v))
        res = [(C.c_double * max(1, f.nnz_out(i)))() for i in range(f.n_out())]
        arg = (C.c_void_p * max(1, f.sz_arg()))(*[C.cast(a, C.c_void_p) for a in args])
        resp = (C.c_void_p * max(1, f.sz_res()))(*[C.cast(r, C.c_void_p) for r in res])
        iw = (C.c_longlong * max(1, f.sz_iw()))()
        w = (C.c_double * max(1, f.sz_w()))()
        fn = C.cast(getattr(lib, f.name()), C.c_void_p)
        n = 1000
        ns = loops.time_function(fn, arg, resp, iw, w, n)
        n = max(1000, int(budget * 1e9 / max(ns, 1.0)))
        out[f.name()] = min(loops.time_function(fn, arg, resp, iw, w, n) for _ in range(3))
    return out


def bare_step(loops, lib, functions, values, case: Case, repeat: int) -> float:
    """ns per point of :func:`bare_loop` (fmu_step_loop.c) over the case's time grid."""
    by = {f.name(): f for f in functions}
    if not any(n in by for n in ("mdl_out0", "mdl_out1", "mdl_step", "mdl_sample")):
        return float("nan")          # an older code generator (before issue #14): no data-flow loop for it
    p, u, t = [np.array(values[k], dtype=float) for k in ("p", "u", "t")]
    w = np.array(by["mdl_derived"](p), dtype=float).ravel() if "mdl_derived" in by else np.zeros(1)
    fp = lambda n: C.cast(getattr(lib, n), C.c_void_p) if n in by else None  # noqa: E731
    big = max(max(f.sz_w() for f in functions), 1)
    iw, work = (C.c_longlong * max(max(f.sz_iw() for f in functions), 1))(), (C.c_double * big)()
    nx, nz = len(values["x"]), len(values["z"])
    ny0 = by["mdl_out0"].nnz_out(0) if "mdl_out0" in by else 0
    bare = CBare(fp("mdl_out0"), fp("mdl_out1"), fp("mdl_step"), fp("mdl_sample"), nx, nz, ny0,
                 C.cast(iw, C.c_void_p), C.cast(work, C.c_void_p))
    ny = sum(by[n].nnz_out(0) for n in ("mdl_out0", "mdl_out1") if n in by) + 1
    best = float("inf")
    for _ in range(repeat):
        x, z = (np.array(values[k] or [0.0], dtype=float) for k in ("x", "z"))
        bufs = [np.zeros(max(ny, nz, nx, 1)) for _ in range(4)]
        ns = loops.bare_loop(C.byref(bare), _dbl(case.times), len(case.times) - 1, _dbl(x), _dbl(z), _dbl(u), _dbl(p),
                             _dbl(w), *[_dbl(b) for b in bufs])
        if ns < 0:
            raise RuntimeError(f"{case.block}: a generated function failed in the bare loop")
        best = min(best, ns)
    return best


def operation_counts(f) -> tuple[int, int]:
    """CasADi's instruction count of ``f`` and how many of them are transcendental calls."""
    import casadi as ca
    g = f.expand() if f.is_a("MXFunction") else f
    trans = {getattr(ca, n) for n in TRANSCENDENTAL if hasattr(ca, n)}
    n = g.n_instructions()
    return n, sum(1 for k in range(n) if g.instruction_id(k) in trans)


# ---------------------------------------------------------------- callgrind
def callgrind(case: Case, src: Path, tmp: Path, n_points: int) -> dict | None:
    """Instruction counts per step inside the FMU (a build with symbols), or None without valgrind."""
    if not shutil.which("valgrind"):
        return None
    from fmu.compiler import compile_shared_library
    lib = tmp / case.block / f"{case.block}-symbols.so"
    compile_shared_library(src, lib, extra_flags=["-g"])
    spec = tmp / case.block / "spec.npz"
    import pickle
    spec.write_bytes(pickle.dumps((case, str(lib), n_points)))
    out = tmp / case.block / "callgrind.out"
    proc = subprocess.run(["valgrind", "--tool=callgrind", "--toggle-collect=run_op", "--toggle-collect=step_fmu", "--compress-strings=no",
                           "--compress-pos=no", f"--callgrind-out-file={out}", sys.executable, __file__,
                           "--callgrind-child", str(spec)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"callgrind run of {case.block} failed:\n{proc.stderr[-2000:]}")
    return parse_callgrind(out, str(lib), n_points)


def parse_callgrind(path: Path, obj: str, n_points: int) -> dict:
    """Per step: Ir inside the FMU's fmi2 functions (by function), inside the generated functions, and the
    generated functions' calls and Ir (from the raw callgrind file, uncompressed names)."""
    edges: dict = {}
    ob = cob = fn = cfn = None
    pending = None
    for line in open(path):
        line = line.rstrip("\n")
        if pending is not None:
            cost = int(line.split()[1]) if len(line.split()) > 1 else 0
            key = (ob, fn, cob or ob, cfn)
            calls, ir = edges.get(key, (0, 0))
            edges[key] = (calls + pending, ir + cost)
            pending = None
            cob = None
            continue
        if line.startswith("ob="):
            ob = line[3:]
        elif line.startswith("fn="):
            fn = line[3:]
        elif line.startswith("cob="):
            cob = line[4:]
        elif line.startswith("cfn="):
            cfn = line[4:]
        elif line.startswith("calls="):
            pending = int(line[6:].split()[0])
    fmi = {}
    gen_calls, gen_ir = {}, {}
    for (o, f, co, cf), (calls, ir) in edges.items():
        if f in ("run_op", "step_fmu") and co == obj and cf.startswith("fmi2"):
            fmi[cf] = fmi.get(cf, 0) + ir
        if co == obj and o == obj and cf.startswith("mdl_") and not f.startswith(("mdl_", "casadi_")):
            gen_calls[cf] = gen_calls.get(cf, 0) + calls
            gen_ir[cf] = gen_ir.get(cf, 0) + ir
    return {"fmi": {k: v / n_points for k, v in fmi.items()}, "total": sum(fmi.values()) / n_points,
            "generated": sum(gen_ir.values()) / n_points,
            "calls": {k: v / n_points for k, v in gen_calls.items()},
            "ir_per_call": {k: gen_ir[k] / gen_calls[k] for k in gen_calls}}


def _callgrind_child(spec: str) -> int:
    import pickle
    case, lib, n_points = pickle.loads(Path(spec).read_bytes())
    replay(_load_loops(Path(spec).parents[1] / "loops.so"), case, Path(lib), n_points)
    return 0


# ---------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--blocks", default=",".join(CASES), help=f"blocks to measure (default {','.join(CASES)})")
    ap.add_argument("--repeat", type=int, default=10, help="replays per block, best taken (default 10)")
    ap.add_argument("--callgrind-points", type=int, default=1000, help="points replayed under callgrind")
    ap.add_argument("--no-callgrind", action="store_true", help="skip the instruction counts")
    ap.add_argument("--keep", action="store_true", help="keep the temporary directory (sources, callgrind files)")
    ap.add_argument("--callgrind-child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.callgrind_child:
        return _callgrind_child(args.callgrind_child)
    import cosim
    from fmu import codegen
    from models.registry import make_block

    blocks = [b.strip() for b in args.blocks.split(",") if b.strip()]
    unknown = [b for b in blocks if b not in CASES]
    if unknown:
        ap.error(f"unknown block {unknown[0]!r}; known: {', '.join(CASES)}")
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    tmp = Path(tempfile.mkdtemp(prefix="bench-fmu-"))
    if not args.keep:       # (at exit: also after an error or Ctrl-C)
        atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    loops = compile_loops(tmp)
    runs = {}
    rows = []
    for block in blocks:
        scenario, comp = CASES[block]
        if scenario not in runs:
            system = cosim.load(scenario)
            res = system.simulate(progress=False)
            timed = [system.simulate(progress=False, timing=True).timing for _ in range(args.repeat)]
            runs[scenario] = (system, res, timed)
        system, res, timed = runs[scenario]
        case = prepare(block, system, res)
        case.timing_ns = min(t[comp].mean for t in timed) * 1e9
        best, got = min((replay(loops, case, case.library) for _ in range(args.repeat)), key=lambda r: r[0])
        exact = np.array_equal(got, case.got_ref)
        diff = 0.0 if exact else float(np.nanmax(np.abs(got - case.got_ref)))
        src = fmu_sources(case, system, tmp)
        b = make_block(block)
        functions = codegen.model_functions(b)
        bare_lib, values = bare_library(src, tmp), function_arguments(b, case)
        alone = time_generated(loops, bare_lib, functions, values)
        bare = bare_step(loops, bare_lib, functions, values, case, args.repeat)
        floor = min(replay(loops, case, None)[0] for _ in range(args.repeat))
        cg = None if args.no_callgrind else callgrind(case, src, tmp, min(args.callgrind_points, len(case.trace)))
        rows.append((case, best, exact, diff, functions, alone, bare, floor, cg))
        print(f"  measured {block}", file=sys.stderr, flush=True)

    print("\nOne communication step of each FMU as the master drives it (its fmi2Get*/fmi2Set* calls and "
          "fmi2DoStep; C loop, best of %d), ns per FMU step; bare: the generated functions it calls, in the "
          "same data flow, without the FMI layer; calls: the same fmi2 calls into functions that only copy "
          "(the FMI call floor); Ir: instructions per step (callgrind):" % args.repeat)
    print(f"{'block':<16}{'step':>6}{'FMU':>8}{'--timing':>9}{'bare':>8}{'FMU/bare':>9}{'calls':>7}"
          f"{'Ir FMU':>8}{'Ir bare':>8}{'Ir ratio':>9}{'doStep Ir':>10}  replay")
    for case, best, exact, diff, functions, alone, bare, floor, cg in rows:
        ir = (f"{cg['total']:>8.0f}{cg['generated']:>8.0f}{cg['total'] / max(cg['generated'], 1):>8.2f}x"
              f"{cg['fmi'].get('fmi2DoStep', 0):>10.0f}") if cg else f"{'-':>8}{'-':>8}{'-':>9}{'-':>10}"
        print(f"{case.block:<16}{case.step * 1e3:>4g}ms{best:>8.0f}{case.timing_ns:>9.0f}{bare:>8.0f}"
              f"{best / bare if bare > 0 else float('nan'):>8.2f}x{floor:>7.0f}{ir}  " + ("exact" if exact else f"differs by {diff:.3g}"))
    print("\nGenerated functions called per FMU step (calls/step from callgrind; ns per call alone, fixed "
          "arguments; instructions per call, libm included; CasADi operations, of them transcendental):")
    for case, best, exact, diff, functions, alone, bare, floor, cg in rows:
        for f in functions:
            if f.name() == "mdl_checks" or (cg and not cg["calls"].get(f.name())):
                continue
            n_ops, n_trans = operation_counts(f)
            calls = cg["calls"].get(f.name(), 0.0) if cg else float("nan")
            ir = cg["ir_per_call"].get(f.name(), float("nan")) if cg else float("nan")
            print(f"  {case.block:<16}{f.name():<20}{calls:>6.2f}/step{alone.get(f.name(), 0):>9.1f} ns"
                  f"{ir:>9.0f} Ir{n_ops:>8d} ops{n_trans:>5d} transc.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
