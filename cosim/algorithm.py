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

import math
from dataclasses import dataclass, field

from .errors import AlgebraicLoopError, SystemStructureError
from .native.abi import EV_PATCH, EV_SET, OP_GET, OP_ITER_BEGIN, OP_ITER_END, OP_PREFETCH, OP_SET, T_CODE  # noqa: F401
from .system import LoadedSystem

ALGORITHMS = ("gauss-seidel", "jacobi")
LOOP_MODES = ("error", "iterate")
#: fixed-point iteration of algebraic loops: |y_k - y_{k-1}| <= LOOP_TOL * (1 + |y_k|), at most LOOP_MAX_ITER
LOOP_TOL, LOOP_MAX_ITER = 1e-12, 200
#: Largest |time| in integer nanoseconds the grid allows (int64 with room: t0 + n h never overflows).
MAX_NS = 2**62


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


def _seconds(value, what: str, problems: list) -> float | None:
    """``value`` as finite seconds within the grid's range, or None (a problem recorded)."""
    if value is None:
        return None
    try:
        x = float(value)
    except (TypeError, ValueError):
        problems.append(f"{what} {value!r} is not a number")
        return None
    if not math.isfinite(x):
        problems.append(f"{what} {x} is not a finite number")
        return None
    if abs(x) * 1e9 > MAX_NS:
        problems.append(f"{what} {x:g} s is beyond the {MAX_NS / 1e9:.3g} s the integer-nanosecond clock holds")
        return None
    return x


def make_grid(system: LoadedSystem, start: float | None, stop: float | None, step: float | None) -> Grid:
    """Check the run's times against the system and build the grid.

    Raises
    ------
    cosim.errors.SystemStructureError
        Listing every problem: no stop time or step, a time that is not a
        finite number or lies beyond the integer-nanosecond clock, stop not
        after start, run length not a whole number of base steps, a
        component step that is not a multiple of the base step.
    """
    d = system.description
    problems: list[str] = []
    start = _seconds(d.start_time if start is None else start, "start time", problems)
    stop = _seconds(d.stop_time if stop is None else stop, "stop time", problems)
    comp_steps = [c.step_size for c in system.components if c.step_size]
    step = step if step is not None else d.step_size if d.step_size is not None else (min(comp_steps) if comp_steps else None)
    step = _seconds(step, "step size", problems)
    if stop is None and not problems:
        problems.append("no stop time (the system has no DefaultExperiment stopTime): give stop_time / --stop-time")
    if step is None and not problems:
        problems.append("no step size (no base step or component step in the system): give step / --step")
    elif step is not None and not step > 0:
        problems.append(f"step size {step} is not positive")
    if problems or start is None or stop is None or step is None:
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
        comp_step = _seconds(c.step_size, f"component {c.name!r}: step", problems)
        if comp_step is None and c.step_size is not None:
            continue
        cs = to_ns(comp_step) if comp_step else h
        if cs % h:
            problems.append(f"component {c.name!r}: step {c.step_size:g} s is not a multiple of the base step {step:g} s")
        ks.append(max(1, cs // h))
    if problems:
        raise SystemStructureError(f"{system.origin}: " + "; ".join(problems))
    return Grid(t0, h, (tf - t0) // h, ks)


@dataclass
class Op:
    """One batched fmi2Set*/fmi2Get* call of the schedule, or a loop bracket (see module doc).

    ``kind`` is one of cosim.native.abi's ``OP_*``. Set ops read ``idx`` (source
    slots, transformed by ``factor``/``offset``); get and prefetch ops write
    ``idx``; a prefetch of a component not due copies ``held`` instead. A loop
    is ``OP_ITER_BEGIN`` (snapshot ``idx`` into ``held``), its ops, then
    ``OP_ITER_END`` (converged when every ``|idx - held| <= tol (1 + |idx|)``,
    else back to the op after ``begin``, at most ``max_iter`` passes).
    """

    slave: int
    kind: int
    type: str
    vrs: list[int]
    idx: list[int]
    names: list[str]
    held: list[int] | None = None
    factor: list[float] | None = None
    offset: list[float] | None = None
    begin: int = -1
    max_iter: int = 0
    tol: float = 0.0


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


class _Emitter:
    """The buffer layout and the ops emitted so far (shared by the schedule's roles)."""

    def __init__(self, system: LoadedSystem):
        self.system = system
        self.comps = system.components
        self.slot: dict[tuple, int] = {}
        for ci, c in enumerate(self.comps):
            for v in c.md.outputs:
                self.slot[(ci, v.name)] = len(self.slot)
        self.n_slots = len(self.slot)
        self.conn_in = {(c.dst, c.dst_var.name): c for c in system.connections}
        self.ops: list[Op] = []
        self.input_sets: dict = {}
        self.loops: dict = {}

    def new_slots(self, n: int) -> list[int]:
        first = self.n_slots
        self.n_slots += n
        return list(range(first, self.n_slots))

    def source(self, ci, name) -> tuple:
        c = self.conn_in[(ci, name)]
        return c.src, c.src_var.name

    def connected_inputs(self, ci, keep=lambda ci, name: True) -> list[str]:
        return [v.name for v in self.comps[ci].md.inputs if (ci, v.name) in self.conn_in and keep(ci, v.name)]

    def set(self, ci, names, src_slots):
        items = []
        for name, s in zip(names, src_slots):
            c = self.conn_in[(ci, name)]
            items.append((name, c.dst_var, s, c.factor, c.offset))
        for op in _group(ci, OP_SET, items):
            for pos, name in enumerate(op.names):
                self.input_sets[(ci, name)] = (len(self.ops), pos)
            self.ops.append(op)

    def get(self, ci, names):
        md = self.comps[ci].md
        self.ops.extend(_group(ci, OP_GET, [(n, md.by_name[n], self.slot[(ci, n)]) for n in names]))


def _jacobi(em: _Emitter) -> int:
    """Every output read, then every input set from the values just read; returns the init passes."""
    for ci, c in enumerate(em.comps):
        em.get(ci, [v.name for v in c.md.outputs])
    for ci in range(len(em.comps)):
        ins = em.connected_inputs(ci)
        em.set(ci, ins, [em.slot[em.source(ci, n)] for n in ins])
    return max(1, len(em.comps))


class _GaussSeidel:
    """Outputs read in feedthrough order; loop-breaking sources prefetched; loops refused or iterated."""

    def __init__(self, em: _Emitter, loops: str):
        self.em, self.loops_mode = em, loops
        self.pre: dict[tuple, int] = {}
        self.resolved: set = set()
        self.is_set: set = set()
        comps, system = em.comps, em.system
        self.pending = {(ci, v.name) for ci, c in enumerate(comps) for v in c.md.outputs}
        self.needed = {(c.src, c.src_var.name) for c in system.connections if not c.break_loop}

    def run(self) -> int:
        self._prefetch()
        while self.pending:
            if not self._resolve_ready():
                self._loop()
        em = self.em
        for ci in range(len(em.comps)):
            ins = em.connected_inputs(ci, lambda ci, n: (ci, n) not in self.is_set)
            em.set(ci, ins, [self.src_slot(ci, n) for n in ins])
        return 1

    def _prefetch(self):
        """The sources of loop-breaking connections, fetched into their own slots before the exchange."""
        em = self.em
        for c in em.system.connections:
            key = (c.src, c.src_var.name)
            if c.break_loop and key not in self.pre:
                self.pre[key] = em.new_slots(1)[0]
        by_comp: dict[int, list] = {}
        for key in self.pre:
            by_comp.setdefault(key[0], []).append(key)
        for ci, keys in by_comp.items():
            md = em.comps[ci].md
            em.ops.extend(_group(ci, OP_PREFETCH, [(n, md.by_name[n], self.pre[(ci, n)], em.slot[(ci, n)])
                                                   for _, n in keys]))

    def ready_input(self, ci, name) -> bool:
        c = self.em.conn_in.get((ci, name))
        return c is None or c.break_loop or (c.src, c.src_var.name) in self.resolved

    def src_slot(self, ci, name) -> int:
        c = self.em.conn_in[(ci, name)]
        key = (c.src, c.src_var.name)
        return self.pre[key] if c.break_loop else self.em.slot[key]

    def _ready_outputs(self, ci, c):
        return [v.name for v in c.md.outputs if (ci, v.name) in self.pending
                and all(self.ready_input(ci, i) for i in c.md.feedthrough.get(v.name, []))]

    def _resolve_ready(self) -> bool:
        """One pass: read what is ready. Fewest fmi2 calls: a component's outputs in one call when all
        are ready; only when nothing can proceed so are the ready outputs another input waits for read
        early (then any ready ones). False when nothing was ready (a loop)."""
        em = self.em
        for stage in ("all", "needed", "any"):
            progress = False
            for ci, c in enumerate(em.comps):
                outs = self._ready_outputs(ci, c)
                left = [v.name for v in c.md.outputs if (ci, v.name) in self.pending]
                if stage == "all" and len(outs) < len(left):
                    continue
                if stage == "needed":
                    outs = [o for o in outs if (ci, o) in self.needed]
                if not outs:
                    continue
                ins = em.connected_inputs(ci, lambda ci, n: (ci, n) not in self.is_set and self.ready_input(ci, n))
                em.set(ci, ins, [self.src_slot(ci, n) for n in ins])
                self.is_set.update((ci, n) for n in ins)
                em.get(ci, outs)
                self.resolved.update((ci, n) for n in outs)
                self.pending.difference_update((ci, n) for n in outs)
                progress = True
            if progress:
                return True
        return False

    def _loop(self):
        """Every output still pending is on or behind an algebraic loop: refuse it, or iterate it."""
        em, pending = self.em, self.pending
        loop = find_loop(em.system, pending)
        if self.loops_mode == "error":
            raise AlgebraicLoopError(
                f"{em.system.origin}: algebraic loop (direct feedthrough cycle): {' -> '.join(loop)}; "
                "break it with a BreakLoop annotation on one of its connections, solve it with "
                "loops='iterate', or use algorithm='jacobi'")
        group = sorted(pending)
        gslots = [em.slot[k] for k in group]
        snap = em.new_slots(len(group))
        begin = len(em.ops)
        em.ops.append(Op(-1, OP_ITER_BEGIN, "Real", [], gslots, [], held=snap))
        for ci, c in enumerate(em.comps):
            outs = [v.name for v in c.md.outputs if (ci, v.name) in pending]
            if not outs:
                continue
            ins = em.connected_inputs(ci, lambda ci, n: (ci, n) not in self.is_set
                                      and (self.ready_input(ci, n) or em.source(ci, n) in pending))
            em.set(ci, ins, [self.src_slot(ci, n) for n in ins])
            em.get(ci, outs)
        em.ops.append(Op(-1, OP_ITER_END, "Real", [], gslots, [], held=snap, begin=begin,
                         max_iter=LOOP_MAX_ITER, tol=LOOP_TOL))
        em.loops[len(em.ops) - 1] = " -> ".join(loop)
        self.is_set.update((op.slave, n) for op in em.ops[begin:] if op.kind == OP_SET for n in op.names)
        self.resolved.update(pending)
        pending.clear()


def _recording(em: _Emitter, record) -> tuple[list, list, list]:
    """Columns, their types and slots; variables no op reads yet get a slot and a get op."""
    columns, types, rec = [], [], []
    names = [c.name for c in em.comps]
    if record is None:
        record = [f"{c.name}.{v.name}" for c in em.comps for v in c.md.outputs]
    extra = []
    for target in record:
        ci, var = em.system.resolve(target)
        key = (ci, var.name)
        if key not in em.slot:
            if var.type == "String":
                raise SystemStructureError(f"{em.system.origin}: cannot record String variable {target}")
            em.slot[key] = em.new_slots(1)[0]
            extra.append((ci, var))
        columns.append(f"{names[ci]}.{var.name}")
        types.append(var.type)
        rec.append(em.slot[key])
    # one get per component (and type) for what only the record reads, not one per variable
    by_component: dict = {}
    for ci, var in extra:
        by_component.setdefault(ci, []).append((var.name, var, em.slot[(ci, var.name)]))
    for ci, items in by_component.items():
        em.ops.extend(_group(ci, OP_GET, items))
    return columns, types, rec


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
    em = _Emitter(system)
    init_passes = _jacobi(em) if algorithm == "jacobi" else _GaussSeidel(em, loops).run()
    columns, types, rec = _recording(em, record)
    return Schedule(em.n_slots, em.ops, columns, types, rec, init_passes, input_sets=em.input_sets, loops=em.loops)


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
        if not math.isfinite(t):
            raise SystemStructureError(f"{where}: the time is not a finite number")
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
