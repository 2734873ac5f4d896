"""Contract tests of the sensors block, on its CasADi functions.

The discrete update is driven in a Python loop exactly as the block contract
says: at sample ``t_k = k Ts`` the state becomes ``update(t_k, ., z, u(t_k), p)``
and the outputs are read from it. FMU-level checks live at the end.
"""
from __future__ import annotations

import re

import numpy as np
import pytest
from scipy import stats

from models import sensors
from models.sensors import BIAS, DRIFT, GAIN, STUCK, sensors_block

TS = 0.01


@pytest.fixture(scope="module")
def block():
    return sensors_block()


def params(block, **overrides):
    """Parameter vector with ``name=value`` overrides (``fault_1_size`` -> ``fault[1].size``)."""
    p = np.array(block.default_vector("p"))
    for key, value in overrides.items():
        name = key
        if key.startswith("fault_"):
            _, slot, field = key.split("_", 2)
            name = f"fault[{slot}].{field}"
        elif key.startswith("sigma_"):
            name = f"sigma[{key.split('_')[1]}]"
        p[block.index("p", name)] = value
    return p


def run(block, p, n, inputs=None):
    """Sample ``n`` instants; returns (z (n x 6), fault_active (n x 6), times)."""
    z = np.array(block.initial(0.0, [], np.zeros(len(block.discrete_states)), np.zeros(6), p)[1]).ravel()
    times = np.arange(n) * TS
    u = np.zeros((n, 6)) if inputs is None else inputs
    out = np.empty((n, 12))
    for k in range(n):
        z = np.array(block.update(times[k], [], z, u[k], p)).ravel()
        out[k] = np.array(block.outputs_function(times[k], [], z, u[k], p)).ravel()
    return out[:, :6], out[:, 6:], times


def true_signals(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 6)) * [1, 1, 3, 3, 20, 20]


# ---------------------------------------------------------------- sampling, noise
def test_noise_free_gives_sampled_signals_exactly(block):
    u = true_signals(300)
    p = params(block, **{f"sigma_{i}": 0.0 for i in range(1, 7)})
    z, active, _ = run(block, p, 300, u)
    np.testing.assert_array_equal(z, u)
    assert not active.any()


def test_outputs_are_held_between_samples(block):
    p = params(block)
    z0 = np.array(block.initial(0.0, [], np.zeros(22), np.zeros(6), p)[1]).ravel()
    z1 = np.array(block.update(0.0, [], z0, np.ones(6), p)).ravel()
    y_a = np.array(block.outputs_function(0.004, [], z1, np.full(6, 7.0), p)).ravel()
    y_b = np.array(block.outputs_function(0.009, [], z1, np.full(6, -3.0), p)).ravel()
    np.testing.assert_array_equal(y_a, y_b)


def test_noise_statistics(block):
    n = 10_000
    z, _, _ = run(block, params(block), n)
    w = z / np.array(sensors.SIGMA_DEFAULT)
    # mean: 4.5 standard errors; std: 4.5 standard errors of s (~1/sqrt(2n))
    assert np.all(np.abs(w.mean(axis=0)) < 4.5 / np.sqrt(n))
    assert np.all(np.abs(w.std(axis=0, ddof=1) - 1) < 4.5 / np.sqrt(2 * n))
    for c in range(6):
        assert stats.kstest(w[:, c], "norm").pvalue > 1e-4, f"channel {c + 1} not Gaussian"
    corr = np.corrcoef(w.T) - np.eye(6)
    assert np.abs(corr).max() < 4.5 / np.sqrt(n), "channels correlated"
    lag1 = [np.corrcoef(w[1:, c], w[:-1, c])[0, 1] for c in range(6)]
    assert np.abs(lag1).max() < 4.5 / np.sqrt(n), "noise correlated in time"


def test_same_seed_same_bytes_other_seed_differs(block):
    a, _, _ = run(block, params(block, seed=7), 200)
    b, _, _ = run(block, params(block, seed=7), 200)
    c, _, _ = run(block, params(block, seed=8), 200)
    assert a.tobytes() == b.tobytes()
    assert not np.any(a == c)
    # neighbouring seeds are separate streams, not shifted copies
    r = np.corrcoef(a.ravel() / np.tile(sensors.SIGMA_DEFAULT, 200),
                    c.ravel() / np.tile(sensors.SIGMA_DEFAULT, 200))[0, 1]
    assert abs(r) < 4.5 / np.sqrt(a.size)


def _reference_uniforms(seed, n):
    """The generator in Python integers (exact), stream ``seed``."""
    state = []
    for (m, a), s0 in zip(sensors.LCG, sensors.START_STATE):
        state.append(pow(a, seed * 2**sensors.STREAM_SHIFT, m) * s0 % m)
    (m1, a1), (m2, a2) = sensors.LCG
    s1, s2 = state
    out = []
    for _ in range(n):
        s1, s2 = a1 * s1 % m1, a2 * s2 % m2
        d = s1 - s2
        out.append((d + m1 - 1 if d < 1 else d) / m1)
    return out


@pytest.mark.parametrize("seed", [0, 1, 2, 12345, 2**31 - 1])
def test_generator_is_exact_integer_arithmetic(seed):
    import casadi as ca
    s = ca.SX.sym("s")
    s1, s2 = sensors.seeded_state(s)
    outs, draws = [], 12
    for _ in range(draws):
        u, s1, s2 = sensors.uniform(s1, s2)
        outs.append(u)
    got = np.array(ca.Function("u", [s], [ca.vertcat(*outs)])(seed)).ravel()
    assert got.tolist() == _reference_uniforms(seed, draws)


def test_normals_are_box_muller_of_the_uniforms(block):
    u = _reference_uniforms(1, 6)
    r = [np.sqrt(-2 * np.log(u[2 * j])) for j in range(3)]
    w = [2 * np.pi * u[2 * j + 1] for j in range(3)]
    expect = np.array([f(w[j]) * r[j] for j in range(3) for f in (np.cos, np.sin)])
    z, _, _ = run(block, params(block), 1)
    np.testing.assert_allclose(z[0] / np.array(sensors.SIGMA_DEFAULT), expect, rtol=1e-13)


# ---------------------------------------------------------------- faults
T_ON, T_OFF, N = 1.05, 2.09, 300


def _faulty_and_clean(block, kind, size, sensor=4, **extra):
    u = true_signals(N, seed=3)
    clean, _, times = run(block, params(block, seed=5), N, u)
    p = params(block, seed=5, fault_1_sensor=sensor, fault_1_kind=kind, fault_1_size=size,
               fault_1_t_on=T_ON, fault_1_t_off=T_OFF, **extra)
    faulty, active, _ = run(block, p, N, u)
    window = (np.arange(N) >= 105) & (np.arange(N) < 209)
    return clean, faulty, active, times, window


@pytest.mark.parametrize("kind", [BIAS, DRIFT, STUCK, GAIN])
def test_fault_formula_inside_window_nothing_outside(block, kind):
    size, c = 0.37, 3
    clean, faulty, active, times, window = _faulty_and_clean(block, kind, size)
    x = clean[window, c]
    expect = {BIAS: x + size,
              DRIFT: x + size * (times[window] - T_ON),
              STUCK: np.full(x.shape, x[0]),
              GAIN: x * (1 + size)}[kind]
    np.testing.assert_array_equal(faulty[window, c], expect)
    np.testing.assert_array_equal(faulty[~window, c], clean[~window, c])
    others = [k for k in range(6) if k != c]
    np.testing.assert_array_equal(faulty[:, others], clean[:, others])
    np.testing.assert_array_equal(active[:, c], window)
    assert not active[:, others].any()


def test_fault_active_matches_schedule_of_several_slots(block):
    p = params(block, fault_1_sensor=2, fault_1_t_on=0.0, fault_1_t_off=1.05,
               fault_2_sensor=4, fault_2_t_on=2.09, fault_2_t_off=3.14,
               fault_3_sensor=6, fault_3_t_on=4.19, fault_3_t_off=5.23)
    _, active, _ = run(block, p, 628)
    k = np.arange(628)
    expect = np.zeros((628, 6), bool)
    expect[:, 1] = k < 105
    expect[:, 3] = (k >= 209) & (k < 314)
    expect[:, 5] = (k >= 419) & (k < 523)
    np.testing.assert_array_equal(active.astype(bool), expect)


def test_slots_on_one_channel_apply_in_order(block):
    u = true_signals(50, seed=1)
    base = dict(seed=2, fault_1_sensor=5, fault_2_sensor=5, fault_1_t_on=0.1, fault_2_t_on=0.2)
    clean, _, _ = run(block, params(block, seed=2), 50, u)
    z, _, _ = run(block, params(block, fault_1_kind=BIAS, fault_1_size=0.5,
                                fault_2_kind=GAIN, fault_2_size=1.0, **base), 50, u)
    x = clean[:, 4]
    np.testing.assert_array_equal(z[10:20, 4], x[10:20] + 0.5)
    np.testing.assert_array_equal(z[20:, 4], (x[20:] + 0.5) * 2.0)


def test_unused_slot_has_no_effect(block):
    clean, _, _ = run(block, params(block), 20)
    z, active, _ = run(block, params(block, fault_1_kind=GAIN, fault_1_size=5.0), 20)
    np.testing.assert_array_equal(z, clean)
    assert not active.any()


# ---------------------------------------------------------------- initialization checks
def _violations(block, p):
    msgs = []
    for check in block.checks:
        v = np.array(check.function(p)).ravel()
        if v[0] > 0:
            msgs.append(check.message % tuple(v[1:1 + check.message.count("%g")]))
    return msgs


def test_defaults_pass_checks(block):
    assert _violations(block, params(block)) == []


@pytest.mark.parametrize("overrides, message", [
    ({"seed": -1}, r"sensors: seed=-1 must be an integer in 0\.\.2147483647"),
    ({"fault_2_sensor": 7}, r"sensors: fault\[2\]\.sensor=7 must be 0 \(unused\) or a channel 1\.\.6"),
    ({"fault_3_sensor": 1, "fault_3_kind": 5}, r"sensors: fault\[3\]\.kind=5 must be 1 \(bias\)"),
    ({"sigma_4": -0.1}, r"sensors: sigma\[4\]=-0\.1 must be >= 0"),
    ({"Ts": 0.0}, r"sensors: Ts=0 s must be positive"),
])
def test_checks_name_the_parameter(block, overrides, message):
    msgs = _violations(block, params(block, **overrides))
    assert len(msgs) == 1
    assert re.match(message, msgs[0]), msgs


def test_window_edges_tolerate_rounding_of_sample_times(block):
    p = params(block, fault_1_sensor=1, fault_1_t_on=0.3, fault_1_t_off=0.6)
    z0 = np.array(block.initial(0.0, [], np.zeros(22), np.zeros(6), p)[1]).ravel()

    def active_at(t):
        return float(np.array(block.update(t, [], z0, np.zeros(6), p)).ravel()[6])

    assert active_at(0.3 - 1e-12) == 1.0      # 30 * 0.01 rounding below t_on
    assert active_at(0.3 - 1e-6) == 0.0
    assert active_at(0.6 - 1e-12) == 0.0      # t_off excluded even if rounded below
    assert active_at(0.6 - 1e-6) == 1.0


# ---------------------------------------------------------------- the FMU
def _fmu_run(path, values, inputs, step=TS):
    """Drive sensors.fmu: at each t_k set the true inputs, read z and fault_active, step."""
    from fmi_harness import harness
    n = len(inputs)
    with harness(path) as h:
        h.setup(**{k.replace(".", "__"): v for k, v in values.items()})
        zvr = [h.vr[f"z[{i}]"] for i in range(1, 7)]
        avr = [h.vr[f"fault_active[{i}]"] for i in range(1, 7)]
        uvr = [h.vr[name] for name in sensors.CHANNELS]
        z, a = np.empty((n, 6)), np.empty((n, 6), bool)
        per_sample = int(round(TS / step))
        for k in range(n):
            h.fmu.setReal(uvr, list(inputs[k]))
            z[k] = h.fmu.getReal(zvr)
            a[k] = h.fmu.getBoolean(avr)
            for j in range(per_sample):       # integer time steps, as the master counts them
                h.fmu.doStep((k * per_sample + j) * step, step)
    return z, a


FMU_FAULTS = {"seed": 3, "fault[1].sensor": 2, "fault[1].kind": BIAS, "fault[1].size": 0.25,
              "fault[1].t_on": 0.5, "fault[1].t_off": 1.0,
              "fault[2].sensor": 5, "fault[2].kind": STUCK, "fault[2].t_on": 1.5,
              "fault[3].sensor": 4, "fault[3].kind": GAIN, "fault[3].size": -0.3, "fault[3].t_on": 0.2,
              "fault[3].t_off": 2.0}
DRIFT_FAULT = {"seed": 3, "fault[1].sensor": 4, "fault[1].kind": DRIFT, "fault[1].size": -0.3,
               "fault[1].t_on": 0.2, "fault[1].t_off": 2.0}


def _compare_with_casadi(block, path, values, step):
    u = true_signals(250, seed=4)
    p = np.array(block.default_vector("p"))
    for name, value in values.items():
        p[block.index("p", name)] = value
    z_ref, a_ref, _ = run(block, p, 250, u)
    z, a = _fmu_run(path, values, u, step)
    np.testing.assert_array_equal(a, a_ref.astype(bool))
    return z, z_ref, a


@pytest.mark.parametrize("step", [TS, TS / 10])
def test_fmu_equals_casadi_bit_for_bit(block, build_block, step):
    z, z_ref, a = _compare_with_casadi(block, build_block("sensors"), FMU_FAULTS, step)
    assert z.tobytes() == z_ref.tobytes()          # noise identical to the last bit
    assert a[:, 1].any() and a[:, 3].any() and a[:, 4].any()


def test_fmu_drift_uses_the_sample_instant(block, build_block):
    z, z_ref, _ = _compare_with_casadi(block, build_block("sensors"), DRIFT_FAULT, TS)
    np.testing.assert_allclose(z, z_ref, rtol=0, atol=1e-15)   # always within rounding
    assert z.tobytes() == z_ref.tobytes()


def test_fmu_same_seed_same_bytes(build_block):
    path = build_block("sensors")
    u = np.zeros((100, 6))
    a, _ = _fmu_run(path, {"seed": 11}, u)
    b, _ = _fmu_run(path, {"seed": 11}, u)
    c, _ = _fmu_run(path, {"seed": 12}, u)
    assert a.tobytes() == b.tobytes() and not np.any(a == c)


def test_fmu_refuses_a_bad_fault_kind(build_block):
    from fmi_harness import harness
    with harness(build_block("sensors")) as h:
        h.fmu.setupExperiment(startTime=0.0)
        h.fmu.enterInitializationMode()
        h.set(**{"fault[2]__sensor": 3, "fault[2]__kind": 9})
        msg = h.expect_error(h.fmu.exitInitializationMode)
    assert "fault[2].kind=9 must be 1 (bias), 2 (drift), 3 (stuck) or 4 (gain)" in msg


def test_libcosim_gives_the_same_noise_bits(block, build_block):
    from fmi_harness import harness
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    path = build_block("sensors")
    with harness(path) as h:
        vr, zvr = h.vr, [h.vr[f"z[{i}]"] for i in range(1, 7)]
    ref, _, _ = run(block, params(block, seed=42, fault_1_sensor=3, fault_1_size=0.1), 51)
    for n in (7, 50):       # libcosim's time wobbles at the last bit: the samples must not
        execution = CosimExecution.from_step_size(step_size=int(TS * 1e9))
        index = execution.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name="sensors"))
        execution.integer_initial_value(index, vr["seed"], 42)
        execution.integer_initial_value(index, vr["fault[1].sensor"], 3)
        execution.real_initial_value(index, vr["fault[1].size"], 0.1)
        observer = CosimObserver.create_last_value()
        execution.add_observer(observer)
        execution.step(n)
        got = np.array(observer.last_real_values(index, zvr))
        assert got.tobytes() == ref[n].tobytes(), f"after {n} steps"


def test_fmu_fault_parameters_are_tunable_during_a_run(block, build_block):
    from fmi_harness import harness
    u = true_signals(60, seed=6)
    ref, ref_active, _ = run(block, params(block, seed=9, fault_1_sensor=2, fault_1_size=0.3,
                                           fault_1_t_on=0.2), 60, u)
    with harness(build_block("sensors")) as h:
        h.setup(seed=9)
        zvr = [h.vr[f"z[{i}]"] for i in range(1, 7)]
        uvr = [h.vr[name] for name in sensors.CHANNELS]
        z, active = np.empty((60, 6)), np.empty((60, 6), bool)
        for k in range(60):
            if k == 20:                                  # switched on by the master at t = 0.2 s
                h.set(**{"fault[1]__sensor": 2, "fault[1]__size": 0.3})
            h.fmu.setReal(uvr, list(u[k]))
            z[k] = h.fmu.getReal(zvr)
            active[k] = h.fmu.getBoolean([h.vr[f"fault_active[{i}]"] for i in range(1, 7)])
            h.fmu.doStep(k * TS, TS)
    assert z.tobytes() == ref.tobytes()
    np.testing.assert_array_equal(active, ref_active.astype(bool))
    assert all(v.tunable for v in block.parameters if v.name.startswith("fault["))
