"""Every FMU computes exactly its block's arithmetic, bit for bit, however the generated code shares work.

fmu/codegen.py does not compile a block's functions as they are: it rebuilds
them on one graph (:mod:`fmu.graph`), hoists the parameter-only work, fuses
an RK4 step into one function given its first stage, splits the outputs by
feedthrough and reuses values across calls. All of that must leave every
number as it was. Here each shipped block runs in its scenario (Gauss-Seidel,
one lap, recording everything), and the block's *own* functions, compiled
as CasADi generates them (tests/reference_stepper.c: four derivative calls
per RK4 substep, outputs and updates evaluated afresh at every point), are
driven with the same inputs; every output at every communication point of
the component must be the same double.

Parameter sets are stand-ins (theta0 = the true parameters, the detectors'
defaults): the arithmetic does not depend on what was fitted.
"""
from __future__ import annotations

import ctypes as C
import subprocess
from pathlib import Path

import numpy as np
import pytest
from standin_params import standin_build_root as build_root  # noqa: F401 (a fixture)

HERE = Path(__file__).parent
#: block -> (scenario, component)
CASES = {
    "trajectory": ("fdi_paper", "trajectory"), "adaptive": ("fdi_paper", "controller"),
    "arm2dof": ("fdi_paper", "plant"), "sensors": ("fdi_paper", "sensors"), "fdi_pca": ("fdi_paper", "fdi"),
    "fdi_model": ("fdi_model", "fdi"), "pd": ("pd", "controller"), "computed_torque": ("ct_exact", "controller"),
}


class CRef(C.Structure):
    _fields_ = [("derivatives", C.c_void_p), ("outputs", C.c_void_p), ("update", C.c_void_p),
                ("initial", C.c_void_p), ("nx", C.c_int), ("nz", C.c_int), ("nu", C.c_int), ("ny", C.c_int),
                ("start", C.c_double), ("ts", C.c_double), ("solver_step", C.c_double),
                ("iw", C.c_void_p), ("w", C.c_void_p), ("p", C.c_void_p)]


@pytest.fixture(scope="module")
def runs(build_root):
    """scenario -> (system, results of one lap, every output recorded)."""
    import cosim
    cache = {}

    def run(scenario):
        if scenario not in cache:
            system = cosim.load(scenario)
            cache[scenario] = (system, system.simulate(progress=False))
        return cache[scenario]
    return run


def reference_library(block, tmp: Path) -> C.CDLL:
    """tests/reference_stepper.c with the block's own four functions, as CasADi generates them."""
    import casadi as ca
    fns = {}
    cg = ca.CodeGenerator("block_functions", {"with_header": False, "with_export": False})
    for role, attr in (("derivatives", "derivatives"), ("outputs", "outputs_function"), ("update", "update"),
                       ("initial", "initial")):
        f = getattr(block, attr)
        f = f.expand() if f.is_a("MXFunction") else f
        fns[role] = f.name()
        cg.add(f)
    assert len(set(fns.values())) == 4, fns
    cg.generate(str(tmp) + "/")
    shim = "".join(f"int {f}(const double **a, double **r, long long *iw, double *w, int m);\n"
                   f"void *ref_{role}(void) {{ return (void *){f}; }}\n" for role, f in fns.items())
    (tmp / "shim.c").write_text(shim)
    so = tmp / "reference.so"
    from fmu.compiler import GENERATED_FLAGS
    flags = [f for f in GENERATED_FLAGS if f not in ("-fvisibility=hidden", "-Werror")]
    subprocess.run(["cc", *flags, "-Wno-pedantic", "-shared", "-o", str(so), str(tmp / "block_functions.c"),
                    str(tmp / "shim.c"), str(HERE / "reference_stepper.c"), "-lm"], check=True)
    lib = C.CDLL(str(so))
    for role in fns:
        getattr(lib, f"ref_{role}").restype = C.c_void_p
    lib.reference_run.restype = C.c_int
    lib.reference_run.argtypes = [C.POINTER(CRef), C.c_void_p, C.c_long, C.c_void_p, C.c_void_p]
    return lib


def _dbl(a):
    return a.ctypes.data_as(C.c_void_p)


def reference_outputs(block, system, res, component: str, tmp: Path, solver_step: float | None = None):
    """(reference outputs, FMU outputs): one row per communication point of the component, block order."""
    from cosim.algorithm import make_grid
    loaded = system.loaded
    ci = loaded.index(component)
    lc = loaded.components[ci]
    grid = make_grid(loaded, None, None, None)
    points = np.arange(0, grid.n_total + 1, grid.k[ci])
    times = np.array([grid.time(n) for n in points])
    u = np.tile(np.array(block.default_vector("u"), dtype=float), (len(points), 1))
    for i, v in enumerate(block.inputs):
        if v.name in lc.starts:
            u[:, i] = float(lc.starts[v.name])
    for conn in loaded.connections:
        if conn.dst == ci:
            src = loaded.components[conn.src]
            i = [v.name for v in block.inputs].index(conn.dst_var.name)
            col = np.asarray(res[f"{src.name}.{conn.src_var.name}"], dtype=float)[points]
            u[:, i] = col if conn.factor is None else col * conn.factor + (conn.offset or 0.0)
    p = np.array([float(lc.starts.get(v.name, v.start)) for v in block.parameters])
    ts = float(p[block.index("p", block.sample_period)]) if block.sample_period else 1.0
    functions = (block.derivatives, block.outputs_function, block.update, block.initial)
    sx = [f.expand() if f.is_a("MXFunction") else f for f in functions]
    iw = (C.c_longlong * max(1, max(f.sz_iw() for f in sx)))()
    w = (C.c_double * max(1, max(f.sz_w() for f in sx)))()
    lib = reference_library(block, tmp)
    ref = CRef(lib.ref_derivatives(), lib.ref_outputs(), lib.ref_update(), lib.ref_initial(), len(block.states),
               len(block.discrete_states), len(block.inputs), len(block.outputs), grid.time(0), ts,
               float(solver_step or lc.starts.get("solver_step", 1e-3)), C.cast(iw, C.c_void_p),
               C.cast(w, C.c_void_p), _dbl(p))
    u = np.ascontiguousarray(u)
    y = np.zeros((len(points), len(block.outputs)))
    assert lib.reference_run(C.byref(ref), _dbl(times), len(points) - 1, _dbl(u), _dbl(y)) == 0
    fmu = np.column_stack([np.asarray(res[f"{component}.{v.name}"], dtype=float)[points] for v in block.outputs])
    for i, v in enumerate(block.outputs):     # as fmi2GetInteger / fmi2GetBoolean hand them out
        if v.type == "Integer":
            y[:, i] = np.round(y[:, i])
        elif v.type == "Boolean":
            y[:, i] = y[:, i] != 0
    return y, fmu


@pytest.mark.parametrize("block_name", list(CASES))
def test_fmu_outputs_are_the_blocks_own_arithmetic_bit_for_bit(block_name, runs, tmp_path):
    from models.registry import make_block
    scenario, component = CASES[block_name]
    block = make_block(block_name)
    system, res = runs(scenario)
    ref, fmu = reference_outputs(block, system, res, component, tmp_path)
    differ = ref.view(np.uint64) != fmu.view(np.uint64)
    if differ.any():
        j, i = np.argwhere(differ)[0]
        pytest.fail(f"{block_name} in {scenario}: {int(differ.sum())} values differ; first "
                    f"{block.outputs[i].name} at point {j}: FMU {fmu[j, i]!r}, reference {ref[j, i]!r}")


def test_the_comparison_sees_a_changed_integrator(runs, tmp_path):
    """Two RK4 substeps instead of one change the plant's outputs a little (not by rounding alone), and the test
    sees it."""
    from models.registry import make_block
    block = make_block("arm2dof")
    system, res = runs("fdi_paper")
    ref, fmu = reference_outputs(block, system, res, "plant", tmp_path, solver_step=5e-4)
    assert np.allclose(ref, fmu, rtol=1e-3, atol=1e-6)
    assert (ref.view(np.uint64) != fmu.view(np.uint64)).any()
