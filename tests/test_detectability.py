"""Tests of the detectability floor (models.detectability) against cases with known answers."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from models import arm
from models.detectability import DriftFloor, Floor, bias_floor, drift_floor

SIGMA = np.array([1e-3, 1e-3, 5e-3, 5e-3, 5e-2, 5e-2])
TS = 0.01


def trajectory(n=300):
    """A smooth joint trajectory and the torque that drives it (no disturbance)."""
    t = np.arange(n) * TS
    q = np.column_stack([0.5 * np.sin(t), 1.0 + 0.3 * np.cos(0.7 * t)])
    dq = np.column_stack([0.5 * np.cos(t), -0.21 * np.sin(0.7 * t)])
    ddq = np.column_stack([-0.5 * np.sin(t), -0.147 * np.cos(0.7 * t)])
    model = [arm.NOMINAL[k] for k in ("m1", "m2", "l1", "l2", "g")]
    tau = np.array([np.array(arm.inverse_dynamics(q[k], dq[k], ddq[k], *model)).ravel() for k in range(n)])
    return t, np.hstack([q, dq, ddq]), tau


def test_a_perfectly_predicted_channel_has_the_averaging_floor():
    # with (almost) no process noise and a long fault-free past the data pin the true signal, so
    # the bias estimate is the mean of `window` residuals of the channel alone: sd = sigma / sqrt(window)
    t, x, tau = trajectory(1000)
    f = bias_floor(t, x, tau, SIGMA, window=5, sigma_jerk=1e-6, sigma_d=1e-9, start=9.0, step=20)
    factor = stats.norm.ppf(1 - 1e-3 / 12) + stats.norm.ppf(0.9)
    assert f.factor == pytest.approx(factor)
    averaging = factor / np.sqrt(5)
    np.testing.assert_allclose(f.bias_noise[2:], averaging, rtol=0.005)
    # the angles are pinned a little less well (the unknown disturbance trades against gravity)
    assert np.all(f.bias_noise[:2] >= averaging) and np.all(f.bias_noise[:2] < 1.05 * averaging)
    np.testing.assert_allclose(f.bias, f.bias_noise * SIGMA, rtol=1e-12)


def test_a_longer_window_and_a_better_model_lower_the_floor():
    t, x, tau = trajectory()
    base = bias_floor(t, x, tau, SIGMA)
    longer = bias_floor(t, x, tau, SIGMA, window=20)
    assert np.all(longer.bias_noise < base.bias_noise)
    loose = bias_floor(t, x, tau, SIGMA, sigma_tau=5.0, sigma_jerk=1e4)
    assert np.all(loose.bias_noise >= base.bias_noise - 1e-9)
    # without the torque balance and the kinematics the accelerations are seen by nothing else
    assert np.all(loose.bias_noise[4:] > 2 * base.bias_noise[4:])
    assert np.all(base.low <= base.bias_noise) and np.all(base.bias_noise <= base.high)


def test_onsets_settings_and_round_trip():
    t, x, tau = trajectory()
    f = bias_floor(t, x, tau, SIGMA, start=0.5, step=50, window=5)
    assert f.onsets[0] >= 0.5 and np.all(np.diff(f.onsets) == pytest.approx(0.5))
    assert f.sd.shape == (len(f.onsets), 6)
    assert f.sigma_jerk > 0 and f.ts == pytest.approx(TS)
    g = Floor.from_dict(f.to_dict())
    np.testing.assert_array_equal(g.bias, f.bias)
    assert g.window == 5


def ramp_delay(rate, factor, ts=TS):
    """The white-noise answer: the first m with rate >= factor / sqrt(sum_{i<=m} (i ts)^2)."""
    m = 1
    while rate < factor / np.sqrt(ts**2 * m * (m + 1) * (2 * m + 1) / 6):
        m += 1
    return m * ts


def test_a_drift_on_a_perfectly_predicted_channel_has_the_ramp_fit_floor():
    # with the signal pinned by the model, the rate estimate is the least-squares slope of the
    # channel's residuals from the onset: var = sigma^2 / sum (i ts)^2
    t, x, tau = trajectory(1000)
    f = drift_floor(t, x, tau, SIGMA, rate=10.0, horizon=1.0, sigma_jerk=1e-6, sigma_d=1e-9, start=8.0,
                    step=20)
    expected = ramp_delay(10.0, f.factor)
    np.testing.assert_allclose(f.delays[:, 2:], expected, atol=TS / 2)
    # the angles are pinned a little less well (at most one sample later)
    assert np.all(f.delays[:, :2] >= expected - TS / 2) and np.all(f.delays[:, :2] <= expected + 1.5 * TS)
    np.testing.assert_allclose(f.size_noise, 10.0 * f.delay)


def test_a_faster_drift_and_a_looser_alpha_are_seen_sooner():
    t, x, tau = trajectory()
    base = drift_floor(t, x, tau, SIGMA, onsets=[0.6, 1.0])
    faster = drift_floor(t, x, tau, SIGMA, rate=40.0, onsets=[0.6, 1.0])
    looser = drift_floor(t, x, tau, SIGMA, alpha=0.05, onsets=[0.6, 1.0])
    assert np.all(faster.delay < base.delay) and np.all(looser.delay <= base.delay)
    np.testing.assert_allclose(base.onsets, [0.6, 1.0])
    assert np.all(base.low <= base.delay) and np.all(base.delay <= base.high)
    # too slow to be seen within the horizon: nan, not a number that looks like a delay
    slow = drift_floor(t, x, tau, SIGMA, rate=1e-3, horizon=0.2, onsets=[1.0])
    assert np.all(np.isnan(slow.delay))
    # a horizon shorter than a sample looks at that sample (a fault of 4 ms still has one)
    brief = drift_floor(t, x, tau, SIGMA, rate=1e4, horizon=0.004, onsets=[1.0])
    assert brief.horizon == 0.004 and np.all(brief.delay == pytest.approx(TS))
    g = DriftFloor.from_dict(base.to_dict())
    np.testing.assert_array_equal(g.delays, base.delays)
    import json
    strict = json.loads(json.dumps(slow.to_dict(), allow_nan=False))      # nan is written as null
    assert strict["delay"] == [None] * 6
    assert np.all(np.isnan(DriftFloor.from_dict(strict).delay))


@pytest.mark.parametrize("kwargs, message", [
    (dict(rate=0.0), "rate=0.0 must be a positive number of noise stds per second"),
    (dict(rate=float("nan")), "rate=nan must be a positive"),
    (dict(horizon=0.0), r"horizon=0.0 s must be a positive number of seconds"),
    (dict(horizon=float("nan")), r"horizon=nan s must be a positive"),
    (dict(horizon=float("inf")), r"horizon=inf s must be a positive"),
    (dict(onsets=[2.9]), r"no onset leaves 1 s of the 2.99 s lap"),
])
def test_drift_floor_refuses_what_it_cannot_compute(kwargs, message):
    t, x, tau = trajectory()
    with pytest.raises(ValueError, match=message):
        drift_floor(t, x, tau, SIGMA, **kwargs)
