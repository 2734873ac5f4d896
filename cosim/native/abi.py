"""The boundary between Python and the native stepping core, defined once.

Op kinds, value types, event kinds, error codes and the layouts of the
structs that cross the boundary are written here and nowhere else, in the
manner of ``fmu/variables.py``'s table that generates both ``config.h`` and
``modelDescription.xml``:

- :func:`c_header` generates ``core_abi.h`` (enums, structs, the layout table
  the core reports), which :mod:`cosim.native.build` writes next to
  ``core.c`` at build time;
- :data:`STRUCTS` gives the ctypes ``Structure`` classes (:func:`ctypes_struct`);
- :data:`ABI_VERSION` and the layout (every struct's size and every field's
  offset) are checked when the library is loaded (:func:`layout`), so a core
  built from another definition is refused instead of misread.

The pure-Python loop (:class:`cosim.execution.PythonLoop`) uses the same
constants, so both loops speak the same schedule.
"""

from __future__ import annotations

import ctypes
from ctypes import POINTER, c_char_p, c_double, c_int, c_longlong, c_size_t, c_uint, c_void_p

#: Bump whenever a constant or a layout below changes.
ABI_VERSION = 5

#: FMI value types of ops and events (index = code).
VALUE_TYPES = ("Real", "Integer", "Boolean")
T_REAL, T_INT, T_BOOL = range(3)
T_CODE = {name: code for code, name in enumerate(VALUE_TYPES)}

#: Op kinds, see cosim/algorithm.py: set inputs, get outputs, prefetch the left
#: limit of a loop-breaking source, and bracket a fixed-point loop iteration.
OP_KINDS = ("SET", "GET", "PREFETCH", "ITER_BEGIN", "ITER_END")
OP_SET, OP_GET, OP_PREFETCH, OP_ITER_BEGIN, OP_ITER_END = range(5)

#: Event kinds: set a value through fmi2Set*, or switch a connected input to a constant.
EVENT_KINDS = ("SET", "PATCH")
EV_SET, EV_PATCH = range(2)

#: Why cosim_run or cosim_check stopped (ctx.err_code); 0 is none.
ERRORS = {
    "STATUS": "an fmi2 call returned Discard, Error or Fatal",
    "NONFINITE": "an fmi2GetReal returned a value that is not finite",
    "LOOP": "an algebraic loop did not converge",
    "RANGE": "a value set on an Integer variable does not fit a C int",
    "CAPACITY": "the output buffer has no room for another row",
    "INDEX": "the schedule holds an index out of its bounds",
}
ERR_NONE = 0
ERR_CODE = {name: code for code, name in enumerate(ERRORS, start=1)}
ERR_STATUS, ERR_NONFINITE, ERR_LOOP, ERR_RANGE, ERR_CAPACITY, ERR_INDEX = (ERR_CODE[n] for n in ERRORS)

# Field types: name -> (C declaration with "%s" for the field name, ctypes type).
_TYPES = {
    "int": ("int %s", c_int),
    "i64": ("long long %s", c_longlong),
    "u32": ("unsigned %s", c_uint),
    "f64": ("double %s", c_double),
    "size": ("size_t %s", c_size_t),
    "ptr": ("void *%s", c_void_p),
    "str": ("const char *%s", c_char_p),
    "char*": ("char *%s", c_void_p),
    "int*": ("int *%s", POINTER(c_int)),
    "cint*": ("const int *%s", POINTER(c_int)),
    "cu32*": ("const unsigned *%s", POINTER(c_uint)),
    "f64*": ("double *%s", POINTER(c_double)),
    "cf64*": ("const double *%s", POINTER(c_double)),
    "i64*": ("long long *%s", POINTER(c_longlong)),
    "doStep": ("doStep_t %s", c_void_p),
    "setReal": ("setReal_t %s", c_void_p),
    "getReal": ("getReal_t %s", c_void_p),
    "setInt": ("setInt_t %s", c_void_p),
    "getInt": ("getInt_t %s", c_void_p),
    "fmi3DoStep": ("fmi3DoStep_t %s", c_void_p),
    "fmi3SetF64": ("fmi3SetF64_t %s", c_void_p), "fmi3GetF64": ("fmi3GetF64_t %s", c_void_p),
    "fmi3SetI32": ("fmi3SetI32_t %s", c_void_p), "fmi3GetI32": ("fmi3GetI32_t %s", c_void_p),
    "fmi3SetBool": ("fmi3SetBool_t %s", c_void_p), "fmi3GetBool": ("fmi3GetBool_t %s", c_void_p),
    "Slave*": ("Slave *%s", c_void_p),
    "Op*": ("Op *%s", c_void_p),
    "cEvent*": ("const Event *%s", c_void_p),
}

#: The structs, in dependency order: name -> [(field, type, comment)].
STRUCTS = {
    "Slave": [
        ("instance", "ptr", "fmi2Component"),
        ("k", "int", "decimation: steps every k base steps"),
        ("doStep", "doStep", "fmi2 functions, resolved by the caller"),
        ("setReal", "setReal", ""), ("getReal", "getReal", ""),
        ("setInteger", "setInt", ""), ("getInteger", "getInt", ""),
        ("setBoolean", "setInt", ""), ("getBoolean", "getInt", ""),
    ],
    # An FMI 3 co-simulation instance seen through fmi2-shaped functions (core.c's cosim_fmi3_*):
    # a Slave's instance points at one of these and its functions are the adapters, so the loop
    # steps FMI 2 and FMI 3 slaves alike (FMI 3 Booleans are C bool, its getters take nValues).
    "Fmi3Instance": [
        ("instance", "ptr", "fmi3Instance"),
        ("doStep", "fmi3DoStep", "fmi3 functions, resolved by the caller"),
        ("setFloat64", "fmi3SetF64", ""), ("getFloat64", "fmi3GetF64", ""),
        ("setInt32", "fmi3SetI32", ""), ("getInt32", "fmi3GetI32", ""),
        ("setBoolean", "fmi3SetBool", ""), ("getBoolean", "fmi3GetBool", ""),
        ("log", "ptr", "Log of the run: this struct is the instanceEnvironment of cosim_fmi3_logger"),
        ("name", "str", "instance name, put before each message as FMI 2 loggers get it"),
    ],
    "Op": [
        ("kind", "int", "OP_*"),
        ("slave", "int", "set/get/prefetch: the slave called; -1 for loop brackets"),
        ("type", "int", "T_*"),
        ("n", "int", "values (set/get/prefetch) or loop outputs (ITER_*)"),
        ("vrs", "cu32*", "n value references"),
        ("idx", "int*", "n buffer slots: sources (set) or destinations (get, prefetch); loop outputs"),
        ("held", "cint*", "prefetch: slots copied when the source is not due; ITER_*: snapshot slots"),
        ("factor", "cf64*", "set: linear transformation (NULL for none)"),
        ("offset", "cf64*", ""),
        ("begin", "int", "ITER_END: index of its ITER_BEGIN"),
        ("max_iter", "int", "ITER_END: passes before the loop is an error"),
        ("tol", "f64", "ITER_END: |y - y_prev| <= tol (1 + |y|)"),
    ],
    "Event": [
        ("step", "i64", "communication point"),
        ("kind", "int", "EV_*"),
        ("slave", "int", ""), ("type", "int", "T_*"),
        ("vr", "u32", ""), ("value", "f64", ""),
        ("op", "int", "EV_PATCH: ops[op].idx[pos] = slot; buf[slot] = value"),
        ("pos", "int", ""), ("slot", "int", ""),
    ],
    "Log": [
        ("buf", "char*", "text, newest line last"),
        ("cap", "size", "capacity of buf, including the terminating NUL"),
        ("len", "size", "bytes used"),
    ],
    "Ctx": [
        ("n_slaves", "int", ""), ("slaves", "Slave*", ""),
        ("n_ops", "int", ""), ("ops", "Op*", ""),
        ("n_slots", "int", "size of buf"), ("buf", "f64*", "the value buffer"),
        ("n_rec", "int", "recorded slots per row"), ("rec", "cint*", ""),
        ("n_events", "int", ""), ("events", "cEvent*", "sorted by step"), ("next_event", "int", ""),
        ("t0_ns", "i64", "t_n = (t0_ns + n h_ns) / 1e9"), ("h_ns", "i64", ""), ("n_total", "i64", ""),
        ("rec_every", "i64", "record points n % rec_every == 0, and the last one"),
        ("timing", "int", "measure the time inside each slave's fmi2 calls"),
        ("clock_ns", "i64", "cost of one clock reading, taken off every timed call"),
        ("t_sum", "i64*", "per slave: ns inside its fmi2 calls (gets, sets, doStep)"),
        ("t_step", "i64*", "per slave: ns of those inside fmi2DoStep"),
        ("t_max", "i64*", "per slave: most ns at one communication step"),
        ("t_count", "i64*", "per slave: communication steps (doStep calls)"),
        ("t_cur", "i64*", "per slave: ns at the current point, not counted yet"),
        ("width", "int", "capacity of scratch and iscratch"),
        ("scratch", "f64*", ""), ("iscratch", "int*", ""),
        ("due", "int*", "n_slaves flags: slave i steps at the current point"),
        ("err_code", "int", "ERR_*"), ("err_slave", "int", ""), ("err_status", "int", "fmi2Status"),
        ("err_op", "int", "op (or event, for ERR_INDEX on events) index, -1 for none"),
        ("err_pos", "int", "position in the op"), ("err_step", "i64", ""),
        ("err_value", "f64", "the offending value (NONFINITE, RANGE)"),
        ("err_func", "str", "the fmi2 function, or what was out of bounds"),
    ],
}

#: Typedefs of the fmi2 function pointers the core calls.
_TYPEDEFS = [
    "typedef int (*doStep_t)(void *, double, double, int);",
    "typedef int (*setReal_t)(void *, const unsigned *, size_t, const double *);",
    "typedef int (*getReal_t)(void *, const unsigned *, size_t, double *);",
    "typedef int (*setInt_t)(void *, const unsigned *, size_t, const int *);",
    "typedef int (*getInt_t)(void *, const unsigned *, size_t, int *);",
    "typedef int (*fmi3DoStep_t)(void *, double, double, bool, bool *, bool *, bool *, double *);",
    "typedef int (*fmi3SetF64_t)(void *, const unsigned *, size_t, const double *, size_t);",
    "typedef int (*fmi3GetF64_t)(void *, const unsigned *, size_t, double *, size_t);",
    "typedef int (*fmi3SetI32_t)(void *, const unsigned *, size_t, const int *, size_t);",
    "typedef int (*fmi3GetI32_t)(void *, const unsigned *, size_t, int *, size_t);",
    "typedef int (*fmi3SetBool_t)(void *, const unsigned *, size_t, const bool *, size_t);",
    "typedef int (*fmi3GetBool_t)(void *, const unsigned *, size_t, bool *, size_t);",
]


def _enum(prefix: str, names) -> str:
    return "enum { " + ", ".join(f"{prefix}{n} = {i}" for i, n in enumerate(names)) + " };"


def c_header() -> str:
    """The text of ``core_abi.h``."""
    lines = ["/* Generated from cosim/native/abi.py. Do not edit. */",
             "#ifndef COSIM_CORE_ABI_H", "#define COSIM_CORE_ABI_H", "", "#include <stdbool.h>", "#include <stddef.h>", "",
             f"#define COSIM_ABI_VERSION {ABI_VERSION}", "",
             _enum("T_", ("REAL", "INT", "BOOL")), _enum("OP_", OP_KINDS), _enum("EV_", EVENT_KINDS),
             "enum { ERR_NONE = 0, " + ", ".join(f"ERR_{n} = {c}" for n, c in ERR_CODE.items()) + " };", ""]
    lines += _TYPEDEFS + [""]
    for name, fields in STRUCTS.items():
        lines.append("typedef struct {")
        for field, typ, comment in fields:
            decl = _TYPES[typ][0] % field + ";"
            lines.append(f"    {decl:<36}" + (f" /* {comment} */" if comment else "").rstrip())
        lines.append(f"}} {name};")
        lines.append("")
    # the layout the core reports: per struct its size, then every field's offset
    entries = []
    for name, fields in STRUCTS.items():
        entries.append(f"sizeof({name})")
        entries += [f"offsetof({name}, {f})" for f, _, _ in fields]
    lines.append(f"#define COSIM_LAYOUT_SIZE {len(entries)}")
    lines.append("static const size_t COSIM_LAYOUT[COSIM_LAYOUT_SIZE] = {")
    lines += [f"    {e}," for e in entries]
    lines += ["};", "", "#endif", ""]
    return "\n".join(lines)


def ctypes_struct(name: str) -> type:
    """The ctypes ``Structure`` of struct ``name``."""
    return _CLASSES[name]


def _make_classes() -> dict:
    classes = {}
    for name, fields in STRUCTS.items():
        classes[name] = type(f"C{name}", (ctypes.Structure,),
                             {"_fields_": [(f, _TYPES[t][1]) for f, t, _ in fields],
                              "__doc__": f"ctypes view of the core's ``{name}`` (generated from cosim/native/abi.py)."})
    return classes


_CLASSES = _make_classes()


def layout() -> list[int]:
    """Sizes and offsets in ``COSIM_LAYOUT`` order, as ctypes lays the structs out."""
    out = []
    for name, fields in STRUCTS.items():
        cls = _CLASSES[name]
        out.append(ctypes.sizeof(cls))
        out += [getattr(cls, f).offset for f, _, _ in fields]
    return out


__all__ = ["ABI_VERSION", "VALUE_TYPES", "T_CODE", "T_REAL", "T_INT", "T_BOOL", "OP_KINDS", "OP_SET", "OP_GET",
           "OP_PREFETCH", "OP_ITER_BEGIN", "OP_ITER_END", "EVENT_KINDS", "EV_SET", "EV_PATCH", "ERRORS",
           "ERR_CODE", "ERR_NONE", "ERR_STATUS", "ERR_NONFINITE", "ERR_LOOP", "ERR_RANGE", "ERR_CAPACITY",
           "ERR_INDEX", "STRUCTS", "c_header", "ctypes_struct", "layout"]
