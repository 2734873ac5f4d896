"""Fixed-step master algorithms: the time grid and the per-point schedule.

Time grid
---------
Time is an integer count of base steps, never a float sum: communication
point ``n`` is ``t_n = (t0_ns + n * h_ns) / 1e9`` with integer nanoseconds
(libcosim's arithmetic, correctly rounded). A component with step ``k * h``
steps at points ``n % k == 0`` over ``t_{min(n+k, N)} - t_n`` (its inputs held
over the interval, its outputs held between its points).

One communication point (both algorithms, both execution paths)
---------------------------------------------------------------
1. apply the manipulators' events due at ``n``;
2. run the schedule's ops in order (ops of a component not due at ``n`` are
   skipped; a prefetch op of a component not due copies the held value);
3. record the row at ``t_n``;
4. ``doStep`` every due component (if ``n < N``).

Gauss-Seidel (default)
    The ops resolve the point in dependency order: a component's outputs are
    read once the inputs they depend on (ModelStructure direct feedthrough)
    have been set from already-resolved outputs. So the row at ``t_n`` is
    consistent (every input at ``t_n`` equals its source at ``t_n``) and a
    plant -> controller -> plant loop has no spurious delay. A cycle of
    feedthrough dependencies is an algebraic loop: it is named in the error
    unless a connection on it carries the ``BreakLoop`` annotation, whose
    input then receives the source's value fetched before the point's exchange
    (its left limit under the inputs held over the previous interval).

Jacobi (libcosim's fixed-step algorithm)
    At each point every due component's outputs are read (reflecting the
    inputs held over the interval just finished), then every due component's
    inputs are set from the current values. Every connection thus carries a
    one-step delay, as in libcosim.

Algebraic loops, solved (``loops="iterate"``)
    The outputs left on feedthrough cycles are resolved by fixed-point
    iteration at the communication point: set the inputs, get the outputs,
    repeat until every output changes by at most ``LOOP_TOL * (1 + |y|)``
    (at most ``LOOP_MAX_ITER`` passes, else a ModelError naming the loop),
    starting from the previous point's values. No FMU state rollback is needed:
    an FMU's outputs at a communication point are re-evaluated by fmi2Get*
    after fmi2Set*, without stepping.

Initial exchange
    In initialization mode the same ops run once (Gauss-Seidel: in dependency
    order, so every input starts from its source's initial value) or as many
    times as there are components (Jacobi, which then propagates through any
    chain); fmpy.ssp instead starts every connector at 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .errors import AlgebraicLoopError, SystemStructureError
from .system import LoadedSystem

ALGORITHMS = ("gauss-seidel", "jacobi")
LOOP_MODES = ("error", "iterate")
#: fixed-point iteration of algebraic loops: |y_k - y_{k-1}| <= LOOP_TOL * (1 + |y_k|), at most LOOP_MAX_ITER
LOOP_TOL, LOOP_MAX_ITER = 1e-12, 200
T_CODE = {"Real": 0, "Integer": 1, "Boolean": 2}
OP_SET, OP_GET, OP_PREFETCH, OP_ITER_BEGIN, OP_ITER_END = 0, 1, 2, 3, 4
EV_SET, EV_PATCH = 0, 1


def to_ns(x: float) -> int:
    """Seconds -> integer nanoseconds (nearest)."""
    return int(round(float(x) * 1e9))


@dataclass
class Grid:
    """The integer time grid of one run."""

    t0_ns: int
    h_ns: int
    n_total: int
    k: list[int]

    def time(self, n: int) -> float:
        return (self.t0_ns + n * self.h_ns) / 1e9

    @property
    def stop_time(self) -> float:
        return self.time(self.n_total)


def make_grid(system: LoadedSystem, start: float | None, stop: float | None, step: float | None) -> Grid:
    """Check the run's times against the system and build the grid.

    Raises
    ------
    cosim.errors.SystemStructureError
        Listing every problem: no stop time or step, stop not after start,
        run length not a whole number of base steps, a component step that is
        not a multiple of the base step.
    """
    d = system.description
    start = d.start_time if start is None else start
    stop = d.stop_time if stop is None else stop
    comp_steps = [c.step_size for c in system.components if c.step_size]
    step = step if step is not None else d.step_size if d.step_size else (min(comp_steps) if comp_steps else None)
    problems = []
    if stop is None:
        problems.append("no stop time (the system has no DefaultExperiment stopTime): give stop_time / --stop-time")
    if step is None:
        problems.append("no step size (no base step or component step in the system): give step / --step")
    elif not step > 0:
        problems.append(f"step size {step} is not positive")
    if problems:
        raise SystemStructureError(f"{system.origin}: " + "; ".join(problems))
    t0, h, tf = to_ns(start), to_ns(step), to_ns(stop)
    if h <= 0:
        raise SystemStructureError(f"{system.origin}: step size {step} is below 1 ns")
    if tf <= t0:
        raise SystemStructureError(f"{system.origin}: stop time {stop:g} is not after start time {start:g}")
    if (tf - t0) % h:
        problems.append(f"run length {stop:g} - {start:g} s is not a whole number of base steps {step:g} s")
    ks = []
    for c in system.components:
        cs = to_ns(c.step_size) if c.step_size else h
        if cs % h:
            problems.append(f"component {c.name!r}: step {c.step_size:g} s is not a multiple of the base step {step:g} s")
        ks.append(max(1, cs // h))
    if problems:
        raise SystemStructureError(f"{system.origin}: " + "; ".join(problems))
    return Grid(t0, h, (tf - t0) // h, ks)


@dataclass
class Op:
    """One batched fmi2Set*/fmi2Get* call of the schedule (see module doc)."""

    slave: int
    kind: int
    type: str
    vrs: list[int]
    idx: list[int]
    names: list[str]
    held: list[int] | None = None
    factor: list[float] | None = None
    offset: list[float] | None = None


@dataclass
class Event:
    """A manipulator action at communication point ``step``."""

    step: int
    kind: int
    slave: int
    type: str
    vr: int
    value: float
    op: int = -1
    pos: int = -1
    slot: int = -1
    target: str = ""


@dataclass
class Schedule:
    """Buffer layout and ops of one run."""

    n_slots: int
    ops: list[Op]
    columns: list[str]
    column_types: list[str]
    rec_slots: list[int]
    init_passes: int
    events: list[Event] = field(default_factory=list)
    #: (component index, input name) -> (op index, position) of its set
    input_sets: dict = field(default_factory=dict)
    #: index of an OP_ITER_END op -> the loop's port names (for errors)
    loops: dict = field(default_factory=dict)


def _group(slave, kind, items, **extra):
    """Split (name, var, slot, ...) items into one Op per FMI type."""
    ops = []
    for t in ("Real", "Integer", "Boolean"):
        sel = [it for it in items if it[1].type == t]
        if not sel:
            continue
        op = Op(slave, kind, t, [it[1].vr for it in sel], [it[2] for it in sel], [it[0] for it in sel])
        if kind == OP_PREFETCH:
            op.held = [it[3] for it in sel]
        if kind == OP_SET and any(it[3] is not None for it in sel):
            op.factor = [1.0 if it[3] is None else it[3] for it in sel]
            op.offset = [0.0 if it[4] is None else it[4] for it in sel]
        ops.append(op)
    return ops


def find_loop(system: LoadedSystem, unresolved: set) -> list[str]:
    """A feedthrough cycle among unresolved outputs, as port names."""
    comps = system.components
    src_of = {(c.dst, c.dst_var.name): (c.src, c.src_var.name) for c in system.connections if not c.break_loop}

    def preds(node):  # output node -> output nodes it waits for (through one input)
        ci, out = node
        for inp in comps[ci].md.feedthrough.get(out, []):
            s = src_of.get((ci, inp))
            if s is not None and s in unresolved:
                yield s, inp

    for start in sorted(unresolved):
        path, pos, node = [], {}, start
        while node not in pos:
            pos[node] = len(path)
            nxt = next(preds(node), None)
            if nxt is None:
                break
            path.append((node, nxt[1]))
            node = nxt[0]
        else:
            cyc = path[pos[node]:]
            names = []
            for (ci, out), inp in reversed(cyc):
                names.append(f"{comps[ci].name}.{inp}")
                names.append(f"{comps[ci].name}.{out}")
            # names runs input, output, input, ... in flow order; start and end at an output
            return names[1:] + names[:2]
    return []


def build_schedule(system: LoadedSystem, algorithm: str, record=None, loops: str = "error") -> Schedule:
    """Lay out the value buffer and the ops for ``algorithm``.

    Parameters
    ----------
    system : LoadedSystem
    algorithm : {"gauss-seidel", "jacobi"}
    record : list of str, optional
        ``"component.variable"`` names to record; default every output of
        every component, in component then model-variable order.
    loops : {"error", "iterate"}
        What to do with an algebraic loop (Gauss-Seidel only).
    """
    if loops not in LOOP_MODES:
        raise SystemStructureError(f"unknown loops mode {loops!r}; choose one of {', '.join(LOOP_MODES)}")
    if algorithm not in ALGORITHMS:
        raise SystemStructureError(f"unknown algorithm {algorithm!r}; choose one of {', '.join(ALGORITHMS)}")
    comps = system.components
    slot: dict[tuple, int] = {}
    for ci, c in enumerate(comps):
        for v in c.md.outputs:
            slot[(ci, v.name)] = len(slot)
    n_slots = len(slot)
    conn_in = {(c.dst, c.dst_var.name): c for c in system.connections}
    ops: list[Op] = []
    input_sets: dict = {}
    loop_names: dict = {}

    def emit_set(ci, names, src_slots):
        items = []
        for name, s in zip(names, src_slots):
            c = conn_in[(ci, name)]
            items.append((name, c.dst_var, s, c.factor, c.offset))
        for op in _group(ci, OP_SET, items):
            for pos, name in enumerate(op.names):
                input_sets[(ci, name)] = (len(ops), pos)
            ops.append(op)

    def emit_get(ci, names):
        md = comps[ci].md
        ops.extend(_group(ci, OP_GET, [(n, md.by_name[n], slot[(ci, n)]) for n in names]))

    if algorithm == "jacobi":
        for ci, c in enumerate(comps):
            emit_get(ci, [v.name for v in c.md.outputs])
        for ci, c in enumerate(comps):
            ins = [v.name for v in c.md.inputs if (ci, v.name) in conn_in]
            emit_set(ci, ins, [slot[(conn_in[(ci, n)].src, conn_in[(ci, n)].src_var.name)] for n in ins])
        init_passes = max(1, len(comps))
    else:
        # prefetch the sources of loop-breaking connections into their own slots
        pre: dict[tuple, int] = {}
        for c in system.connections:
            key = (c.src, c.src_var.name)
            if c.break_loop and key not in pre:
                pre[key] = n_slots
                n_slots += 1
        by_comp: dict[int, list] = {}
        for key, s in pre.items():
            by_comp.setdefault(key[0], []).append(key)
        for ci, keys in by_comp.items():
            md = comps[ci].md
            ops.extend(_group(ci, OP_PREFETCH, [(n, md.by_name[n], pre[(ci, n)], slot[(ci, n)]) for _, n in keys]))
        resolved: set = set()
        is_set: set = set()

        def ready_input(ci, name):
            c = conn_in.get((ci, name))
            return c is None or c.break_loop or (c.src, c.src_var.name) in resolved

        def src_slot(ci, name):
            c = conn_in[(ci, name)]
            key = (c.src, c.src_var.name)
            return pre[key] if c.break_loop else slot[key]

        pending = {(ci, v.name) for ci, c in enumerate(comps) for v in c.md.outputs}
        needed = {(c.src, c.src_var.name) for c in system.connections if not c.break_loop}

        def ready_outputs(ci, c):
            return [v.name for v in c.md.outputs if (ci, v.name) in pending
                    and all(ready_input(ci, i) for i in c.md.feedthrough.get(v.name, []))]

        # Fewest fmi2 calls: a component's outputs are read in one call when they are all
        # ready; only when nothing can proceed so are the ready outputs some other input
        # waits for read early (then any ready ones; then it is a loop).
        while pending:
            progress = False
            for stage in ("all", "needed", "any"):
                for ci, c in enumerate(comps):
                    outs = ready_outputs(ci, c)
                    left = [v.name for v in c.md.outputs if (ci, v.name) in pending]
                    if stage == "all" and len(outs) < len(left):
                        continue
                    if stage == "needed":
                        outs = [o for o in outs if (ci, o) in needed]
                    if not outs:
                        continue
                    ins = [v.name for v in c.md.inputs if (ci, v.name) in conn_in
                           and (ci, v.name) not in is_set and ready_input(ci, v.name)]
                    emit_set(ci, ins, [src_slot(ci, n) for n in ins])
                    is_set.update((ci, n) for n in ins)
                    emit_get(ci, outs)
                    resolved.update((ci, n) for n in outs)
                    pending.difference_update((ci, n) for n in outs)
                    progress = True
                if progress:
                    break
            if not progress:
                loop = find_loop(system, pending)
                if loops == "error":
                    raise AlgebraicLoopError(
                        f"{system.origin}: algebraic loop (direct feedthrough cycle): {' -> '.join(loop)}; "
                        "break it with a BreakLoop annotation on one of its connections, solve it with "
                        "loops='iterate', or use algorithm='jacobi'")
                # iterate over every output still pending: set the group's inputs, get its outputs
                group = sorted(pending)
                gslots = [slot[k] for k in group]
                snap = list(range(n_slots, n_slots + len(group)))
                n_slots += len(group)
                begin = len(ops)
                ops.append(Op(-1, OP_ITER_BEGIN, "Real", [], gslots, [], held=snap))
                for ci, c in enumerate(comps):
                    outs = [v.name for v in c.md.outputs if (ci, v.name) in pending]
                    if not outs:
                        continue
                    ins = [v.name for v in c.md.inputs if (ci, v.name) in conn_in and (ci, v.name) not in is_set
                           and (ready_input(ci, v.name) or (conn_in[(ci, v.name)].src,
                                                            conn_in[(ci, v.name)].src_var.name) in pending)]
                    emit_set(ci, ins, [src_slot(ci, n) for n in ins])
                    emit_get(ci, outs)
                ops.append(Op(begin, OP_ITER_END, "Real", [LOOP_MAX_ITER], gslots, [], held=snap,
                              factor=[LOOP_TOL]))
                loop_names[len(ops) - 1] = " -> ".join(loop)
                is_set.update(k for op in ops[begin:] if op.kind == OP_SET for k in
                              ((op.slave, n) for n in op.names))
                resolved.update(pending)
                pending.clear()
        for ci, c in enumerate(comps):
            ins = [v.name for v in c.md.inputs if (ci, v.name) in conn_in and (ci, v.name) not in is_set]
            emit_set(ci, ins, [src_slot(ci, n) for n in ins])
        init_passes = 1
    columns, types, rec = [], [], []
    names = [c.name for c in comps]
    if record is None:
        record = [f"{c.name}.{v.name}" for c in comps for v in c.md.outputs]
    extra = []
    for target in record:
        ci, var = system.resolve(target)
        key = (ci, var.name)
        if key not in slot:
            if var.type == "String":
                raise SystemStructureError(f"{system.origin}: cannot record String variable {target}")
            slot[key] = n_slots
            n_slots += 1
            extra.append((ci, var))
        columns.append(f"{names[ci]}.{var.name}")
        types.append(var.type)
        rec.append(slot[key])
    for ci, var in extra:
        ops.extend(_group(ci, OP_GET, [(var.name, var, slot[(ci, var.name)])]))
    return Schedule(n_slots, ops, columns, types, rec, init_passes, input_sets=input_sets, loops=loop_names)


def schedule_events(system: LoadedSystem, schedule: Schedule, grid: Grid, overrides) -> None:
    """Turn ``(t, target, value)`` overrides into events on the grid.

    A tunable parameter or an unconnected input is set at the component's first
    communication point at or after ``t``; a connected input is switched from
    its connection to the constant ``value`` from that point on.
    """
    events = []
    for t, target, value in overrides:
        ci, var = system.resolve(target, settable=True)
        where = f"{system.origin}: override of {target} at t={t:g}"
        if var.causality == "parameter" and var.variability != "tunable":
            raise SystemStructureError(
                f"{where}: {target} is a {var.variability} parameter and cannot change during the run; "
                "set it before the run with set()")
        from .system import coerce

        value = coerce(var, value, where)
        k = grid.k[ci]
        rel = to_ns(t) - grid.t0_ns
        if rel < 0 or rel > grid.n_total * grid.h_ns:
            raise SystemStructureError(f"{where}: time is outside the run [{grid.time(0):g}, {grid.stop_time:g}]")
        n = -(-rel // grid.h_ns)
        n = -(-n // k) * k
        ev = Event(n, EV_SET, ci, var.type, var.vr, float(value), target=target)
        if (ci, var.name) in schedule.input_sets:
            op, pos = schedule.input_sets[(ci, var.name)]
            ev.kind, ev.op, ev.pos, ev.slot = EV_PATCH, op, pos, schedule.n_slots
            schedule.n_slots += 1
        events.append(ev)
    events.sort(key=lambda e: e.step)
    schedule.events = events


__all__ = ["ALGORITHMS", "Grid", "Schedule", "Op", "Event", "build_schedule", "make_grid",
           "schedule_events", "to_ns"]
