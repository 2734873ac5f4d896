"""CasADi C code generation for one block: the model functions and config.h."""
from __future__ import annotations

import json
from pathlib import Path

import casadi as ca

from fmu.variables import VariableTable

FUNCTION_PREFIX = "mdl_"
_KIND_C = {"parameter": "KIND_PARAMETER", "input": "KIND_INPUT", "output": "KIND_OUTPUT",
           "state": "KIND_STATE", "derivative": "KIND_DERIVATIVE"}
_TYPE_C = {"Real": "TYPE_REAL", "Integer": "TYPE_INTEGER", "Boolean": "TYPE_BOOLEAN"}


def _as_sx(f: ca.Function) -> ca.Function:
    return f.expand() if f.is_a("MXFunction") else f


def _renamed(name: str, f: ca.Function) -> ca.Function:
    """``f`` under the wrapper's fixed name, with dense outputs (the C layer
    reads every entry, so structural zeros must be written too)."""
    f = _as_sx(f)
    args = f.sx_in()
    outs = [ca.densify(o) for o in f.call(args)]
    return ca.Function(FUNCTION_PREFIX + name, args, outs, f.name_in(), f.name_out())


def model_functions(block) -> list[ca.Function]:
    """Every function the C wrapper calls, under its C name."""
    fns = [_renamed("derivatives", block.derivatives), _renamed("outputs", block.outputs_function),
           _renamed("update", block.update), _renamed("initial", block.initial)]
    if has_jvp(block):
        fns.append(jvp_function(block))
    if block.checks:
        fns.append(checks_function(block))
    return fns


def has_jvp(block) -> bool:
    """Directional derivatives are offered for blocks without discrete states."""
    return not block.discrete_states


def model_exchange(block) -> bool:
    """Model exchange is offered for blocks without discrete states (no time events)."""
    return not block.discrete_states


def jvp_function(block) -> ca.Function:
    """``(t, x, z, u, p, dx, du) -> (dxdot, dy)``: forward-mode AD of derivatives and outputs."""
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


def _c_string(s: str) -> str:
    return json.dumps(s)  # a JSON string literal is a valid C string literal for ASCII


def _c_double(v: float) -> str:
    return repr(float(v)) if v == v else "0.0"


def config_header(block, table: VariableTable, token: str, sizes: dict[str, int]) -> str:
    """config.h: sizes (from :func:`work_sizes`), capabilities, the value-reference
    table and start values."""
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
        f"#define HAS_MODEL_EXCHANGE {int(model_exchange(block))}",
        f"#define HAS_JVP {int(has_jvp(block))}",
        f"#define SAMPLE_PERIOD_INDEX {table.sample_period_index()}",
        f"#define SOLVER_STEP_INDEX {table.solver_step_index}",
    ]
    lines += [f"#define {k} {v}" for k, v in sizes.items()]
    lines += ["", "static const VariableInfo VARIABLES[NVR] = {"]
    for r in table.rows:
        lines.append(f"    {{{_c_string(r.name)}, {_KIND_C[r.kind]}, {_TYPE_C[r.type]}, {r.index}, "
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
    lines += ["", "#endif", ""]
    return "\n".join(lines)
