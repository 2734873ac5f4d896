"""Algorithm semantics of the master on tiny FMUs; native vs Python; run-time errors."""

import numpy as np
import pytest

import cosim
from cosim.errors import AlgebraicLoopError, ModelError, SystemStructureError
from tiny_systems import system_file

BOTH = pytest.mark.parametrize("native", [True, False], ids=["native", "python"])


@pytest.fixture
def chain(tmp_path, tiny_fmus):  # noqa: F811
    p = system_file(tmp_path / "chain.ssd", tiny_fmus, {"r": "ramp", "g": "gain", "i": "integrator"},
                    ["r.y -> g.u", "g.y -> i.u"], stop=0.1, step=0.01)
    return cosim.load(p)


@BOTH
def test_gauss_seidel_has_no_delay(chain, native):
    r = chain.simulate(native=native)
    assert np.array_equal(r["r.y"], r.time)
    assert np.array_equal(r["g.y"], 2 * r.time)          # same-point feedthrough
    # zero-order hold over each step: x(t_{n+1}) = x(t_n) + 2 t_n h
    expect = np.concatenate([[0.0], np.cumsum(2 * r.time[:-1] * 0.01)])
    np.testing.assert_allclose(r["i.y"], expect, rtol=1e-12, atol=1e-15)


@BOTH
def test_jacobi_delays_every_connection_by_one_step(chain, native):
    r = chain.simulate(algorithm="jacobi", native=native)
    gs = chain.simulate()
    assert np.array_equal(r["g.y"][1:], gs["g.y"][:-1])   # one step late
    assert r["g.y"][0] == 0.0


@BOTH
def test_initial_exchange_in_initialization_mode(tmp_path, tiny_fmus, native):  # noqa: F811
    p = system_file(tmp_path / "init.ssd", tiny_fmus, {"i": "integrator", "g": "gain"}, ["i.y -> g.u"],
                    stop=0.05, step=0.01, bindings={"i": {"x0": 3.0}})
    s = cosim.load(p)
    for alg in ("gauss-seidel", "jacobi"):
        r = s.simulate(algorithm=alg, native=native)
        assert r["g.y"][0] == 6.0, alg     # fmpy.ssp would start the connector at 0


@BOTH
def test_multi_rate_hold_and_sample_feedthrough(tmp_path, tiny_fmus, native):  # noqa: F811
    p = system_file(tmp_path / "mr.ssd", tiny_fmus, {"r": "ramp", "s": "sampler", "g": "gain"},
                    ["r.y -> s.u", "s.y -> g.u"], stop=0.2, step=0.01, steps={"s": 0.05},
                    bindings={"s": {"Ts": 0.05}})
    r = cosim.load(p).simulate(native=native)
    held = np.floor(np.round(r.time / 0.05, 9)) * 0.05
    np.testing.assert_allclose(r["s.y"], held, atol=1e-12)   # the row at a sample instant holds that sample
    np.testing.assert_allclose(r["g.y"], 2 * held, atol=1e-12)


@BOTH
def test_slow_source_is_held_for_fast_reader(tmp_path, tiny_fmus, native):  # noqa: F811
    p = system_file(tmp_path / "slow.ssd", tiny_fmus, {"r": "ramp", "g": "gain"}, ["r.y -> g.u"],
                    stop=0.1, step=0.01, steps={"r": 0.05})
    r = cosim.load(p).simulate(native=native)
    held = np.floor(np.round(r.time / 0.05, 9)) * 0.05
    np.testing.assert_allclose(r["r.y"], held, atol=1e-12)
    np.testing.assert_allclose(r["g.y"], 2 * held, atol=1e-12)


def test_algebraic_loop_is_named(tmp_path, tiny_fmus):  # noqa: F811
    p = system_file(tmp_path / "loop.ssd", tiny_fmus, {"a": "gain", "b": "gain"}, ["a.y -> b.u", "b.y -> a.u"])
    s = cosim.load(p)
    with pytest.raises(AlgebraicLoopError, match=r"algebraic loop \(direct feedthrough cycle\): "
                                                 r"(a\.y -> b\.u -> b\.y -> a\.u -> a\.y|b\.y -> a\.u -> a\.y -> b\.u -> b\.y)"):
        s.simulate()
    s.simulate(algorithm="jacobi")  # Jacobi has no loop (every connection is delayed)


@BOTH
def test_break_loop_uses_left_limit(tmp_path, tiny_fmus, native):  # noqa: F811
    # i.y -> g.u -> g.y -> i.u: no loop (integrator); with gains a,b: break one connection
    p = system_file(tmp_path / "brk.ssd", tiny_fmus, {"r": "ramp", "a": "gain", "b": "gain"},
                    ["b.y -> a.u", "a.y -> b.u"], stop=0.05, step=0.01, breaks=["b.y -> a.u"],
                    bindings={"a": {"k": 0.5}, "b": {"k": 0.5}})
    r = cosim.load(p).simulate(native=native)
    assert np.all(r["a.y"] == 0.0)


@BOTH
def test_overrides(chain, native):
    s = chain.copy()
    s.override(t=0.05, target="g.k", value=3.0)
    s.override(t=0.08, target="i.u", value=1.0)   # connected input: held at 1 from t=0.08
    r = s.simulate(native=native)
    t = r.time
    np.testing.assert_array_equal(r["g.y"][t < 0.045], 2 * t[t < 0.045])
    np.testing.assert_array_equal(r["g.y"][t > 0.045], 3 * t[t > 0.045])
    i = r["i.y"]
    np.testing.assert_allclose(np.diff(i)[8:], 0.01, rtol=1e-12)
    assert np.diff(i)[7] != 0.01


def test_override_of_fixed_parameter_refused(chain):
    with pytest.raises(SystemStructureError, match=r"i\.x0 is a fixed parameter and cannot change during the run; "
                                                   r"set it before the run with set\(\)"):
        chain.override(t=0.5, target="i.x0", value=1.0)


def test_override_outside_run(chain):
    chain = chain.copy()
    chain.override(t=5.0, target="g.k", value=1.0)
    with pytest.raises(SystemStructureError, match=r"override of g\.k at t=5: time is outside the run \[0, 0\.1\]"):
        chain.simulate()


def test_set_unknown_and_output(chain):
    with pytest.raises(SystemStructureError, match=r"component 'g' has no variable 'kk' \(closest: k\)"):
        chain.set("g.kk", 1.0)
    with pytest.raises(SystemStructureError, match=r"g\.y is output \(continuous\); only parameters and inputs can be set"):
        chain.set("g.y", 1.0)
    with pytest.raises(SystemStructureError, match=r"no component 'gg' \(closest: g\)"):
        chain.set("gg.k", 1.0)
    with pytest.raises(SystemStructureError, match=r"'x' is not a valid Real for 'k'"):
        chain.set("g.k", "x")


@pytest.mark.parametrize("kw, msg", [
    ({"stop_time": 0.0}, r"stop time 0 is not after start time 0"),
    ({"step": 0.03}, r"run length 0\.1 - 0 s is not a whole number of base steps 0\.03 s"),
    ({"algorithm": "rk4"}, r"unknown algorithm 'rk4'; choose one of gauss-seidel, jacobi"),
    ({"record": ["g.q"]}, r"component 'g' has no variable 'q'"),
])
def test_run_argument_errors(chain, kw, msg):
    with pytest.raises(SystemStructureError, match=msg):
        chain.simulate(**kw)


def test_component_step_not_multiple(tmp_path, tiny_fmus):  # noqa: F811
    p = system_file(tmp_path / "m.ssd", tiny_fmus, {"r": "ramp"}, [], steps={"r": 0.015}, step=0.01, stop=0.03)
    with pytest.raises(SystemStructureError, match=r"component 'r': step 0\.015 s is not a multiple of the base step 0\.01 s"):
        cosim.load(p).simulate()


def test_record_selection_and_locals(chain):
    r = chain.simulate(record=["i.y", "g.k"])
    assert r.columns == ["i.y", "g.k"]
    assert np.all(r["g.k"] == 2.0)


@BOTH
def test_fmu_error_stops_with_component_and_time(tmp_path, tiny_fmus, native):  # noqa: F811
    p = system_file(tmp_path / "e.ssd", tiny_fmus, {"s": "sqrtblk"}, [], stop=1.0, step=0.01,
                    bindings={"s": {"T": 0.5}})
    out = tmp_path / "partial.csv"
    # FMI 2.0: a state turning NaN discards the step (StepFailed); the FMU names the substep's end
    with pytest.raises(ModelError, match=r"component 's': fmi2DoStep returned Discard at t=0\.5 "
                                         r"\(\[s\] Discard .*fmi2DoStep: state xs became NaN at t = 0\.501\)") as ei:
        cosim.load(p).simulate(out=out, native=native)
    part = ei.value.partial
    assert ei.value.component == "s" and ei.value.time == 0.5
    assert not part.complete and part.time[-1] == 0.5 and len(part) == 51
    back = cosim.read_results(out)
    assert np.array_equal(back.data, part.data)


@BOTH
def test_nan_output_names_variable(tmp_path, tiny_fmus, native):  # noqa: F811
    p = system_file(tmp_path / "n.ssd", tiny_fmus, {"s": "sqrtblk"}, [], stop=1.0, step=0.01,
                    bindings={"s": {"T2": 0.3}})
    with pytest.raises(ModelError, match=r"component 's': output 'y2' is nan at t=0\.31") as ei:
        cosim.load(p).simulate(native=native)
    assert ei.value.variable == "y2"
    assert len(ei.value.partial) == 31


@BOTH
def test_a_nan_output_at_initialization_is_not_passed_on(tmp_path, tiny_fmus, native):  # noqa: F811
    """In initialization mode the values are provisional: a NaN output is not set on its consumer
    (the finite ones of the same set are), and the run fails at the first checked exchange,
    naming it; the C core's initialization pass and the Python loop's agree."""
    p = system_file(tmp_path / "i.ssd", tiny_fmus, {"s": "sqrtblk", "a": "sum2"},
                    ["s.y -> a.u1", "s.y2 -> a.u2"], stop=0.1, step=0.01, bindings={"s": {"T2": -1.0}})
    with pytest.raises(ModelError, match=r"^component 's': output 'y2' is nan at t=0$") as ei:
        cosim.load(p).simulate(native=native)
    assert ei.value.variable == "y2" and len(ei.value.partial) == 0


@BOTH
def test_the_initialization_pass_sets_the_finite_values_of_a_partly_nan_set(tmp_path, tiny_fmus,  # noqa: F811
                                                                              native):
    """s.y2 = sqrt(-1) is not finite at initialization, g.y = x0 = 2.5 is: one set op carries both
    to a.u1 and a.u2; a.u1 keeps its start value (0), a.u2 gets 2.5, in either loop."""
    from cosim.algorithm import build_schedule, make_grid
    from cosim.execution import NativeLoop, PythonLoop, instantiate
    from cosim.slave import VrArray
    p = system_file(tmp_path / "i.ssd", tiny_fmus, {"s": "sqrtblk", "g": "integrator", "a": "sum2"},
                    ["s.y2 -> a.u1", "g.y -> a.u2"], stop=0.1, step=0.01,
                    bindings={"s": {"T2": -1.0}, "g": {"x0": 2.5}})
    loaded = cosim.load(p).loaded
    grid = make_grid(loaded, None, None, None)
    schedule = build_schedule(loaded, "gauss-seidel")
    a = loaded.index("a")
    assert any(op.slave == a and op.kind == 0 and len(op.vrs) == 2 for op in schedule.ops)  # one set
    slaves = instantiate(loaded, grid, {})
    try:
        for s in slaves:
            s.enter_initialization_mode()
        if native:
            NativeLoop(loaded, schedule, grid, slaves).exchange_init(0)
        else:
            PythonLoop(loaded, schedule, grid, slaves).exchange(0, init=True)
        u = VrArray([loaded.components[a].md.by_name[n].vr for n in ("u1", "u2")], "Real")
        slaves[a].get(u)
        assert list(u.values) == [0.0, 2.5]
    finally:
        for s in slaves:
            s.free()


def test_timing_recorded(chain):
    r = chain.simulate(timing=True)
    assert set(r.timing) == {"r", "g", "i"}
    assert r.timing["g"].calls == 10


@BOTH
@pytest.mark.parametrize("every", [1, 3, 10])
def test_record_every(chain, native, every):
    full = chain.simulate(native=native)
    r = chain.simulate(native=native, record_every=every)
    idx = sorted(set(range(0, len(full), every)) | {len(full) - 1})
    assert np.array_equal(r.time, full.time[idx]) and np.array_equal(r.data, full.data[idx])


def test_record_every_refuses_bad_values(chain):
    with pytest.raises(SystemStructureError, match=r"record_every must be a positive integer, not 0"):
        chain.simulate(record_every=0)


def test_progress_bar(chain, capsys):
    chain.simulate(progress=True)
    assert "step" in capsys.readouterr().err


@BOTH
def test_algebraic_loop_solved_by_iteration(tmp_path, tiny_fmus, native):  # noqa: F811
    # s.y = 1 * g.y + r.y, g.y = 0.5 * s.y  =>  s.y = 2 t, g.y = t
    p = system_file(tmp_path / "it.ssd", tiny_fmus, {"r": "ramp", "s": "sum2", "g": "gain"},
                    ["r.y -> s.u2", "s.y -> g.u", "g.y -> s.u1"], stop=0.1, step=0.01, bindings={"g": {"k": 0.5}})
    s = cosim.load(p)
    with pytest.raises(AlgebraicLoopError, match=r"s\.y -> g\.u -> g\.y -> s\.u1 -> s\.y|g\.y -> s\.u1 -> s\.y -> g\.u -> g\.y"):
        s.simulate()
    r = s.simulate(loops="iterate", native=native)
    np.testing.assert_allclose(r["s.y"], 2 * r.time, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(r["g.y"], r.time, rtol=1e-10, atol=1e-12)


def test_iteration_native_equals_python_and_divergence_is_named(tmp_path, tiny_fmus):  # noqa: F811
    p = system_file(tmp_path / "it.ssd", tiny_fmus, {"r": "ramp", "s": "sum2", "g": "gain"},
                    ["r.y -> s.u2", "s.y -> g.u", "g.y -> s.u1"], stop=0.1, step=0.01, bindings={"g": {"k": 0.5}})
    s = cosim.load(p)
    a, b = s.simulate(loops="iterate"), s.simulate(loops="iterate", native=False)
    assert np.array_equal(a.data, b.data)
    s.set("g.k", 2.0)   # y = 2 y + t has the fixed point -t but the iteration diverges
    for native in (True, False):
        with pytest.raises(ModelError, match=r"algebraic loop did not converge in 200 iterations at t=0\.01: "):
            s.simulate(loops="iterate", native=native)
    with pytest.raises(SystemStructureError, match=r"unknown loops mode 'solve'; choose one of error, iterate"):
        s.simulate(loops="solve")
