"""Contract tests of the model-based detector (models.fdi_model).

Reference data: a short closed-loop lap simulated by the benchmark harness
(exact computed torque on the true state, plant RK4 at 1 ms, d = [1, 1] N.m
unknown to the detector), sampled at 10 ms; and, for the zero-residual test,
an exactly consistent trajectory (cubic joint angles, torque from the inverse
dynamics) on which the constant-jerk kinematics hold to rounding.
"""
from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from models import arm
from models.fdi_model import (SIGMA_DEFAULT, CalibrationError, analytic_residuals,
                              calibrate_fdi_model, fdi_model_block, run)

SIGMA = np.array(SIGMA_DEFAULT)
MODEL = [arm.NOMINAL[k] for k in ("m1", "m2", "l1", "l2", "g")]
N = 320                     # samples in the short lap (3.2 s)
ON, OFF = 230, 290          # bias window of the isolation tests (after the ~2 s the
#                             position observers need to pin their angle from the dynamics)


def _harness():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "eval_fdi_model.py"
    spec = importlib.util.spec_from_file_location("eval_fdi_model", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def block():
    return fdi_model_block()


@pytest.fixture(scope="module")
def harness():
    return _harness()


@pytest.fixture(scope="module")
def lap(harness):
    return harness.simulate_lap(n_samples=N)


def consistent_data(n=100, Ts=0.01, d=(0.0, 0.0), cubic=True):
    """Polynomial joint angles (cubic or quadratic), exact velocities and accelerations,
    torque = inverse dynamics - d."""
    t = np.arange(n) * Ts
    c = np.array([[0.3, 0.8, -0.4, 0.2], [1.2, -0.5, 0.6, -0.3]])      # q_i = sum c_ik t^k
    if not cubic:
        c[:, 3] = 0
    q = np.stack([c[i, 0] + c[i, 1] * t + c[i, 2] * t**2 + c[i, 3] * t**3 for i in range(2)], 1)
    dq = np.stack([c[i, 1] + 2 * c[i, 2] * t + 3 * c[i, 3] * t**2 for i in range(2)], 1)
    ddq = np.stack([2 * c[i, 2] + 6 * c[i, 3] * t for i in range(2)], 1)
    qs, dqs, a = ca.SX.sym("q", 2), ca.SX.sym("dq", 2), ca.SX.sym("a", 2)
    inv = ca.Function("inv", [qs, dqs, a], [arm.inverse_dynamics(qs, dqs, a, *MODEL)])
    tau = np.array([np.array(inv(q[k], dq[k], ddq[k])).ravel() for k in range(n)]) - np.asarray(d)
    return np.hstack([q, dq, ddq]), tau


# ---------------------------------------------------------------- residuals
def test_analytic_residuals_vanish_on_consistent_data():
    z, tau = consistent_data()
    r = analytic_residuals()
    res = np.array([np.array(r(z[k - 1], z[k], tau[k], [0, 0], 0.01, MODEL)).ravel()
                    for k in range(1, len(z))])
    np.testing.assert_allclose(res, 0, atol=1e-12)


def test_observer_residuals_vanish_on_consistent_data(block):
    """Constant accelerations: the observers' mean prediction is exact, innovations vanish."""
    z, tau = consistent_data(cubic=False)
    res = run(block, z[None], tau[None])
    np.testing.assert_allclose(res["DF"], 0, atol=1e-16)
    assert not res["alarm"].any()
    np.testing.assert_array_equal(res["zhat"][0], z)


def test_observer_residuals_are_tiny_on_the_noise_free_plant(block, lap):
    """RK4 plant, trigonometric path, unknown d = [1, 1]: residuals below the noise.

    Not zero: the start transient violates the constant-jerk prior and leaves the
    observers without a position channel a small offset (their position is only
    weakly observable through gravity, with d unknown).
    """
    z = np.hstack([lap["q"], lap["dq"], lap["ddq"]])
    res = run(block, z[None], lap["tau"][None])
    DF = res["DF"][0, 20:]
    assert DF.max() < 1                              # |residual| < one noise std
    assert np.median(DF) < 0.05                     # typically < 0.2 noise std
    assert not res["alarm"].any()


# ---------------------------------------------------------------- detection and isolation
def _noisy(lap, harness, seed, faults=()):
    return harness.measure(lap, np.random.default_rng(seed), faults=faults)


@pytest.fixture(scope="module")
def biased(block, lap, harness):
    """One run per channel with a 10-sigma bias on it in samples [ON, OFF)."""
    Z = np.stack([_noisy(lap, harness, 100 + c, [(c, 10 * SIGMA[c], ON, OFF)])[0] for c in range(6)])
    return Z, run(block, Z, lap["tau"])


@pytest.mark.parametrize("channel", range(6))
def test_each_channel_bias_is_detected_and_isolated(biased, channel):
    _, res = biased
    alarm, sensor = res["alarm"][channel, ON:OFF], res["sensor"][channel, ON:OFF]
    assert alarm.all(), f"channel {channel + 1}: missed samples {np.flatnonzero(~alarm) + ON}"
    assert (sensor == channel + 1).all()


@pytest.mark.parametrize("channel", range(6))
def test_accommodation_replaces_only_the_isolated_channel(biased, lap, channel):
    Z, res = biased
    zhat, z = res["zhat"][channel], Z[channel]
    others = [c for c in range(6) if c != channel]
    np.testing.assert_array_equal(zhat[ON:OFF, others], z[ON:OFF, others])
    truth = np.hstack([lap["q"], lap["dq"], lap["ddq"]])[ON:OFF, channel]
    # the estimate is back near the truth (the bias was 10 noise stds)
    assert np.abs(zhat[ON:OFF, channel] - truth).max() < 4 * SIGMA[channel]


def test_zhat_equals_z_without_alarm(biased):
    Z, res = biased
    quiet = ~res["alarm"]
    assert quiet.sum() > 500
    np.testing.assert_array_equal(res["zhat"][quiet], Z[quiet])
    assert (res["sensor"][quiet] == 0).all()


def test_no_alarm_under_unknown_constant_disturbance(block, harness):
    """d = [3, -2] N.m unknown to the detector, no fault: no alarm, noise-free or noisy."""
    lap = harness.simulate_lap(n_samples=N, d=(3.0, -2.0))
    z = np.hstack([lap["q"], lap["dq"], lap["ddq"]])
    Z = np.stack([z] + [_noisy(lap, harness, s)[0] for s in range(4)])
    res = run(block, Z, lap["tau"])
    assert not res["alarm"][0].any()
    assert res["DF"][0, 20:].max() < 1
    assert res["alarm"][1:].sum() <= 2          # nominal 2e-4 x 1280 samples


def test_closed_loop_on_zhat_keeps_tracking_through_a_fault(block, harness):
    """fdi_closed_loop in numpy: the controller fed zhat steps its torque at every sample
    (the detector's torque roughness estimate must absorb that); a 0.25 rad bias on q2
    from the start is isolated and accommodated, no false alarm, tracking kept."""
    truth, res, err, active = harness.simulate_closed_loop(
        block, faults=[(1, 0.25, 0, 105)], seed=3, n_samples=N)
    assert len(err) == N * 10                                 # ran to the end
    faulty = active[0].any(axis=1)
    alarm, sensor = res["alarm"][0], res["sensor"][0]
    assert alarm[20:105].all() and (sensor[alarm & faulty] == 2).all()
    assert not alarm[~faulty].any()
    assert np.degrees(np.abs(err[500:])).max() < 1.0          # deg, after the start transient


def test_limits_follow_alpha(block, lap):
    res = run(block, np.hstack([lap["q"], lap["dq"], lap["ddq"]])[None, :3], lap["tau"][None, :3],
              {"alpha": 1e-2})
    assert res["T_limit"] == pytest.approx(9.8846, abs=1e-3)      # chi2(1) quantile at 0.01/6
    assert res["Q_limit"] == pytest.approx(16.812, rel=0.01)      # chi2(6) at 0.01 (approximate)


# ---------------------------------------------------------------- block contract
def test_same_outputs_as_fdi_pca(block):
    from models.fdi_pca import fdi_pca_block
    assert [v.name for v in block.outputs] == [v.name for v in fdi_pca_block().outputs]
    assert [v.type for v in block.outputs] == [v.type for v in fdi_pca_block().outputs]
    assert block.sample_period == "Ts"
    assert [v.name for v in block.inputs] == [f"z[{i}]" for i in range(1, 7)] + ["tau[1]", "tau[2]"]


def _failed_checks(block, **params):
    from models.fdi_model import parameter_vector
    p = parameter_vector(block, params)
    out = []
    for check in block.checks:
        v = np.array(check.function(p)).ravel()
        if v[0] > 0:
            out.append(check.message % tuple(v[1:]))
    return out


def test_defaults_pass_the_initialization_checks(block):
    assert _failed_checks(block) == []


@pytest.mark.parametrize("params, message", [
    ({"alpha": 0.0}, r"alpha=0 must lie in \[1e-15, 0.5\)"),
    ({"sigma[3]": 0.0}, r"sigma\[3\]=0 must be positive"),
    ({"Ts": -0.01}, r"Ts=-0.01 s must be positive"),
    ({"lambda": 1.5}, r"lambda=1.5 must lie in \(0, 1\]"),
])
def test_initialization_checks_name_the_parameter(block, params, message):
    failed = _failed_checks(block, **params)
    assert len(failed) == 1
    assert re.search(message, failed[0]) and failed[0].startswith("fdi_model: ")


def test_every_unit_is_si(block):
    from fmu.units import base_exponents
    for v in block.parameters + block.inputs + block.outputs + block.discrete_states:
        base_exponents(v.unit)


# ---------------------------------------------------------------- calibration
def test_calibration_gives_unit_scales_near_one(lap, harness):
    Z = [_noisy(lap, harness, 200 + s)[0] for s in range(3)]
    cal = calibrate_fdi_model(harness.records_from(lap, Z))
    assert sorted(cal) == [f"scale[{j}]" for j in range(1, 7)]
    assert all(0.5 < v < 1.5 for v in cal.values())


def test_calibration_refuses_missing_columns(lap, harness):
    rec = harness.records_from(lap, [_noisy(lap, harness, 1)[0]])[0]
    del rec["controller.tau[2]"]
    with pytest.raises(CalibrationError, match=r"record 0 has no column 'controller.tau\[2\]'"):
        calibrate_fdi_model([rec])
    with pytest.raises(CalibrationError, match="no records given"):
        calibrate_fdi_model([])


def test_calibration_subsamples_and_refuses_short_records(lap, harness):
    rec = harness.records_from(lap, [_noisy(lap, harness, 1)[0]])[0]
    short = {k: v[:5] for k, v in rec.items()}
    with pytest.raises(CalibrationError, match="record 0 has 5 samples, needs more than"):
        calibrate_fdi_model([short])
