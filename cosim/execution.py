"""One run of a loaded system: instantiate, initialize, step, record.

Two interchangeable step loops execute the same :class:`cosim.algorithm.Schedule`
with the same fmi2 calls in the same order, so they give bit-identical results:

- :class:`NativeLoop` hands the whole loop to the C core
  (``cosim/native/core.c``), called in chunks of communication points so
  Python can update the progress bar and react to Ctrl-C between chunks;
- :class:`PythonLoop` runs it with raw ctypes calls (no compiler needed).
"""

from __future__ import annotations

import ctypes
import math
import time as _time
from ctypes import POINTER, c_double, c_int, c_longlong, c_uint

import numpy as np

from .algorithm import EV_PATCH, OP_ITER_BEGIN, OP_ITER_END, OP_PREFETCH, OP_SET, T_CODE, Grid, Schedule
from .errors import ModelError, SystemStructureError
from .observers import ComponentTiming, Progress, Recorder, Results
from .slave import FmiLibrary, Slave, VrArray
from .system import LoadedSystem

CHUNK = 8192
_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a run; ``partial`` holds the results recorded so far."""

    def __init__(self, partial):
        super().__init__("interrupted")
        self.partial = partial


def _libraries(system: LoadedSystem):
    from .fmu_file import binary_path

    libs = {}
    out = []
    for c in system.components:
        p = binary_path(c.unpacked, c.md)
        if p not in libs:
            libs[p] = FmiLibrary(p)
        out.append(libs[p])
    return out


def instantiate(system: LoadedSystem, grid: Grid, starts_override: dict, logging=False) -> list[Slave]:
    """Instantiate every component, set up the experiment and the start values."""
    slaves = []
    try:
        for c, lib in zip(system.components, _libraries(system)):
            s = Slave(lib, c.name, c.md.guid, (c.unpacked / "resources").resolve().as_uri(), logging)
            slaves.append(s)
            s.setup_experiment(grid.time(0), grid.stop_time)
        for ci, (c, s) in enumerate(zip(system.components, slaves)):
            starts = dict(c.starts)
            starts.update(starts_override.get(ci, {}))
            for t in ("Real", "Integer", "Boolean"):
                items = [(c.md.by_name[n], v) for n, v in starts.items() if c.md.by_name[n].type == t]
                if items:
                    arr = VrArray([v.vr for v, _ in items], t)
                    for i, (_, val) in enumerate(items):
                        arr.values[i] = float(val) if t == "Real" else int(val)
                    s.set(arr)
    except BaseException:
        for s in slaves:
            s.free()
        raise
    return slaves


class PythonLoop:
    """The step loop in Python over raw ctypes (reference implementation)."""

    def __init__(self, system, schedule: Schedule, grid: Grid, slaves, timing=True, every=1):
        self.system, self.s, self.grid, self.slaves = system, schedule, grid, slaves
        self.every = every
        self.rows = 0
        self.buf = np.zeros(schedule.n_slots)
        self.ops = []
        for op in schedule.ops:
            arr = VrArray(op.vrs, op.type)
            idx = list(op.idx)
            self.ops.append((op, arr, idx))
        self.rec = np.array(schedule.rec_slots, dtype=np.intp)
        self.next_event = 0
        n = len(slaves)
        self.t_sum, self.t_max, self.t_count = [0] * n, [0] * n, [0] * n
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
                    raise self._fail(op.slave, n, f"component {s.name!r}: output {op.names[i]!r} is {v} "
                                                  f"at t={self.grid.time(n):.9g}", op.names[i])
                buf[sl] = v
        else:
            for i, sl in enumerate(slots):
                buf[sl] = float(vals[i])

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
                vals[i] = int(v)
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
                if np.all(np.abs(new - old) <= op.factor[0] * (1.0 + np.abs(new))):
                    continue
                iteration += 1
                if iteration >= op.vrs[0]:
                    raise ModelError(f"algebraic loop did not converge in {op.vrs[0]} iterations at "
                                     f"t={self.grid.time(n):.9g}: {self.s.loops[i - 1]}", time=self.grid.time(n))
                buf[op.held] = new
                i = op.slave + 1
                continue
            due = init or n % self.grid.k[op.slave] == 0
            if op.kind == OP_SET:
                if due:
                    self._set(op, arr, idx, n, init)
            elif due:  # values in initialization mode are provisional: checked after exit
                self._get(op, arr, op.idx, n, check=not init)
            elif op.kind == OP_PREFETCH:
                for i, h in zip(op.idx, op.held):
                    self.buf[i] = self.buf[h]

    def _event(self, ev, n):
        if ev.kind == EV_PATCH:
            self.buf[ev.slot] = ev.value
            self.ops[ev.op][2][ev.pos] = ev.slot
            return
        arr = VrArray([ev.vr], ev.type)
        arr.values[0] = ev.value if ev.type == "Real" else (int(ev.value != 0.0) if ev.type == "Boolean"
                                                             else int(ev.value))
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
            if n >= g.n_total:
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
                        self.t_sum[ci] += d
                        self.t_count[ci] += 1
                        self.t_max[ci] = max(self.t_max[ci], d)
                    else:
                        s.do_step(t, h)
        return self.rows


class NativeLoop:
    """The step loop in the C core; same semantics as :class:`PythonLoop`."""

    def __init__(self, system, schedule: Schedule, grid: Grid, slaves, timing=True, every=1):
        from .native.build import CCtx, CEvent, COp, CSlave, load_core

        self.core = load_core()
        self.system, self.s, self.grid, self.slaves = system, schedule, grid, slaves
        self._keep = []
        n = len(slaves)
        cs = (CSlave * n)()
        for i, (c, sl) in enumerate(zip(system.components, slaves)):
            if self.core.cosim_resolve(str(sl.lib.path).encode(), ctypes.byref(cs[i])) != 0:
                raise ModelError(f"component {c.name!r}: native core cannot resolve the fmi2 functions "
                                 f"of {sl.lib.path}", component=c.name)
            cs[i].instance = sl.instance
            cs[i].k = grid.k[i]
        ops = (COp * max(1, len(schedule.ops)))()
        width = 1
        for i, op in enumerate(schedule.ops):
            o = ops[i]
            o.slave, o.kind, o.type = op.slave, op.kind, T_CODE[op.type]
            o.n = len(op.idx) if op.kind in (OP_ITER_BEGIN, OP_ITER_END) else len(op.vrs)
            width = max(width, len(op.vrs))
            o.vrs = self._arr(c_uint, op.vrs)
            o.idx = self._arr(c_int, op.idx)
            if op.held is not None:
                o.held = self._arr(c_int, op.held)
            if op.factor is not None:
                o.factor = self._arr(c_double, op.factor)
                o.offset = self._arr(c_double, op.offset if op.offset is not None else [0.0] * len(op.factor))
        evs = (CEvent * max(1, len(schedule.events)))()
        for i, e in enumerate(schedule.events):
            evs[i] = CEvent(e.step, e.kind, e.slave, T_CODE[e.type], e.vr, e.value, e.op, e.pos, e.slot)
        self.buf = np.zeros(max(1, schedule.n_slots))
        self.t_sum, self.t_max, self.t_count = ((c_longlong * n)() for _ in range(3))
        ctx = CCtx()
        ctx.n_slaves, ctx.slaves = n, cs
        ctx.n_ops, ctx.ops = len(schedule.ops), ops
        ctx.buf = self.buf.ctypes.data_as(POINTER(c_double))
        ctx.n_rec = len(schedule.rec_slots)
        ctx.rec = self._arr(c_int, schedule.rec_slots or [0])
        ctx.n_events, ctx.events, ctx.next_event = len(schedule.events), evs, 0
        ctx.t0_ns, ctx.h_ns, ctx.n_total = grid.t0_ns, grid.h_ns, grid.n_total
        ctx.timing = int(timing)
        ctx.rec_every = int(every)
        due = (c_int * n)()
        ctx.due = due
        ctx.t_sum, ctx.t_max, ctx.t_count = self.t_sum, self.t_max, self.t_count
        scratch, iscratch = (c_double * width)(), (c_int * width)()
        ctx.scratch, ctx.iscratch = scratch, iscratch
        self._keep += [cs, ops, evs, scratch, iscratch, due]
        self.ctx = ctx

    def _arr(self, ctype, values):
        a = (ctype * max(1, len(values)))(*values)
        self._keep.append(a)
        return a

    def sync_buffer_from(self, buf):
        self.buf[: len(buf)] = buf[: len(self.buf)]

    def run(self, n_begin, n_end, out: np.ndarray) -> int:
        if out.shape[1] == 0:
            out = np.empty((n_end - n_begin + 1, 1))
        done = self.core.cosim_run(ctypes.byref(self.ctx), n_begin, n_end, out.ctypes.data_as(POINTER(c_double)))
        if done < 0:
            rows = -1 - done
            raise self._error(rows)
        return done

    def _error(self, rows):
        c = self.ctx
        n = c.err_step
        comp = self.slaves[c.err_slave]
        t = self.grid.time(n)
        if c.err_kind == 4:
            err = ModelError(f"algebraic loop did not converge in {self.s.ops[c.err_op].vrs[0]} iterations at "
                             f"t={t:.9g}: {self.s.loops[c.err_op]}", time=t)
            err.rows = rows
            return err
        if c.err_kind == 2:
            name = self.s.ops[c.err_op].names[c.err_pos]
            err = ModelError(f"component {comp.name!r}: output {name!r} is "
                             f"{c.scratch[c.err_pos]} at t={t:.9g}", component=comp.name, variable=name, time=t)
        else:
            from .slave import recent_messages

            msgs = "; ".join(recent_messages(comp.name, 1)) or "no message logged"
            func = (c.err_func or b"?").decode()
            err = ModelError(f"component {comp.name!r}: {func} returned {_STATUS[c.err_status]} at t={t:.9g} ({msgs})",
                             component=comp.name, time=t)
        comp.state = "error"
        err.rows = rows
        return err


def timing_dict(system, loop) -> dict:
    return {c.name: ComponentTiming(int(loop.t_count[i]), loop.t_sum[i] / 1e9, loop.t_max[i] / 1e9)
            for i, c in enumerate(system.components)}


def recorded_points(grid: Grid, every: int) -> np.ndarray:
    """Indices of the recorded communication points: multiples of ``every`` and the last."""
    pts = np.arange(0, grid.n_total + 1, every, dtype=np.int64)
    return pts if pts[-1] == grid.n_total else np.append(pts, grid.n_total)


def execute(system: LoadedSystem, schedule: Schedule, grid: Grid, *, starts=None, native=True,
            progress=None, timing=True, on_partial=None, record_every=1) -> Results:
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
        Measure each component's doStep time.
    on_partial : callable, optional
        Called with the partial :class:`Results` before an error or interrupt
        propagates (the API uses it to flush the output file).

    Raises
    ------
    cosim.errors.ModelError
        With ``partial`` holding the rows recorded before the failure.
    Interrupted
        On Ctrl-C, with ``partial``.
    """
    if int(record_every) != record_every or record_every < 1:
        raise SystemStructureError(f"{system.origin}: record_every must be a positive integer, not {record_every!r}")
    record_every = int(record_every)
    slaves = instantiate(system, grid, starts or {})
    n_points = grid.n_total + 1
    points = recorded_points(grid, record_every)
    rec = Recorder(len(points), len(schedule.columns))
    times = (grid.t0_ns + points * grid.h_ns) / 1e9
    meta = {"algorithm": None, "native": native, "step": grid.h_ns / 1e9, "k": list(grid.k)}
    bar = Progress(n_points, progress)
    loop = py = None
    in_chunk = False

    def partial(error):
        r = Results(times[: rec.rows], rec.data[: rec.rows], schedule.columns, schedule.column_types,
                    timing=timing_dict(system, loop) if loop else {}, complete=False, error=error, meta=meta)
        if on_partial is not None:
            on_partial(r)
        return r

    try:
        py = PythonLoop(system, schedule, grid, slaves, timing, record_every)
        try:
            for s in slaves:
                s.enter_initialization_mode()
            for _ in range(schedule.init_passes):
                py.exchange(0, init=True)
            for s in slaves:
                s.exit_initialization_mode()
        except ModelError as exc:
            exc.partial = partial(f"initialization failed: {exc}")
            raise
        if native:
            loop = NativeLoop(system, schedule, grid, slaves, timing, record_every)
            loop.sync_buffer_from(py.buf)
        else:
            loop = py
        n = 0
        in_chunk = False
        t_loop = _time.perf_counter()
        while n < n_points:
            m = min(n + CHUNK * record_every, n_points)
            try:
                in_chunk = True
                got = loop.run(n, m, rec.data[rec.rows:])
                rec.rows, in_chunk = rec.rows + got, False
            except ModelError as exc:
                rec.rows += exc.rows if native else loop.rows
                exc.partial = partial(str(exc))
                raise
            bar.update(m - n)
            n = m
        meta["loop_seconds"] = _time.perf_counter() - t_loop
    except KeyboardInterrupt:
        if in_chunk and loop is py:  # rows the Python loop wrote before the interrupt
            rec.rows += py.rows
        raise Interrupted(partial("interrupted")) from None
    finally:
        bar.close()
        for s in slaves:
            s.free()
    return Results(times, rec.data, schedule.columns, schedule.column_types,
                   timing=timing_dict(system, loop), complete=True, meta=meta)

