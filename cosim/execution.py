"""One run of a loaded system: instantiate, initialize, step, record.

Two interchangeable step loops execute the same :class:`cosim.algorithm.Schedule`
with the same fmi2 calls in the same order, so they give bit-identical results:

- :class:`NativeLoop` hands the whole loop to the C core
  (``cosim/native/core.c``, its boundary generated from
  ``cosim/native/abi.py``), called in chunks of communication points sized
  to about :data:`SLICE` seconds each, so Python updates the progress bar,
  streams the rows to the output file and reacts to Ctrl-C between chunks;
- :class:`PythonLoop` runs it with raw ctypes calls (no compiler needed); it
  is the reference the native loop is tested against.

Each run has its own :class:`cosim.slave.RunLog`: the FMUs' messages of one
run never mix with another's, even in threads.
"""

from __future__ import annotations

import copy
import ctypes
import math
import os
import threading
import time as _time
from ctypes import POINTER, c_double, c_int, c_longlong, c_uint

import numpy as np

from .algorithm import Grid, Schedule, build_schedule
from .cache import display_name
from .errors import BadFileError, ModelError, SystemStructureError
from .native.abi import (ERR_CAPACITY, ERR_INDEX, ERR_LOOP, ERR_NONFINITE, ERR_RANGE, ERR_STATUS, EV_PATCH,
                         OP_ITER_BEGIN, OP_ITER_END, OP_PREFETCH, OP_SET, T_CODE)
from .observers import ComponentTiming, Progress, Recorder, Results
from .signals import Terminated, ignored
from .slave import FmiLibrary, RunLog, Slave, VrArray
from .system import LoadedSystem

#: Points of the first chunk; later chunks are sized to take about SLICE seconds.
CHUNK = 8192
SLICE = 0.1
_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
INT_MIN, INT_MAX = -2**31, 2**31 - 1


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (or, in the CLI, SIGTERM) during a run; ``partial`` holds the results recorded so far.

    ``terminated`` is True when SIGTERM stopped it.
    """

    def __init__(self, partial, terminated: bool = False):
        super().__init__("interrupted")
        self.partial = partial
        self.terminated = terminated


class _Shared:
    """What the runs of one loaded system share, kept on the :class:`~cosim.system.LoadedSystem`.

    - the FMU libraries (opened and checked once, not per run);
    - the schedules, by algorithm, recorded columns and loop mode (:func:`cached_schedule`);
    - the start values of each component as ready ctypes arrays;
    - with ``execute(reuse=True)``, the instances of finished runs, reset and
      handed to the next run (one set per concurrent run; a run takes a set
      or makes one, so threads never share instances).
    """

    def __init__(self):
        self.lock = threading.Lock()
        self.libraries = None
        self.schedules: dict = {}
        self.starts: dict = {}
        self.pool: list = []


_SHARED_LOCK = threading.Lock()


def _shared(system: LoadedSystem) -> _Shared:
    shared = system.__dict__.get("_execution_shared")
    if shared is None:
        with _SHARED_LOCK:
            shared = system.__dict__.setdefault("_execution_shared", _Shared())
    return shared


def _libraries(system: LoadedSystem):
    from .fmu_file import binary_path

    shared = _shared(system)
    with shared.lock:
        if shared.libraries is None:
            libs = {}
            out = []
            for c in system.components:
                p = binary_path(c.unpacked, c.md)
                if p not in libs:
                    try:
                        libs[p] = FmiLibrary(p)
                    except BadFileError as exc:  # a bad binary: name the component too
                        raise BadFileError(f"component {c.name!r}: {exc}") from None
                out.append(libs[p])
            shared.libraries = out
        return shared.libraries


def cached_schedule(system: LoadedSystem, algorithm: str, record, loops: str) -> Schedule:
    """A fresh copy of the schedule ``build_schedule(system, algorithm, record, loops)``, built once.

    The copy has no events (:func:`cosim.algorithm.schedule_events` sets them
    on it); the ops are shared and never changed by a run.
    """
    shared = _shared(system)
    key = (algorithm, None if record is None else tuple(record), loops)
    with shared.lock:
        schedule = shared.schedules.get(key)
    if schedule is None:
        schedule = build_schedule(system, algorithm, record, loops)
        schedule._compiled = {}          # the loops' C ops and value references, shared by the copies
        with shared.lock:
            shared.schedules[key] = schedule
    return copy.copy(schedule)


def _start_arrays(c, starts: dict) -> list[VrArray]:
    arrays = []
    for t in ("Real", "Integer", "Boolean"):
        items = [(c.md.by_name[n], v) for n, v in starts.items() if c.md.by_name[n].type == t]
        if items:
            arr = VrArray([v.vr for v, _ in items], t)
            for i, (_, val) in enumerate(items):  # Integers: in range, see cosim.system.coerce
                arr.values[i] = float(val) if t == "Real" else int(val)
            arrays.append(arr)
    return arrays


def _starts_of(system: LoadedSystem, ci: int, override: dict | None) -> list[VrArray]:
    """The value arrays to set on component ``ci``: its start values (made once per system), then
    the run's ``override`` (set after them, so an overridden value ends as the override)."""
    c = system.components[ci]
    shared = _shared(system)
    with shared.lock:
        arrays = shared.starts.get(ci)
        if arrays is None:
            arrays = shared.starts[ci] = _start_arrays(c, c.starts)
    return arrays + _start_arrays(c, override) if override else arrays


def instantiate(system: LoadedSystem, grid: Grid, starts_override: dict, logging=False,
                log: RunLog | None = None, slaves: list[Slave] | None = None) -> list[Slave]:
    """Instantiate every component, set up the experiment and the start values.

    All slaves log to ``log`` (a new :class:`~cosim.slave.RunLog` if None).
    ``slaves``: instances of an earlier run, already reset, to use instead.
    """
    log = log if log is not None else RunLog()
    fresh = slaves is None
    slaves = [] if fresh else slaves
    try:
        if fresh:
            for c, lib in zip(system.components, _libraries(system)):
                try:
                    s = Slave(lib, c.name, c.md.guid, (c.unpacked / "resources").resolve().as_uri(), logging, log=log)
                except ModelError as exc:
                    raise ModelError(f"{exc} (FMU {display_name(c.fmu)})", component=c.name) from None
                slaves.append(s)
        for s in slaves:
            s.setup_experiment(grid.time(0), grid.stop_time)
        for ci, s in enumerate(slaves):
            for arr in _starts_of(system, ci, starts_override.get(ci)):
                s.set(arr)
    except BaseException:
        for s in slaves:
            s.free()
        raise
    return slaves


def _reused(system: LoadedSystem):
    """Instances (and their log) of a finished run, reset, or None."""
    shared = _shared(system)
    with shared.lock:
        if not shared.pool:
            return None
        slaves, log = shared.pool.pop()
    try:
        for s in slaves:
            s.reset()
    except ModelError:        # an FMU that cannot reset: its instances go, the run makes new ones
        for s in slaves:
            s.free()
        log.close()
        return None
    log.clear()
    return slaves, log


class PythonLoop:
    """The step loop in Python over raw ctypes (the reference implementation)."""

    def __init__(self, system, schedule: Schedule, grid: Grid, slaves, timing=False, every=1):
        self.system, self.s, self.grid, self.slaves = system, schedule, grid, slaves
        self.every = every
        self.rows = 0
        self.buf = np.zeros(schedule.n_slots)
        self.ops = []
        # the value references as C arrays, made once per cached schedule (cached_schedule)
        shared = schedule.__dict__.get("_compiled")
        vr_arrays = shared.get("vrs") if shared is not None else None
        if vr_arrays is None:
            vr_arrays = [VrArray(op.vrs, op.type).vrs for op in schedule.ops]
            if shared is not None:
                shared["vrs"] = vr_arrays
        for op, vrs in zip(schedule.ops, vr_arrays):
            self.ops.append((op, VrArray(op.vrs, op.type, vrs), list(op.idx)))
        self.rec = np.array(schedule.rec_slots, dtype=np.intp)
        self.next_event = 0
        n = len(slaves)
        self.t_sum, self.t_step, self.t_max, self.t_count, self.t_cur = ([0] * n for _ in range(5))
        self.timing = timing

    def _fail(self, ci, n, what, variable=None):
        return ModelError(what, component=self.slaves[ci].name, variable=variable, time=self.grid.time(n))

    def _get(self, op, arr, slots, n, check=True):
        s = self.slaves[op.slave]
        s.get(arr, self.grid.time(n))
        vals = arr.values
        buf = self.buf
        if op.type == "Real":
            for i, sl in enumerate(slots):
                v = vals[i]
                if check and not math.isfinite(v):
                    raise self._fail(op.slave, n, nonfinite_message(s.name, op.names[i], v, self.grid.time(n)),
                                     op.names[i])
                buf[sl] = v
        else:
            for i, sl in enumerate(slots):
                buf[sl] = float(vals[i])

    def _int(self, op, i, v, n):
        if not (INT_MIN - 1 < v < INT_MAX + 1):
            raise self._fail(op.slave, n, range_message(self.slaves[op.slave].name, op.names[i], v,
                                                        self.grid.time(n)), op.names[i])
        return int(v)

    def _set(self, op, arr, idx, n, init=False):
        buf = self.buf
        if init and op.type == "Real" and not all(math.isfinite(buf[sl]) for sl in idx):
            # initialization mode: a provisional non-finite output is not passed on (the input keeps
            # its start value); the FMU reports its own problem when leaving initialization mode
            keep = [i for i, sl in enumerate(idx) if math.isfinite(buf[sl])]
            sub = VrArray([op.vrs[i] for i in keep], op.type)
            for j, i in enumerate(keep):
                v = float(buf[idx[i]])
                sub.values[j] = v if op.factor is None else v * op.factor[i] + op.offset[i]
            self.slaves[op.slave].set(sub, self.grid.time(n))
            return
        vals = arr.values
        for i, sl in enumerate(idx):
            v = float(buf[sl])
            if op.factor is not None:
                v = v * op.factor[i] + op.offset[i]
            if op.type == "Real":
                vals[i] = v
            elif op.type == "Boolean":
                vals[i] = int(v != 0.0)
            else:
                vals[i] = self._int(op, i, v, n)
        self.slaves[op.slave].set(arr, self.grid.time(n))

    def exchange(self, n, init=False):
        ops, buf = self.ops, self.buf
        i, iteration = 0, 0
        while i < len(ops):
            op, arr, idx = ops[i]
            i += 1
            if op.kind == OP_ITER_BEGIN:
                buf[op.held] = buf[op.idx]
                iteration = 0
                continue
            if op.kind == OP_ITER_END:
                new, old = buf[op.idx], buf[op.held]
                if np.all(np.abs(new - old) <= op.tol * (1.0 + np.abs(new))):
                    continue
                iteration += 1
                if iteration >= op.max_iter:
                    raise ModelError(loop_message(self.s, i - 1, self.grid.time(n)), time=self.grid.time(n))
                buf[op.held] = new
                i = op.begin + 1
                continue
            due = init or n % self.grid.k[op.slave] == 0
            if due:
                a = _time.perf_counter_ns() if self.timing and not init else 0
                if op.kind == OP_SET:
                    self._set(op, arr, idx, n, init)
                else:  # values in initialization mode are provisional: checked after exit
                    self._get(op, arr, op.idx, n, check=not init)
                if a:
                    self.t_cur[op.slave] += _time.perf_counter_ns() - a
            elif op.kind == OP_PREFETCH:
                for j, h in zip(op.idx, op.held):
                    self.buf[j] = self.buf[h]

    def _event(self, ev, n):
        if ev.kind == EV_PATCH:
            self.buf[ev.slot] = ev.value
            self.ops[ev.op][2][ev.pos] = ev.slot
            return
        arr = VrArray([ev.vr], ev.type)
        if ev.type == "Real":
            arr.values[0] = ev.value
        elif ev.type == "Boolean":
            arr.values[0] = int(ev.value != 0.0)
        else:
            if not (INT_MIN - 1 < ev.value < INT_MAX + 1):
                raise self._fail(ev.slave, n, range_message(self.slaves[ev.slave].name, ev.target, ev.value,
                                                            self.grid.time(n)))
            arr.values[0] = int(ev.value)
        self.slaves[ev.slave].set(arr, self.grid.time(n))

    def run(self, n_begin, n_end, out: np.ndarray) -> int:
        g, events = self.grid, self.s.events
        self.rows = 0
        for n in range(n_begin, n_end):
            while self.next_event < len(events) and events[self.next_event].step <= n:
                self._event(events[self.next_event], n)
                self.next_event += 1
            self.exchange(n)
            if n % self.every == 0 or n == g.n_total:
                out[self.rows] = self.buf[self.rec]
                self.rows += 1
            if n >= g.n_total:   # the last point's calls: no step follows
                for ci in range(len(self.slaves)):
                    self.t_sum[ci] += self.t_cur[ci]
                    self.t_cur[ci] = 0
                continue
            for ci, s in enumerate(self.slaves):
                k = g.k[ci]
                if n % k == 0:
                    t = g.time(n)
                    h = g.time(min(n + k, g.n_total)) - t
                    if self.timing:
                        a = _time.perf_counter_ns()
                        s.do_step(t, h)
                        d = _time.perf_counter_ns() - a
                        total = self.t_cur[ci] + d
                        self.t_step[ci] += d
                        self.t_sum[ci] += total
                        self.t_count[ci] += 1
                        self.t_max[ci] = max(self.t_max[ci], total)
                        self.t_cur[ci] = 0
                    else:
                        s.do_step(t, h)
        return self.rows


def nonfinite_message(component, variable, value, t) -> str:
    return f"component {component!r}: output {variable!r} is {value} at t={t:.9g}"


def range_message(component, variable, value, t) -> str:
    return (f"component {component!r}: value {value!r} for Integer {variable!r} at t={t:.9g} does not fit an "
            f"FMI Integer ({INT_MIN}..{INT_MAX})")


def loop_message(schedule: Schedule, op_index: int, t) -> str:
    op = schedule.ops[op_index]
    return (f"algebraic loop did not converge in {op.max_iter} iterations at t={t:.9g}: "
            f"{schedule.loops[op_index]}")


def _c_array(ctype, values):
    return (ctype * max(1, len(values)))(*values)


def _c_ops(COp, ops) -> tuple:
    """``(COp array, widest op, the arrays it points to)`` of a schedule's ops."""
    out = (COp * max(1, len(ops)))()
    keep, width = [], 1

    def arr(ctype, values):
        keep.append(_c_array(ctype, values))
        return keep[-1]
    for i, op in enumerate(ops):
        o = out[i]
        o.slave, o.kind, o.type = op.slave, op.kind, T_CODE[op.type]
        o.n = len(op.idx)
        width = max(width, len(op.vrs))
        o.vrs = arr(c_uint, op.vrs)
        o.idx = arr(c_int, op.idx)
        if op.held is not None:
            o.held = arr(c_int, op.held)
        if op.factor is not None:
            o.factor = arr(c_double, op.factor)
            o.offset = arr(c_double, op.offset if op.offset is not None else [0.0] * len(op.factor))
        o.begin, o.max_iter, o.tol = op.begin, op.max_iter, op.tol
    return out, width, keep


#: The native core's Slave function fields, in their order after ``instance`` and ``k`` (abi.py).
_SLAVE_FUNCTIONS = ("DoStep", "SetReal", "GetReal", "SetInteger", "GetInteger", "SetBoolean", "GetBoolean")


def _slave_functions(lib) -> tuple:
    """The raw addresses of ``lib``'s functions for a native Slave, resolved once per library."""
    got = lib.__dict__.get("_slave_functions")
    if got is None:
        got = lib._slave_functions = tuple(lib.address(f"fmi2{name}") for name in _SLAVE_FUNCTIONS)
    return got


class NativeLoop:
    """The step loop in the C core; same semantics as :class:`PythonLoop`."""

    def __init__(self, system, schedule: Schedule, grid: Grid, slaves, timing=False, every=1):
        from .native.build import CCtx, CEvent, COp, CSlave, load_core

        self.core = load_core()
        self.system, self.s, self.grid, self.slaves = system, schedule, grid, slaves
        self._keep = []
        n = len(slaves)
        cs = (CSlave * max(1, n))()
        for i, sl in enumerate(slaves):
            cs[i] = CSlave(sl.instance, grid.k[i], *_slave_functions(sl.lib))
        # the ops in C: made once per cached schedule (cached_schedule), unless an event patches them
        patched = bool(schedule.events) and any(e.kind == EV_PATCH for e in schedule.events)
        shared = None if patched else schedule.__dict__.get("_compiled")
        compiled = shared.get("ops") if shared is not None else None
        if compiled is None:
            compiled = _c_ops(COp, schedule.ops)
            if shared is not None:
                shared["ops"] = compiled
        ops, width = compiled[0], compiled[1]
        self._keep.append(compiled)
        evs = (CEvent * max(1, len(schedule.events)))()
        for i, e in enumerate(schedule.events):
            evs[i] = CEvent(e.step, e.kind, e.slave, T_CODE[e.type], e.vr, e.value, e.op, e.pos, e.slot)
        self.buf = np.zeros(max(1, schedule.n_slots))
        self.t_sum, self.t_step, self.t_max, self.t_count, self.t_cur = ((c_longlong * max(1, n))() for _ in range(5))
        ctx = CCtx()
        ctx.n_slaves, ctx.slaves = n, ctypes.cast(cs, ctypes.c_void_p)
        ctx.n_ops, ctx.ops = len(schedule.ops), ctypes.cast(ops, ctypes.c_void_p)
        ctx.n_slots, ctx.buf = schedule.n_slots, self.buf.ctypes.data_as(POINTER(c_double))
        ctx.n_rec = len(schedule.rec_slots)
        # the recorded slots in C: made once per cached schedule (they are not patched by events)
        rec_shared = schedule.__dict__.get("_compiled")
        rec = rec_shared.get("rec") if rec_shared is not None else None
        if rec is None:
            rec = _c_array(c_int, schedule.rec_slots or [0])
            if rec_shared is not None:
                rec_shared["rec"] = rec
        self._keep.append(rec)
        ctx.rec = rec
        ctx.n_events, ctx.events, ctx.next_event = len(schedule.events), ctypes.cast(evs, ctypes.c_void_p), 0
        ctx.t0_ns, ctx.h_ns, ctx.n_total = grid.t0_ns, grid.h_ns, grid.n_total
        ctx.timing = int(timing)
        ctx.clock_ns = clock_cost() if timing else 0
        ctx.rec_every = int(every)
        due = (c_int * max(1, n))()
        ctx.due = due
        ctx.t_sum, ctx.t_step, ctx.t_max, ctx.t_count, ctx.t_cur = (self.t_sum, self.t_step, self.t_max,
                                                                   self.t_count, self.t_cur)
        scratch, iscratch = (c_double * width)(), (c_int * width)()
        ctx.width, ctx.scratch, ctx.iscratch = width, scratch, iscratch
        self._keep += [cs, evs, scratch, iscratch, due]
        self.ctx = ctx
        if self.core.cosim_check(ctypes.byref(ctx)) != 0:
            raise RuntimeError(f"internal error: the native core refused the schedule ({ctx.err_func.decode()} "
                               f"at op/event {ctx.err_op}, position {ctx.err_pos})")

    def _arr(self, ctype, values):
        a = _c_array(ctype, values)
        self._keep.append(a)
        return a

    def exchange_init(self, n: int = 0):
        """One pass of every op in initialization mode (:meth:`PythonLoop.exchange` with ``init``)."""
        if self.core.cosim_exchange_init(ctypes.byref(self.ctx), n) != 0:
            raise self._error(0)

    def run(self, n_begin, n_end, out: np.ndarray) -> int:
        if out.shape[1] == 0:
            out = np.empty((n_end - n_begin + 1, 1))
        done = self.core.cosim_run(ctypes.byref(self.ctx), n_begin, n_end, out.ctypes.data_as(POINTER(c_double)),
                                   out.shape[0])
        if done < 0:
            raise self._error(-1 - done)
        return done

    def _error(self, rows):
        c = self.ctx
        n = c.err_step
        t = self.grid.time(n)
        if c.err_code == ERR_LOOP:
            err = ModelError(loop_message(self.s, c.err_op, t), time=t)
            err.rows = rows
            return err
        if c.err_code in (ERR_CAPACITY, ERR_INDEX):
            raise RuntimeError(f"internal error: native core stopped at t={t:.9g}: "
                               f"{(c.err_func or b'?').decode()} out of bounds")
        comp = self.slaves[c.err_slave]
        if c.err_code == ERR_NONFINITE:
            name = self.s.ops[c.err_op].names[c.err_pos]
            err = ModelError(nonfinite_message(comp.name, name, c.err_value, t), component=comp.name, variable=name,
                             time=t)
        elif c.err_code == ERR_RANGE:
            name = (self.s.ops[c.err_op].names[c.err_pos] if c.err_op >= 0 else self.s.events[c.err_pos].target)
            err = ModelError(range_message(comp.name, name, c.err_value, t), component=comp.name, variable=name,
                             time=t)
        else:
            assert c.err_code == ERR_STATUS, c.err_code
            func = (c.err_func or b"?").decode()
            err = ModelError(f"component {comp.name!r}: {func} returned {_STATUS[c.err_status]} at t={t:.9g} "
                             f"({comp.last_message()})", component=comp.name, time=t)
        comp.state = "error"
        err.rows = rows
        return err


_CLOCK = []


def clock_cost() -> int:
    """ns one clock reading of the native core costs (measured once per process)."""
    if not _CLOCK:
        from .native.build import load_core

        _CLOCK.append(int(load_core().cosim_clock_cost()))
    return _CLOCK[0]


def timing_dict(system, loop) -> dict:
    """Per component: its communication steps and the time inside its fmi2 calls (see ComponentTiming)."""
    return {c.name: ComponentTiming(int(loop.t_count[i]), loop.t_sum[i] / 1e9, loop.t_max[i] / 1e9,
                                    loop.t_step[i] / 1e9)
            for i, c in enumerate(system.components)}


def memory_budget() -> int:
    """Bytes the recorded results of one run may take: half of this machine's memory."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 2
    except (ValueError, OSError, AttributeError):  # not on this platform
        return 8 << 30


def _check_size(system, n_rows: int, n_cols: int) -> None:
    need = n_rows * max(1, n_cols) * 8
    if need > memory_budget():
        raise SystemStructureError(
            f"{system.origin}: recording {n_rows} points x {n_cols} columns needs {need / 2**30:.3g} GiB, more "
            f"than half this machine's memory ({2 * memory_budget() / 2**30:.3g} GiB); run shorter, take a larger "
            "step, or record fewer points (--record-every, record_every=) or variables (record=)")


def recorded_points(grid: Grid, every: int) -> np.ndarray:
    """Indices of the recorded communication points: multiples of ``every`` and the last."""
    pts = np.arange(0, grid.n_total + 1, every, dtype=np.int64)
    return pts if pts[-1] == grid.n_total else np.append(pts, grid.n_total)


class _Chunks:
    """Chunk sizes (in points) that keep each call of a loop near :data:`SLICE` seconds."""

    def __init__(self, every: int):
        self.points = CHUNK * every
        self.every = every

    def adapt(self, points: int, seconds: float):
        if points and seconds > 0:
            want = points * SLICE / seconds
            self.points = int(min(max(want, self.every), 64 * self.points, 1 << 24))


def execute(system: LoadedSystem, schedule: Schedule, grid: Grid, *, starts=None, native=True,
            progress=None, timing=False, on_partial=None, record_every=1, sink=None, reuse=False) -> Results:
    """Run ``schedule`` on ``system`` over ``grid``.

    Parameters
    ----------
    starts : dict, optional
        Component index -> {variable name: value}, applied after the bindings.
    native : bool
        Use the C core (default) or the Python loop.
    progress : bool or None
        Show a tqdm bar (None: only on long runs in a terminal).
    timing : bool
        Measure the time inside each component's fmi2 calls per communication step
        (:class:`cosim.observers.ComponentTiming`); off by default, since reading the clock
        around every call costs about as much as a small FMU's step.
    on_partial : callable, optional
        Called with the partial :class:`Results` before an error or interrupt
        propagates.
    record_every : int
        Record every k-th communication point (and the last).
    sink : cosim.observers.ResultsWriter, optional
        Receives the rows as they are computed and is closed when the run
        ends, however it ends: the file then holds every row recorded.
    reuse : bool
        Take the instances of an earlier run of this system (reset with
        fmi2Reset) instead of instantiating, and keep this run's for the next
        one when it completes (many short runs: campaigns). The results are
        the same; an FMU whose fmi2Reset fails is instantiated afresh.

    Raises
    ------
    cosim.errors.ModelError
        With ``partial`` holding the rows recorded before the failure.
    Interrupted
        On Ctrl-C (or SIGTERM in the CLI), with ``partial``.
    """
    if int(record_every) != record_every or record_every < 1:
        raise SystemStructureError(f"{system.origin}: record_every must be a positive integer, not {record_every!r}")
    record_every = int(record_every)
    n_points = grid.n_total + 1
    _check_size(system, n_points // record_every + 1, len(schedule.columns))
    points = recorded_points(grid, record_every)
    rec = Recorder(len(points), len(schedule.columns))
    times = (grid.t0_ns + points * grid.h_ns) / 1e9
    meta = {"algorithm": None, "native": native, "step": grid.h_ns / 1e9, "k": list(grid.k)}
    pooled = _reused(system) if reuse else None
    log = pooled[1] if pooled else RunLog()
    slaves = []
    bar = None
    loop = py = None
    in_chunk = False
    completed = False

    def stream():   # the sink counts what it holds (atomically with the write), so nothing goes twice
        if sink is not None and rec.rows > sink.rows:
            sink.write(times[sink.rows:rec.rows], rec.data[sink.rows:rec.rows])

    def teardown():
        if bar is not None:
            bar.close()
        if reuse and completed and slaves:
            with _shared(system).lock:
                _shared(system).pool.append((slaves, log))
            return
        for s in slaves:
            s.free()
        log.close()

    def partial(error):
        r = Results(times[: rec.rows], rec.data[: rec.rows], schedule.columns, schedule.column_types,
                    timing=timing_dict(system, loop) if loop else {}, complete=False, error=error, meta=meta)
        if sink is not None:
            stream()
            sink.close()
        if on_partial is not None:
            on_partial(r)
        return r

    try:
        slaves = instantiate(system, grid, starts or {}, log=log, slaves=pooled[0] if pooled else None)
        bar = Progress(n_points, progress)
        # the loop that will step also does the initialization exchange (the C core's is the
        # Python loop's, with its provisional values, in one call)
        stepper = (NativeLoop(system, schedule, grid, slaves, timing, record_every) if native else
                   PythonLoop(system, schedule, grid, slaves, timing, record_every))
        py = None if native else stepper
        try:
            for s in slaves:
                s.enter_initialization_mode()
            for _ in range(schedule.init_passes):
                if native:
                    stepper.exchange_init(0)
                else:
                    stepper.exchange(0, init=True)
            for s in slaves:
                s.exit_initialization_mode()
        except ModelError as exc:
            exc.partial = partial(f"initialization failed: {exc}")
            raise
        loop = stepper
        n = 0
        chunks = _Chunks(record_every)
        t_loop = _time.perf_counter()
        while n < n_points:
            m = min(n + chunks.points, n_points)
            t_chunk = _time.perf_counter()
            try:
                in_chunk = True
                got = loop.run(n, m, rec.data[rec.rows:])
                rec.rows, in_chunk = rec.rows + got, False
            except ModelError as exc:
                in_chunk = False
                rec.rows += exc.rows if native else loop.rows
                exc.partial = partial(str(exc))
                raise
            stream()
            chunks.adapt(m - n, _time.perf_counter() - t_chunk)
            bar.update(m - n)
            n = m
        meta["loop_seconds"] = _time.perf_counter() - t_loop
        if sink is not None:
            stream()
            sink.close()
        completed = True
    except KeyboardInterrupt as exc:
        with ignored():   # a second Ctrl-C must not cut short keeping the first one's results
            if in_chunk and loop is py:  # rows the Python loop wrote before the interrupt
                rec.rows += py.rows
            stopped = Interrupted(partial("interrupted"), terminated=isinstance(exc, Terminated))
            teardown()
        raise stopped from None
    except BaseException:
        if sink is not None:  # keep what was recorded; nothing recorded, nothing written
            sink.close() if rec.rows else sink.abandon()
        raise
    finally:
        teardown()
    return Results(times, rec.data, schedule.columns, schedule.column_types,
                   timing=timing_dict(system, loop), complete=True, meta=meta)
