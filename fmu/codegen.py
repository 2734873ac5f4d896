"""CasADi C code generation for one block: the model functions and config.h."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from fmu.graph import Graph
from fmu.variables import VariableTable

FUNCTION_PREFIX = "mdl_"
_KIND_C = {"parameter": "KIND_PARAMETER", "input": "KIND_INPUT", "output": "KIND_OUTPUT",
           "state": "KIND_STATE", "derivative": "KIND_DERIVATIVE"}
_TYPE_C = {"Real": "TYPE_REAL", "Integer": "TYPE_INTEGER", "Boolean": "TYPE_BOOLEAN"}


def _as_sx(f: ca.Function) -> ca.Function:
    return f.expand() if f.is_a("MXFunction") else f


#: Arguments of most generated functions, in order (config.h's wrapper passes them so).
ARGS = ["t", "x", "z", "u", "p", "w"]


@dataclass(frozen=True)
class ModelCode:
    """Everything the C wrapper calls for one block, and how its outputs are stored.

    Attributes
    ----------
    functions : list of casadi.Function
        Under their C names (``mdl_*``, see :func:`model_code`).
    n_derived : int
        Size of ``w``, the parameter-only values computed once per parameter change.
    output_order : list of int
        Output stored at each position of the wrapper's ``y`` (index into ``block.outputs``):
        first the outputs that do not depend on the inputs, then those that do.
    n_y0 : int
        How many outputs do not depend on the inputs.
    """

    functions: list
    n_derived: int
    output_order: list
    n_y0: int


def _rk4(g: Graph, f: ca.Function, t, h, x, z, u, p, k1):
    """Nodes of one classical RK4 step of ``f`` from ``(t, x)`` with ``k1 = f(t, x, ...)`` given,
    written operation for operation as ``x + h/6 (k1 + 2 k2 + 2 k3 + k4)``."""
    mul, add = (lambda a, b: g.op(ca.OP_MUL, a, b)), (lambda a, b: g.op(ca.OP_ADD, a, b))
    half = mul(g.const(0.5), h)
    t_mid, t_end = add(t, half), add(t, h)
    k2 = g.call(f, [[t_mid], [add(xi, mul(half, ki)) for xi, ki in zip(x, k1)], z, u, p])[0]
    k3 = g.call(f, [[t_mid], [add(xi, mul(half, ki)) for xi, ki in zip(x, k2)], z, u, p])[0]
    k4 = g.call(f, [[t_end], [add(xi, mul(h, ki)) for xi, ki in zip(x, k3)], z, u, p])[0]
    sixth, two = g.op(ca.OP_DIV, h, g.const(6.0)), g.const(2.0)
    return [add(xi, mul(sixth, add(add(add(a, mul(two, b)), mul(two, c)), d)))
            for xi, a, b, c, d in zip(x, k1, k2, k3, k4)]


def model_code(block, hoist: bool = True) -> ModelCode:
    """The functions the C wrapper calls, generated from one :class:`fmu.graph.Graph` of the block.

    ``mdl_derived(p) -> w``: the parameter-only values (``hoist``); then, taking ``t, x, z, u, p, w``
    unless noted, ``mdl_out0 -> y0`` (outputs without direct feedthrough, when there are any),
    ``mdl_out1 -> (y1, xdot)`` (the others, with the derivatives they share work with),
    ``mdl_derivatives -> xdot`` and ``mdl_step(t, h, x, z, u, p, w, k1) -> x_next`` (one RK4 step
    given its first stage) for continuous states, ``mdl_sample(t, tk, x, z, u, p, w) -> (z_next, y)``
    (the update at the sample instant ``tk`` and every output with it: the outputs are cheap beside
    an update, and one function instead of two halves the C to compile) for discrete states, ``mdl_initial -> (x0, z0)``, ``mdl_jvp(..., dx, du) ->
    (dxdot, dy)`` and its transpose ``mdl_vjp(..., bxdot, by) -> (bx, bu)`` (:func:`has_jvp`) and ``mdl_checks(p)`` (:func:`checks_function`). ``y`` is stored
    in :attr:`ModelCode.output_order`. Every value equals, bit for bit, the block's own functions' value
    (see :mod:`fmu.graph`).
    """
    g = Graph()
    nx, nz = len(block.states), len(block.discrete_states)
    t, tk, h = g.vector("t", 1), g.vector("tk", 1), g.vector("h", 1)
    x, z, u = g.vector("x", nx), g.vector("z", nz), g.vector("u", len(block.inputs))
    p = g.vector("p", len(block.parameters), parameter=True)
    args = [t, x, z, u, p]
    y = g.call(block.outputs_function, args)[0]
    feedthrough = g.depends(y, "u")
    specs = []
    if nz:
        z_sample = g.call(block.update, [tk, x, z, u, p])[0]
        y_sample = g.call(block.outputs_function, [t, x, z_sample, u, p])[0]
        feedthrough = [a or b for a, b in zip(feedthrough, g.depends(y_sample, "u"))]
    order = [i for i, f in enumerate(feedthrough) if not f] + [i for i, f in enumerate(feedthrough) if f]
    n_y0 = feedthrough.count(False)
    xdot = g.call(block.derivatives, args)[0] if nx else []
    if n_y0:
        specs.append(("mdl_out0", ARGS, [("y0", [y[i] for i in order[:n_y0]])], None))
    if n_y0 < len(y) or nx:
        specs.append(("mdl_out1", ARGS, [("y1", [y[i] for i in order[n_y0:]])] + ([("xdot", xdot)] if nx else []),
                      None))
    if nx:
        specs.append(("mdl_derivatives", ARGS, [("xdot", xdot)], None))
        g.vector("k1", nx)        # the step's input: the nodes of xdot are replaced by it
        x_next = _rk4(g, block.derivatives, t[0], h[0], x, z, u, p, xdot)
        specs.append(("mdl_step", ["t", "h", "x", "z", "u", "p", "w", "k1"], [("x_next", x_next)],
                      {n: ("k1", i) for i, n in enumerate(xdot)}))
    if nz:
        specs.append(("mdl_sample", ["t", "tk", "x", "z", "u", "p", "w"],
                      [("z_next", z_sample), ("y", [y_sample[i] for i in order])], None))
    x0, z0 = g.call(block.initial, args)
    specs.append(("mdl_initial", ARGS, [("x0", x0), ("z0", z0)], None))
    if has_jvp(block):
        dx, du = g.vector("dx", nx), g.vector("du", len(block.inputs))
        dxdot, dy = g.call(jvp_function(block), args + [dx, du])
        specs.append(("mdl_jvp", ARGS + ["dx", "du"], [("dxdot", dxdot), ("dy", [dy[i] for i in order])], None))
        bxdot, by = g.vector("bxdot", nx), g.vector("by", len(y))
        position = {out: pos for pos, out in enumerate(order)}
        bx, bu = g.call(vjp_function(block), args + [bxdot, [by[position[i]] for i in range(len(y))]])
        specs.append(("mdl_vjp", ARGS + ["bxdot", "by"], [("bx", bx), ("bu", bu)], None))
    functions, n_w = g.functions(specs, derived_name="mdl_derived", hoist=hoist)
    if block.checks:
        functions.append(checks_function(block))
    return ModelCode(functions, n_w, order, n_y0)


def model_functions(block) -> list[ca.Function]:
    """Every function the C wrapper calls, under its C name (see :func:`model_code`)."""
    return model_code(block).functions


def has_jvp(block) -> bool:
    """Directional derivatives are offered for blocks without discrete states."""
    return not block.discrete_states


def model_exchange(block) -> bool:
    """Model exchange is offered for blocks without discrete states (no time events)."""
    return not block.discrete_states


def jvp_function(block) -> ca.Function:
    """``(t, x, z, u, p, dx, du) -> (dxdot, dy)``: forward-mode AD of derivatives and outputs
    (``dy`` in the block's output order)."""
    f, g = _as_sx(block.derivatives), _as_sx(block.outputs_function)
    t, x, z, u, p = f.sx_in()
    dx, du = ca.SX.sym("dx", x.numel()), ca.SX.sym("du", u.numel())
    xdot, y = f(t, x, z, u, p), g(t, x, z, u, p)
    seeds = ca.vertcat(dx, du)
    wrt = ca.vertcat(x, u)
    dxdot = ca.jtimes(xdot, wrt, seeds) if x.numel() else ca.SX(0, 1)
    dy = ca.jtimes(y, wrt, seeds) if y.numel() else ca.SX(0, 1)
    return ca.Function(FUNCTION_PREFIX + "jvp", [t, x, z, u, p, dx, du], [ca.densify(dxdot), ca.densify(dy)],
                       ["t", "x", "z", "u", "p", "dx", "du"], ["dxdot", "dy"])


def vjp_function(block) -> ca.Function:
    """``(t, x, z, u, p, bxdot, by) -> (bx, bu)``: reverse-mode AD of derivatives and outputs, the
    transpose of :func:`jvp_function` (``by`` in the block's output order): ``bx = (dxdot/dx)^T bxdot
    + (dy/dx)^T by`` and ``bu`` likewise."""
    f, g = _as_sx(block.derivatives), _as_sx(block.outputs_function)
    t, x, z, u, p = f.sx_in()
    xdot, y = f(t, x, z, u, p), g(t, x, z, u, p)
    bxdot, by = ca.SX.sym("bxdot", xdot.numel()), ca.SX.sym("by", y.numel())
    wrt = ca.vertcat(x, u)
    out, seed = ca.vertcat(xdot, y), ca.vertcat(bxdot, by)
    bw = ca.jtimes(out, wrt, seed, True) if out.numel() and wrt.numel() else ca.SX.zeros(wrt.numel(), 1)
    bx, bu = bw[:x.numel()], bw[x.numel():]
    return ca.Function(FUNCTION_PREFIX + "vjp", [t, x, z, u, p, bxdot, by], [ca.densify(bx), ca.densify(bu)],
                       ["t", "x", "z", "u", "p", "bxdot", "by"], ["bx", "bu"])


#: values a check may report besides its verdict (CHECK_VALUES in fmu/c/model.h)
CHECK_VALUES = 4


def checks_function(block) -> ca.Function:
    """All checks stacked: ``1 + CHECK_VALUES`` values per check (violated, then the message values).

    Built in MX so that a check written with ``Function.map(..., "serial")``
    stays a loop in C instead of being unrolled.
    """
    width = 1 + CHECK_VALUES
    p = ca.MX.sym("p", len(block.parameters))
    rows = []
    for check in block.checks:
        out = ca.vec(check.function(p))
        if out.numel() > width:
            raise ValueError(f"block {block.name}: a check may return at most {width} values")
        rows.append(ca.vertcat(out, ca.MX.zeros(width - out.numel(), 1)))
    return ca.Function(FUNCTION_PREFIX + "checks", [p], [ca.densify(ca.vertcat(*rows))], ["p"], ["out"])


def message_pieces(block_name: str, message: str) -> list[str]:
    """Split a check message at its ``%g`` placeholders (``%%`` is a literal ``%``).

    The C layer prints the numbers between the pieces, so a message is data
    and never reaches printf as a format. Any other ``%`` directive, or more
    than :data:`CHECK_VALUES` placeholders, is refused here, at build time.
    """
    pieces, current, i = [], [], 0
    while i < len(message):
        ch = message[i]
        if ch != "%":
            current.append(ch)
            i += 1
            continue
        nxt = message[i + 1:i + 2]
        if nxt == "%":
            current.append("%")
        elif nxt == "g":
            pieces.append("".join(current))
            current = []
        else:
            raise ValueError(f"block {block_name}: check message {message!r} uses %{nxt}; "
                             "only %g placeholders (and %% for a percent sign) are allowed")
        i += 2
    pieces.append("".join(current))
    if len(pieces) - 1 > CHECK_VALUES:
        raise ValueError(f"block {block_name}: check message {message!r} has more than {CHECK_VALUES} "
                         "%g placeholders")
    return pieces


def generate_c(functions: list[ca.Function]) -> tuple[str, str]:
    """C source and header of the model functions (``model_functions.c``, ``.h``)."""
    import tempfile
    cg = ca.CodeGenerator("model_functions", {"with_header": True, "with_export": False})
    for f in functions:
        cg.add(f)
    with tempfile.TemporaryDirectory() as tmp:
        cg.generate(tmp + "/")
        return (Path(tmp) / "model_functions.c").read_text(), (Path(tmp) / "model_functions.h").read_text()


def work_sizes(functions: list[ca.Function]) -> dict[str, int]:
    """The largest CasADi work-array sizes over ``functions`` (the wrapper allocates them once)."""
    fns = functions
    return {"SZ_ARG": max(f.sz_arg() for f in fns), "SZ_RES": max(max(f.sz_res() for f in fns), 2),
            "SZ_IW": max(f.sz_iw() for f in fns), "SZ_W": max(f.sz_w() for f in fns)}


def dependencies(block, table: VariableTable) -> dict[int, list[int]]:
    """For each output and derivative (by value reference): the value references of
    the inputs and continuous states it depends on, from CasADi's sparsity.

    For sampled blocks outputs are taken through the update at a sample instant
    (feedthrough of the sample just taken)."""
    f, g, h = _as_sx(block.derivatives), _as_sx(block.outputs_function), _as_sx(block.update)
    t, x, z, u, p = f.sx_in()
    z_eval = h(t, x, z, u, p) if block.discrete_states else z
    y = g(t, x, z_eval, u, p)
    xdot = f(t, x, z_eval, u, p)
    known = [(table.state_variable(i).vr, x[i]) for i in range(x.numel())]
    known += [(r.vr, u[r.index]) for r in table.rows if r.kind == "input"]
    syms = ca.vertcat(*[s for _, s in known]) if known else ca.SX(0, 1)
    deps: dict[int, list[int]] = {}

    def fill(expr, variable_of):
        cols_of_row: dict[int, list[int]] = {}
        if expr.numel() and known:
            rows, cols = ca.jacobian(expr, syms).sparsity().get_triplet()
            for r, c in zip(rows, cols):
                cols_of_row.setdefault(r, []).append(c)
        for i in range(expr.numel()):
            deps[variable_of(i).vr] = sorted(known[c][0] for c in cols_of_row.get(i, []))

    fill(y, lambda i: next(r for r in table.rows if r.kind == "output" and r.index == i))
    fill(xdot, table.derivative_variable)
    return deps


def initial_dependencies(block, table: VariableTable) -> dict[int, list[int]]:
    """For each initial unknown (outputs, derivatives, states; by value reference): the value references
    of the parameters and inputs its value at the end of initialization depends on, from CasADi's
    sparsity through ``initial`` (and, for sampled blocks, the update at the start instant)."""
    f, g, h, init = (_as_sx(fn) for fn in (block.derivatives, block.outputs_function, block.update, block.initial))
    t, x, z, u, p = f.sx_in()
    x0, z0 = init(t, ca.SX.zeros(x.sparsity()), ca.SX.zeros(z.sparsity()), u, p)
    z_eval = h(t, x0, z0, u, p) if block.discrete_states else z0
    known = [(r.vr, p[r.index]) for r in table.rows if r.kind == "parameter" and r.index < p.numel()]
    known += [(r.vr, u[r.index]) for r in table.rows if r.kind == "input"]
    rows = [(table.by_name[v.name].vr, e) for v, e in zip(block.outputs, ca.vertsplit(g(t, x0, z_eval, u, p)))]
    if block.states:
        rows += [(table.derivative_variable(i).vr, e) for i, e in enumerate(ca.vertsplit(f(t, x0, z_eval, u, p)))]
        rows += [(table.state_variable(i).vr, e) for i, e in enumerate(ca.vertsplit(x0))]
    deps: dict[int, list[int]] = {}
    syms = ca.vertcat(*[s for _, s in known]) if known else ca.SX(0, 1)
    for vr, expr in rows:
        if vr in deps:
            continue
        cols = ca.jacobian(expr, syms).sparsity().get_col() if known else []
        deps[vr] = sorted({known[c][0] for c in cols})
    return deps


def _c_string(s: str) -> str:
    return json.dumps(s)  # a JSON string literal is a valid C string literal for ASCII


def _c_double(v: float) -> str:
    return repr(float(v)) if v == v else "0.0"


def config_header(block, table: VariableTable, token: str, code: ModelCode) -> str:
    """config.h: sizes (work sizes from :func:`work_sizes`), capabilities, the value-reference
    table (an output's index is its position in the stored ``y``, see :class:`ModelCode`) and start
    values."""
    sizes = work_sizes(code.functions)
    position = {out: pos for pos, out in enumerate(code.output_order)}
    lines = [
        "/* Generated by armcosim fmu/codegen.py from block '%s'. Do not edit. */" % block.name,
        "#ifndef ARMCOSIM_CONFIG_H", "#define ARMCOSIM_CONFIG_H", "",
        '#include "model_functions.h"', "",
        f"#define MODEL_IDENTIFIER_STRING {_c_string(block.name)}",
        f"#define INSTANTIATION_TOKEN {_c_string(token)}",
        f"#define NX {len(block.states)}", f"#define NZ {len(block.discrete_states)}",
        f"#define NU {len(block.inputs)}", f"#define NY {len(block.outputs)}",
        f"#define NP {table.n_parameters}", f"#define NVR {len(table.rows)}",
        f"#define NCHECKS {len(block.checks)}",
        f"#define NW {code.n_derived}", f"#define NY0 {code.n_y0}",
        f"#define HAS_MODEL_EXCHANGE {int(model_exchange(block))}",
        f"#define HAS_JVP {int(has_jvp(block))}",
        f"#define SAMPLE_PERIOD_INDEX {table.sample_period_index()}",
        f"#define SOLVER_STEP_INDEX {table.solver_step_index}",
    ]
    lines += [f"#define {k} {v}" for k, v in sizes.items()]
    # the tables are defined in instance.c only (a layer that includes config.h sees just the sizes)
    lines += ["", "#ifdef ARMCOSIM_DEFINE_TABLES", "static const VariableInfo VARIABLES[NVR] = {"]
    for r in table.rows:
        index = position[r.index] if r.kind == "output" else r.index
        lines.append(f"    {{{_c_string(r.name)}, {_KIND_C[r.kind]}, {_TYPE_C[r.type]}, {index}, "
                     f"{r.state}, {int(r.tunable)}}},")
    lines.append("};")
    p = table.parameter_starts() or [0.0]
    u = table.input_starts() or [0.0]
    lines.append("static const double P_START[ALLOC_SIZE(NP)] = {%s};" % ", ".join(map(_c_double, p)))
    lines.append("static const double U_START[ALLOC_SIZE(NU)] = {%s};" % ", ".join(map(_c_double, u)))
    names = [table.state_variable(i).name for i in range(len(block.states))] or ["none"]
    lines.append("static const char *STATE_NAMES[ALLOC_SIZE(NX)] = {%s};" % ", ".join(map(_c_string, names)))
    if block.checks:
        lines.append("static const CheckMessage CHECK_MESSAGES[NCHECKS] = {")
        for c in block.checks:
            pieces = message_pieces(block.name, c.message)
            lines.append(f"    {{{len(pieces) - 1}, {{{', '.join(map(_c_string, pieces))}}}}},")
        lines.append("};")
    lines += ["#endif", "", "#endif", ""]
    return "\n".join(lines)
