"""The boundary between Python and the native core: generated from one
definition, checked at load, and every index and capacity checked before use."""
import copy

import numpy as np
import pytest

import cosim
from cosim.algorithm import build_schedule, make_grid
from cosim.execution import NativeLoop, PythonLoop, instantiate
from cosim.native import abi
from cosim.native.build import NativeUnavailable, check_abi, load_core
from tiny_systems import system_file


@pytest.fixture
def chain(tmp_path, tiny_fmus):
    p = system_file(tmp_path / "c.ssd", tiny_fmus, {"r": "ramp", "g": "gain", "i": "integrator"},
                    ["r.y -> g.u", "g.y -> i.u"], stop=0.1)
    return cosim.load(p).loaded


def test_one_definition_gives_the_header_and_the_ctypes_side():
    header = abi.c_header()
    assert f"#define COSIM_ABI_VERSION {abi.ABI_VERSION}" in header
    for name, fields in abi.STRUCTS.items():
        assert f"}} {name};" in header
        cls = abi.ctypes_struct(name)
        assert [f for f, _ in cls._fields_] == [f for f, _, _ in fields]
    for i, kind in enumerate(abi.OP_KINDS):
        assert f"OP_{kind} = {i}" in header
    for name, code in abi.ERR_CODE.items():
        assert f"ERR_{name} = {code}" in header


def test_a_core_built_from_another_definition_is_refused(monkeypatch):
    lib = load_core()
    check_abi(lib, "core")      # the real one passes
    monkeypatch.setattr(abi, "ABI_VERSION", abi.ABI_VERSION + 1)
    with pytest.raises(NativeUnavailable, match="ABI version"):
        check_abi(lib, "core")
    monkeypatch.undo()
    real = abi.layout()
    monkeypatch.setattr(abi, "layout", lambda: real[:-1] + [real[-1] + 8])
    with pytest.raises(NativeUnavailable, match="struct layout differs"):
        check_abi(lib, "core")


def _loop(system, schedule):
    grid = make_grid(system, None, None, None)
    slaves = instantiate(system, grid, {})
    return grid, slaves


@pytest.mark.parametrize("spoil, what", [
    (lambda s: s.ops[0].idx.__setitem__(0, s.n_slots), "an op's slots"),
    (lambda s: s.ops[0].idx.__setitem__(0, -1), "an op's slots"),
    (lambda s: s.rec_slots.__setitem__(0, s.n_slots + 3), "a recorded slot"),
    (lambda s: setattr(s.ops[0], "slave", 7), "an op's slave"),
    (lambda s: setattr(s.ops[0], "kind", 9), "an op kind"),
])
def test_the_core_refuses_a_schedule_with_an_index_out_of_bounds(chain, spoil, what):
    schedule = build_schedule(chain, "gauss-seidel")
    spoil(schedule)
    grid, slaves = _loop(chain, schedule)
    try:
        with pytest.raises(RuntimeError, match=f"refused the schedule \\({what}"):
            NativeLoop(chain, schedule, grid, slaves)
    finally:
        for s in slaves:
            s.free()


def test_the_core_writes_rows_only_within_the_room_it_is_given(chain):
    schedule = build_schedule(chain, "gauss-seidel")
    grid, slaves = _loop(chain, schedule)
    try:
        for s in slaves:
            s.enter_initialization_mode()
        for s in slaves:
            s.exit_initialization_mode()
        loop = NativeLoop(chain, schedule, grid, slaves)
        out = np.zeros((3, len(schedule.rec_slots)))
        with pytest.raises(RuntimeError, match="out out of bounds"):
            loop.run(0, 5, out)          # five points, room for three rows
    finally:
        for s in slaves:
            s.free()


def test_an_integer_that_does_not_fit_stops_both_loops_alike(chain):
    """A value bound for an fmi2Integer outside the C int range: refused, not truncated."""
    results = []
    for native in (True, False):
        schedule = build_schedule(chain, "gauss-seidel")
        set_op = next(op for op in schedule.ops if op.kind == abi.OP_SET)
        set_op.type = "Integer"                       # as if the input were an Integer ...
        set_op.factor, set_op.offset = [1.0] * len(set_op.idx), [3e9] * len(set_op.idx)   # ... moved past 2^31
        grid, slaves = _loop(chain, schedule)
        try:
            for s in slaves:
                s.enter_initialization_mode()
            for s in slaves:
                s.exit_initialization_mode()
            loop = (NativeLoop if native else PythonLoop)(chain, copy.deepcopy(schedule), grid, slaves)
            with pytest.raises(cosim.ModelError, match="does not fit an FMI Integer") as err:
                loop.run(0, 3, np.zeros((4, len(schedule.rec_slots))))
            results.append(str(err.value))
        finally:
            for s in slaves:
                s.free()
    assert results[0] == results[1]
