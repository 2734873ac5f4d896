"""Contract tests of the model-based detector (models.fdi_model).

Reference data: a short closed-loop lap simulated by the benchmark harness
(the nn scenario's adaptive controller on the true state, plant RK4 at 1 ms,
d = [1, 1] N.m unknown to the detector), sampled at 10 ms; and, for the
zero-residual test, an exactly consistent trajectory (polynomial joint
angles, torque from the inverse dynamics) on which the constant-jerk
kinematics hold to rounding.
"""
from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.stats import binom

from models import arm
from models.channels import SIGMA_DEFAULT
from models.fdi_model import (CalibrationError, _adopt_from_derivative, _clearly_cleanest, _derivative_stepped,
                              _isolate, _overfull, _sources, analytic_residuals,
                              calibrate_fdi_model, fdi_model_block, parameter_vector, run)

SIGMA = np.array(SIGMA_DEFAULT)
MODEL = [arm.NOMINAL[k] for k in ("m1", "m2", "l1", "l2", "g")]
N = 320                     # samples in the short lap (3.2 s)
ON, OFF = 150, 230          # fault window of the isolation tests (after the start-up)
RECOVERY = 20               # samples (200 ms) within which an alarm must end after a fault


def _harness():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "eval_fdi_model.py"
    spec = importlib.util.spec_from_file_location("eval_fdi_model", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("eval_fdi_model", module)     # (its dataclasses look themselves up)
    spec.loader.exec_module(module)
    return sys.modules["eval_fdi_model"]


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


def _noisy(lap, harness, seed, faults=()):
    return harness.measure(lap, np.random.default_rng(seed), faults=faults)


def _only(channel):
    """The faulty set holding ``channel`` alone."""
    expected = np.zeros(6, bool)
    expected[channel] = True
    return expected


def _tracking_rms(err):
    """RMS tracking error after 1 s (deg) of a closed-loop run; inf if it diverged."""
    return float(np.degrees(np.sqrt(np.mean(err[1000:] ** 2)))) if len(err) == N * 10 else np.inf


@pytest.fixture(scope="module")
def free_rms(block, harness):
    """The fault-free numpy closed loop's tracking RMS after 1 s (seed 3)."""
    return _tracking_rms(harness.simulate_closed_loop(block, seed=3, n_samples=N)[2])


#: the torque arrives at the same instant as the measurements: the lag is known to be 0
NO_LAG = {"delay0": 0.0, "delay_std0": 1e-9, "sigma_delay": 0.0}


# ---------------------------------------------------------------- residuals
def test_analytic_residuals_vanish_on_consistent_data():
    z, tau = consistent_data()
    r = analytic_residuals()
    res = np.array([np.array(r(z[k - 1], z[k], tau[k], [0, 0], 0.01, MODEL)).ravel()
                    for k in range(1, len(z))])
    np.testing.assert_allclose(res, 0, atol=1e-12)


def test_observer_residuals_vanish_on_consistent_data(block):
    """Constant accelerations, torque lag known: the observers' mean prediction is exact.
    (Noise-free constant accelerations repeat their readings exactly, which is what a
    stuck sensor does: the frozen-reading rule is off here, as for any noise-free data.)"""
    z, tau = consistent_data(cubic=False)
    res = run(block, z[None], tau[None], {**NO_LAG, "n_frozen": 0})
    np.testing.assert_allclose(res["DF"], 0, atol=1e-16)
    assert not res["alarm"].any()
    np.testing.assert_array_equal(res["zhat"][0], z)


def test_observer_residuals_are_tiny_on_the_noise_free_plant(block, lap):
    """RK4 plant, trigonometric path, unknown d = [1, 1], unknown torque lag: no residual
    reaches one noise std after the start (the lag and d are estimated, not alarmed)."""
    z = np.hstack([lap["q"], lap["dq"], lap["ddq"]])
    res = run(block, z[None], lap["tau"][None])
    DF = res["DF"][0, 20:]
    assert DF.max() < 1
    assert np.median(DF) < 0.05
    assert not res["alarm"].any()


# ---------------------------------------------------------------- detection and isolation
@pytest.fixture(scope="module")
def biased(block, lap, harness):
    """One run per channel with a 10-sigma bias on it in samples [ON, OFF)."""
    Z = np.stack([_noisy(lap, harness, 100 + c, [(c, 10 * SIGMA[c], ON, OFF)])[0] for c in range(6)])
    return Z, run(block, Z, lap["tau"])


@pytest.mark.parametrize("channel", range(6))
def test_each_channel_bias_is_detected_and_isolated(biased, channel):
    _, res = biased
    alarm, faulty = res["alarm"][channel, ON:OFF], res["faulty"][channel, ON:OFF]
    assert alarm.all(), f"channel {channel + 1}: missed samples {np.flatnonzero(~alarm) + ON}"
    assert (res["sensor"][channel, ON:OFF] == channel + 1).all()
    assert (faulty == _only(channel)).all(), "the faulty set must be exactly the faulty channel"


@pytest.mark.parametrize("channel", range(6))
def test_a_fault_that_clears_leaves_no_alarm_200_ms_later(biased, channel):
    """Latching: after t_off the alarm ends within RECOVERY samples and nothing is excluded."""
    _, res = biased
    after = slice(OFF + RECOVERY, N)
    assert not res["alarm"][channel, after].any(), \
        f"channel {channel + 1}: alarms at {np.flatnonzero(res['alarm'][channel, after]) + OFF + RECOVERY}"
    assert not res["faulty"][channel, after].any()


def _no_latched_alarm(alarm):
    """After the recovery window: no run of 3 alarmed samples (a sustained alarm) and no
    more isolated ones than a 0.1 % false-alarm rate allows."""
    runs = np.convolve(alarm.astype(int), np.ones(3, int), "valid")
    return runs.max(initial=0) < 3 and alarm.sum() <= _false_alarm_bound(alarm.size)


@pytest.mark.parametrize("channel, size, seeds", [(2, 4.0, 3), (3, 4.0, 3), (4, 4.0, 3),
                                                  pytest.param(5, 4.0, 16, marks=pytest.mark.xfail(
                                                      strict=True, reason="known limit, see the module "
                                                      "docstring: an undetected 4-sigma bias on q2'' is "
                                                      "integrated by the observer without q2' into a "
                                                      "velocity error, q2' is excluded and the error "
                                                      "spreads (seed 303 of these 16; 7 before an "
                                                      "acceleration named on the others' evidence "
                                                      "stayed in the set)"))])
def test_a_near_threshold_velocity_or_acceleration_fault_does_not_latch(block, lap, harness,
                                                                        channel, size, seeds):
    """The issue's case: a 3-5 noise-std bias on a velocity or acceleration channel clears;
    200 ms later no alarm is sustained on any channel. (The q2'' case runs 16 seeds: with
    three its verdict turned on which three.)"""
    Z = np.stack([_noisy(lap, harness, 300 + s, [(channel, size * SIGMA[channel], ON, OFF)])[0]
                  for s in range(seeds)])
    res = run(block, Z, lap["tau"])
    for r in range(Z.shape[0]):
        assert _no_latched_alarm(res["alarm"][r, OFF + RECOVERY:])


@pytest.fixture(scope="module")
def large(block, lap, harness):
    """One run per channel with a 100-sigma bias in [ON, OFF): large enough to be corrected
    (correction_min is 50 noise stds)."""
    Z = np.stack([_noisy(lap, harness, 110 + c, [(c, 100 * SIGMA[c], ON, OFF)])[0] for c in range(6)])
    return Z, run(block, Z, lap["tau"])


@pytest.mark.parametrize("channel", range(6))
def test_accommodation_replaces_only_the_isolated_channel(large, lap, channel):
    Z, res = large
    zhat, z = res["zhat"][channel], Z[channel]
    others = [c for c in range(6) if c != channel]
    np.testing.assert_array_equal(zhat[:, others], z[:, others])
    truth = np.hstack([lap["q"], lap["dq"], lap["ddq"]])[:, channel]
    # after the confirmation and the ramp the estimate is back near the truth
    assert np.abs(zhat[ON + 12:OFF, channel] - truth[ON + 12:OFF]).max() < 4 * SIGMA[channel]
    # and it is dropped with the fault: no correction after the recovery
    np.testing.assert_array_equal(zhat[OFF + RECOVERY:, channel], z[OFF + RECOVERY:, channel])


def test_a_small_fault_is_not_corrected(biased):
    """10 noise stds are below correction_min: zhat stays z (a wrong reconstruction would
    cost more than the fault)."""
    Z, res = biased
    np.testing.assert_array_equal(res["zhat"], Z)


def test_accommodate_false_gives_zhat_equal_to_z_exactly(block, large, lap):
    Z, res = large
    assert (res["zhat"] != Z).any()                    # accommodation did act here ...
    off = run(block, Z, lap["tau"], {"accommodate": 0})
    np.testing.assert_array_equal(off["zhat"], Z)      # ... and is off, bit for bit
    np.testing.assert_array_equal(off["alarm"], res["alarm"])   # detection is unchanged


def test_zhat_equals_z_without_alarm(large):
    Z, res = large
    quiet = ~res["alarm"]
    assert quiet.sum() > 1000
    np.testing.assert_array_equal(res["zhat"][quiet], Z[quiet])
    assert (res["sensor"][quiet] == 0).all() and not res["faulty"][quiet].any()


@pytest.fixture(scope="module")
def spikes(block, lap, harness):
    """z3 with one 4-sigma sample (beyond the limit, below alarm_now), two 5-sigma samples, and
    one 20-sigma sample, at ON, reported at once (n_alarm 1), by default, and by count alone
    (alarm_now out of reach); with the detection's own state ``alarm`` beside the outputs."""
    c = 2
    cases = [[(c, 4 * SIGMA[c], ON, ON + 1)], [(c, 5 * SIGMA[c], ON, ON + 2)], [(c, 20 * SIGMA[c], ON, ON + 1)]]
    Z = np.stack([_noisy(lap, harness, 7, faults)[0] for faults in cases])
    settings = {"at once": {"n_alarm": 1}, "default": {}, "by count": {"alarm_now": 1e3}}
    return {name: run(block, Z, lap["tau"], params, states=["alarm"]) for name, params in settings.items()}


def test_a_lone_sample_beyond_the_limit_is_detected_but_not_reported(spikes):
    """n_alarm = 2 (the default): one sample beyond T_limit is the residuals' tail far more often
    than a fault (on fault-free laps most alarms were such lone samples); with n_alarm = 1 the
    same sample is reported."""
    once, default = spikes["at once"], spikes["default"]
    assert once["T_limit"] < once["T"][0, ON] < 2 * once["T_limit"]    # (below alarm_now)
    assert once["alarm"][0, ON] and once["sensor"][0, ON] == 3
    assert default["states"]["alarm"][0, ON] == 1                 # detected ...
    assert not default["alarm"][0].any() and not default["faulty"][0].any()   # ... never reported
    assert (default["sensor"][0] == 0).all()


def test_a_detection_lasting_n_alarm_samples_is_reported_from_its_last(spikes):
    res = spikes["by count"]
    assert res["states"]["alarm"][1, ON:ON + 2].all()
    assert not res["alarm"][1, ON] and res["alarm"][1, ON + 1]
    assert res["faulty"][1, ON + 1].tolist() == _only(2).tolist() and res["sensor"][1, ON + 1] == 3


def test_a_sample_far_beyond_the_limit_is_reported_at_once(spikes):
    res = spikes["default"]
    assert res["T"][2, ON] > 2 * res["T_limit"] and res["alarm"][2, ON] and res["sensor"][2, ON] == 3


def test_the_outputs_report_exactly_the_detection_with_n_alarm_1(spikes):
    once, default = spikes["at once"], spikes["default"]
    np.testing.assert_array_equal(once["alarm"], once["states"]["alarm"] > 0.5)
    assert not (default["alarm"] & ~(default["states"]["alarm"] > 0.5)).any()   # (a subset of it)


@pytest.fixture(scope="module", params=[(1, 3), (0, 4), (2, 5)], ids=lambda p: f"z{p[0] + 1}+z{p[1] + 1}")
def two_faults(request, block, lap, harness):
    pair = request.param
    faults = [(c, 10 * SIGMA[c], ON, OFF) for c in pair]
    Z = np.stack([_noisy(lap, harness, 400 + s, faults)[0] for s in range(10)])
    return pair, run(block, Z, lap["tau"])


def test_two_simultaneous_faults_are_both_flagged(two_faults):
    """faulty[k] marks both channels of a synthetic two-fault case (and no other)."""
    pair, res = two_faults
    settled = res["faulty"][:, ON + 10:OFF]
    assert settled[:, :, list(pair)].all(axis=2).mean() >= 0.9       # the target
    others = [c for c in range(6) if c not in pair]
    assert settled[:, :, others].any(axis=2).mean() <= 0.01


def test_two_faults_that_clear_leave_no_alarm_200_ms_later(two_faults):
    pair, res = two_faults
    for r in range(res["alarm"].shape[0]):
        assert _no_latched_alarm(res["alarm"][r, OFF + RECOVERY:])


#: an angle and its velocity biased at once (10 sigma, 1.5 s from 2.5 s on the 6 s lap): the angle's
#: estimate is then the integral of the velocity's, which wanders
ANGLE_AND_VELOCITY = ((0, 2), (1, 3))


@pytest.fixture(scope="module")
def angle_and_velocity(block, harness):
    lap = harness.simulate_lap(n_samples=DRIFT_N)
    Z, keys = [], []
    for pair in ANGLE_AND_VELOCITY:
        for seed in range(920, 928):
            Z.append(_noisy(lap, harness, seed, [(c, 10 * SIGMA[c], 250, 400) for c in pair])[0])
            keys.append((pair, seed))
    return keys, run(block, np.stack(Z), lap["tau"])


def test_an_angle_whose_velocity_is_out_too_stays_in_the_set_until_its_fault_ends(angle_and_velocity):
    """With its velocity out as well, an angle's residual fades as the estimate wanders toward the
    biased reading; the angle used to leave the set mid-fault, be learnt, and have its fault's
    end named as a new fault until max_exclusion (5 of the 8 q2 + q2' runs here)."""
    keys, res = angle_and_velocity
    for i, (pair, seed) in enumerate(keys):
        both = res["faulty"][i, 260:400][:, list(pair)].all(axis=1).mean()
        assert both >= 0.9, f"z{pair[0] + 1}+z{pair[1] + 1}, seed {seed}: both flagged on {both:.0%}"
        assert _no_latched_alarm(res["alarm"][i, 400 + RECOVERY:]), f"z{pair[0] + 1}+z{pair[1] + 1}, seed {seed}"


#: slow drifts on a velocity channel (channel, rate in noise stds per second, window in
#: samples) on a longer lap; the cases whose alarm still outlasts the fault are marked
DRIFT_N = 600
VELOCITY_DRIFTS = [(c, rate, window) for c in (2, 3) for rate in (5.0, 10.0)
                   for window in ((100, 250), (300, 450))]
#: (a 5 sd/s drift on q1' from 100 in seed 906 and on q2' from 300 in seeds 900-902 latched
#: too until an observer was handed to the others only for a channel alone in the set)
DRIFT_LATCHES = {(2, 10.0, (100, 250)): "seed 900"}


@pytest.fixture(scope="module")
def velocity_drifts(block, harness):
    """Eight seeds of every case of VELOCITY_DRIFTS, run at once."""
    lap = harness.simulate_lap(n_samples=DRIFT_N)
    t = np.arange(DRIFT_N) * harness.TS
    Z = []
    for c, rate, (on, off) in VELOCITY_DRIFTS:
        for seed in range(900, 908):
            z = _noisy(lap, harness, seed)[0]
            z[on:off, c] += rate * SIGMA[c] * (t[on:off] - t[on])
            Z.append(z)
    res = run(block, np.stack(Z), lap["tau"])
    return {case: {k: res[k][8 * i:8 * i + 8] for k in ("alarm", "faulty")}
            for i, case in enumerate(VELOCITY_DRIFTS)}


@pytest.mark.parametrize("case", VELOCITY_DRIFTS, ids=lambda c: f"z{c[0] + 1}-{c[1]:g}sd/s-{c[2][0]}")
def test_a_velocity_drift_is_not_blamed_on_its_angle(velocity_drifts, case):
    """The observer without the angle integrates a drifting velocity into its angle, which
    then looks faulty first; once the velocity is in the set too, the angle is tested again
    against the observer that never used the velocity. Before that rule healthy channels
    were named in 49-61 % of the alarmed samples in 3 of these 8 cases; with it in 0-38 %.
    The bound says the angle is no longer kept for the whole fault, not the issue's 95 %
    isolation, which slow drifts still miss (docs/NOTES.md)."""
    c, _, (on, off) = case
    faulty = velocity_drifts[case]["faulty"][:, on:off]
    alarmed = faulty.any(axis=2)
    healthy = np.delete(faulty, c, axis=2).any(axis=2)
    assert alarmed.mean() > 0.5
    assert healthy[alarmed].mean() < 0.5


@pytest.mark.parametrize("case", VELOCITY_DRIFTS, ids=lambda c: f"z{c[0] + 1}-{c[1]:g}sd/s-{c[2][0]}")
def test_a_velocity_drift_that_ends_leaves_no_alarm_200_ms_later(velocity_drifts, case, request):
    """The issue's latching contract on slow velocity drifts. With the angle no longer kept
    in the set for the whole fault, 6 of 8 seeds of a 5 sd/s drift on q2' from sample 100
    no longer keep an alarm for 0.3-0.5 s after it; in the cases marked, one to three seeds
    still do (the angle's exclusion outlives the drift)."""
    if case in DRIFT_LATCHES:
        request.applymarker(pytest.mark.xfail(strict=True, reason=(
            "known limit (docs/NOTES.md): the alarm outlasts the drift in "
            + DRIFT_LATCHES[case] + " of the 8")))
    off = case[2][1]
    alarm = velocity_drifts[case]["alarm"]
    for r in range(alarm.shape[0]):
        assert _no_latched_alarm(alarm[r, off + RECOVERY:]), f"seed {900 + r}"


#: velocity drifts (channel, rate in noise stds per second, window in samples) whose angle
#: was named and whose alarm outlasted the drift in these seeds, before the re-test of an
#: angle on its velocity's step back (_derivative_stepped): 22 of the 64 runs of these cases
#: with seeds 920-935 latched then, 8 now; the ten listed are released
RELEASED_DRIFTS = {(2, 5.0, (60, 200)): (920, 926, 927, 932), (3, 5.0, (300, 420)): (921, 922, 928, 931),
                   (3, 10.0, (60, 200)): (934,), (3, 10.0, (300, 420)): (922,)}
#: drifts on the angles themselves whose alarm outlasted them in these seeds before the end
#: rule took a residual jumping across zero (by more than 1.73 limits) as the fault's end
#: (on the lap from samples 60, 70, 300, 5 and 10 sigma/s, seeds 920-935: 28 of 192 runs latched, 21 now)
RELEASED_ANGLE_DRIFTS = {(0, 5.0, (60, 200)): (922, 935), (0, 10.0, (60, 200)): (921, 925, 932),
                         (1, 5.0, (60, 200)): (933, 935)}


@pytest.fixture(scope="module")
def released_drifts(block, harness):
    """Every run of RELEASED_DRIFTS and RELEASED_ANGLE_DRIFTS, at once: keys and results."""
    lap = harness.simulate_lap(n_samples=DRIFT_N)
    t = np.arange(DRIFT_N) * harness.TS
    Z, keys = [], []
    for (c, rate, (on, off)), seeds in (*RELEASED_DRIFTS.items(), *RELEASED_ANGLE_DRIFTS.items()):
        for seed in seeds:
            z = _noisy(lap, harness, seed)[0]
            z[on:off, c] += rate * SIGMA[c] * (t[on:off] - t[on])
            Z.append(z)
            keys.append((c, on, off, seed))
    return keys, run(block, np.stack(Z), lap["tau"])


def test_an_angle_named_for_its_velocitys_drift_is_released_when_the_drift_ends(released_drifts):
    """The observer without the angle integrates the drifting velocity, so the angle is named
    (and every observer takes in the integral through its prior); when the drift ends the
    velocity's residual steps back across zero and the angle is tested again, restarted from
    its measurement in every observer. Before, in these runs, the angle stayed out until
    ``max_exclusion`` and the alarm outlasted the drift by up to 1.5 s."""
    keys, res = released_drifts
    for i, (c, on, off, seed) in enumerate(keys):
        if c not in (2, 3):
            continue
        angle = c - 2
        assert res["faulty"][i, on:off, angle].any(), f"z{c + 1} from {on}, seed {seed}: angle never named"
        assert _no_latched_alarm(res["alarm"][i, off + RECOVERY:]), f"z{c + 1} from {on}, seed {seed}"


def test_an_angle_drift_whose_residual_jumps_back_across_zero_has_ended(released_drifts):
    """A drift's residual at its end is often below twice the limit (the observer followed
    part of it), so the step-back rule missed it and the residual's remainder kept the channel
    in the set; a jump across zero by more than 1.73 limits is the end too."""
    keys, res = released_drifts
    for i, (c, on, off, seed) in enumerate(keys):
        if c not in (0, 1):
            continue
        assert res["faulty"][i, on:off, c].any(), f"z{c + 1} from {on}, seed {seed}: drift never named"
        assert _no_latched_alarm(res["alarm"][i, off + RECOVERY:]), f"z{c + 1} from {on}, seed {seed}"


#: faults on a rate (channel, size, window, kind: a bias in noise stds or a drift in noise stds
#: per second) whose alarm outlasted them in these seeds before an excluded angle or velocity was
#: re-tested on its next derivative's residual average settling on its side (_derivative_stepped):
#: the rate's fault, too small to be named itself, was integrated into the lower channel, which
#: was named and kept until max_exclusion. The sweeps (benchmarks/sweep_near_threshold_biases.py,
#: sweep_drift_latches.py, seeds 300-315 and 920-935) latched in 37 and 47 of 576 runs then, 28 now
RELEASED_RATE_FAULTS = {(3, 3.0, (150, 230), "bias"): (301, 308, 314), (3, 4.0, (150, 230), "bias"): (308,),
                        (3, 3.0, (300, 420), "bias"): (302,), (5, 3.0, (150, 230), "bias"): (307, 309, 312),
                        (3, 5.0, (300, 420), "drift"): (920, 925, 927), (5, 5.0, (70, 150), "drift"): (921, 930)}


def test_a_rate_fault_integrated_into_the_lower_channel_releases_it_when_it_ends(block, harness):
    """A 3-4 noise-std bias on q2' is integrated by the observer without q2 into the angle, and
    q2 is named; when the bias ends the velocity's residual average settles beyond the limit on
    the side of the angle's (the integral stays, the rate's offset has gone). That is the rate's
    fault ending: the angle is tested again, restarted from its measurement in every observer.
    Before, q2 stayed in the set until max_exclusion, 0.8-2 s after the bias."""
    lap = harness.simulate_lap(n_samples=DRIFT_N)
    t = np.arange(DRIFT_N) * harness.TS
    Z, keys = [], []
    for (c, size, (on, off), kind), seeds in RELEASED_RATE_FAULTS.items():
        for seed in seeds:
            z = _noisy(lap, harness, seed)[0]
            z[on:off, c] += size * SIGMA[c] * ((t[on:off] - t[on]) if kind == "drift" else 1.0)
            Z.append(z)
            keys.append((c, size, kind, off, seed))
    res = run(block, np.stack(Z), lap["tau"])
    for i, (c, size, kind, off, seed) in enumerate(keys):
        assert _no_latched_alarm(res["alarm"][i, off + RECOVERY:]), f"z{c + 1} {size:g} {kind}, seed {seed}"


def test_the_rate_s_settled_average_re_tests_only_a_channel_that_can_have_ended():
    """q2 in the set for 12 samples, not on a step; q2' outside it with its residual average
    beyond the limit on q2's side: q2 is re-tested (and q2' taken to end). Not when the average
    is on the other side (the rate's fault still on), not before the angle's entry is forgotten
    (10 samples), and never for a frozen angle (a stuck q2 from the first sample was restarted
    in every observer from its held reading, and its alarm then lasted 13.5 % of the rest of
    the lap, 53 % in one seed: benchmarks/sweep_start_up_faults.py --onset 0)."""
    T_limit, zeros = 18.5, [0] * 6
    nu = [0.0, -9.0, 0.0, -1.0, 0.0, 0.0]
    excluded = [0, 1, 0, 0, 0, 0]
    run_ = [0, 12, 0, 0, 0, 0]

    def retested(ze_prev, frozen=zeros, run=run_):
        lower, upper = _derivative_stepped(nu, nu, ze_prev, excluded, zeros, frozen, run, 10, T_limit)
        return bool(float(lower[1])), bool(float(upper[3]))

    settled = [0.0, -13.0, 0.0, -4.6, 0.0, 0.0]
    assert retested(settled) == (True, True)
    assert retested([0.0, -13.0, 0.0, 4.6, 0.0, 0.0]) == (False, False)   # the other side
    assert retested([0.0, -13.0, 0.0, -3.0, 0.0, 0.0]) == (False, False)  # within the limit
    assert retested(settled, run=[0, 5, 0, 0, 0, 0]) == (False, False)      # entry not forgotten
    assert retested(settled, frozen=[0, 1, 0, 0, 0, 0]) == (False, False)   # a stuck angle


def test_an_angle_s_step_while_its_rate_is_out_ends_the_angle_s_own_drift():
    """A 10 sigma/s q1 drift named q1' (the observer without q1' follows the ramp as a velocity
    offset, every observer takes in the drifted angle); when the drift ends q1 steps back and
    enters the set, and was kept until max_exclusion (1.5 s; seed 201 of a set of fresh laps,
    `eval_fdi_model.py --seeds 201-205 --windows 0.9:1.8,...`). q1 in the set since the last
    sample, on a step, with q1' in it for longer than the averages' memory and the step on the
    side of q1''s average (the drift's): q1 is re-tested, restarted from its measurement in every
    observer, and q1' taken to end. Not for a rate that entered with it (two faults on one
    joint), a step against the rate's average, later samples, or a frozen channel."""
    T_limit, zeros = 18.5, [0] * 6
    nu_prev = [-9.0, 0.0, -4.6, 0.0, 0.0, 0.0]      # q1's step at the last sample
    excluded = [1, 0, 1, 0, 0, 0]
    sharp = [1, 0, 0, 0, 0, 0]

    def retested(ze_prev=(0.0, 0.0, -4.6, 0.0, 0.0, 0.0), run=(1, 0, 40, 0, 0, 0), frozen=zeros):
        lower, upper = _derivative_stepped(nu_prev, nu_prev, list(ze_prev), excluded, sharp, frozen,
                                           list(run), 10, T_limit)
        return bool(float(lower[0])), bool(float(upper[2]))

    assert retested() == (True, True)
    assert retested(run=(1, 0, 2, 0, 0, 0)) == (False, False)                  # entered together
    assert retested(ze_prev=(0.0, 0.0, 4.6, 0.0, 0.0, 0.0)) == (False, False)  # the other side
    assert retested(run=(2, 0, 41, 0, 0, 0)) == (False, False)                 # not just entered
    assert retested(frozen=[0, 0, 1, 0, 0, 0]) == (False, False)               # a stuck rate


def test_an_angle_drift_named_as_its_rate_does_not_latch_when_it_ends(block, harness):
    """The same on the tests' lap: a 10 sigma/s q2 drift from 0.6 s (seed 934) was kept in the
    set for 1.3 s after it ended."""
    lap = harness.simulate_lap(n_samples=DRIFT_N)
    t = np.arange(DRIFT_N) * harness.TS
    z = _noisy(lap, harness, 934)[0]
    z[60:150, 1] += 10.0 * SIGMA[1] * (t[60:150] - t[60])
    res = run(block, z[None], lap["tau"])
    assert _no_latched_alarm(res["alarm"][0, 150 + RECOVERY:])


def test_an_overfull_set_re_tests_its_unclear_channels_before_its_clear_faults():
    """Three channels in the set for a sample: two clear faults (10-sigma biases on q1 and q1',
    their residuals beyond twice the limit) and q2', which entered beside them on weaker
    evidence. Only q2' is re-tested: re-testing the biases too restarted every observer from
    the biased readings, and at their end q1 stayed in the set until max_exclusion. With every
    channel of the set clear (or none), all are re-tested; a set of two never is."""
    T_limit = 18.5
    excluded = [1, 0, 1, 1, 0, 0]
    clear, weak = 11.0, 3.8                     # |residual| peaks, in std (twice the limit: 8.6)

    def retested(peak, excluded=excluded, stable=1):
        strong = [float(v) ** 2 > 4 * T_limit for v in peak]    # as the block derives it
        return [bool(float(v)) for v in _overfull(excluded, strong, stable, 1)]

    assert retested([clear, 0, clear, weak, 0, 0]) == [False, False, False, True, False, False]
    assert retested([clear, 0, clear, clear, 0, 0]) == [True, False, True, True, False, False]
    assert retested([weak, 0, weak, weak, 0, 0]) == [True, False, True, True, False, False]
    assert not any(retested([clear, 0, clear, weak, 0, 0], stable=0))      # the set just changed
    assert not any(retested([clear, 0, clear, 0, 0, 0], excluded=[1, 0, 1, 0, 0, 0]))


def test_an_observer_is_handed_to_the_others_only_for_a_channel_alone_in_the_set():
    """The innovation averages of a channel in the set start afresh, so with another channel
    in the set (now, or at the last sample) the observer that looks cleanest may be the one
    whose evidence was against that channel: no hand-over then."""
    P_ = {"n_confirm": 3, "K_adopt": 2.0}
    K_prev = [5.0, 5.0, 0.5, 5.0, 5.0, 5.0]           # observer 3 the cleanest
    ones, zeros = [1] * 6, [0] * 6

    def sources(faulty, excluded):
        cleanest = [_clearly_cleanest(K_prev, c, P_["K_adopt"]) for c in range(6)]
        return [bool(float(v)) for v in _sources(faulty, excluded, zeros, ones, ones, cleanest, P_)]

    assert sources([0, 0, 1, 0, 0, 0], zeros) == [False, False, True, False, False, False]
    assert not any(sources([0, 0, 1, 0, 1, 0], zeros))               # z5 entering with it
    assert not any(sources([0, 0, 1, 0, 0, 0], [0, 0, 0, 0, 1, 0]))  # z5 leaving as it enters
    assert not any(sources([0, 0, 1, 0, 1, 0], [0, 0, 1, 0, 0, 0]))  # z5 joining it
    K_prev[2] = 4.0                                   # not clearly the cleanest: none alone either
    assert not any(sources([0, 0, 1, 0, 0, 0], zeros))


def test_an_acceleration_named_on_the_others_evidence_stays_in_the_set():
    """q2'' named the most likely channel at the last sample while its own DF is below the
    limit (its observer the one consistent: q2' raised the alarm): it stays while its
    observer is clearly the cleanest, whatever its DF, and q2' enters beside it; without that
    evidence, or for a velocity, the smallest J among the DF candidates decides as before."""
    T_limit, T_candidate, T_stay, K_adopt = 18.5, 4.0, 5.6, 2.0
    ones, zeros = [1] * 6, [0] * 6
    J = [5.0, 5.0, 5.0, 2.0, 5.0, 3.0]               # the exclusion wiped the evidence: q2' looks best

    def isolate(DF, excluded, sensor_prev, K_prev, J=J):
        faulty, best = _isolate(DF, ones, J, excluded, zeros, zeros, T_limit, T_candidate, T_stay, 1,
                                sensor_prev, [_clearly_cleanest(K_prev, c, K_adopt) for c in range(6)])
        return [bool(float(f)) for f in faulty], int(float(best))

    clean6 = [30.0, 30.0, 30.0, 30.0, 30.0, 1.0]
    DF = [0.5, 0.3, 1.0, 25.0, 0.4, 9.0]             # q2' above the limit, q2'' a candidate only
    q2dd = [0, 0, 0, 0, 0, 1]
    assert isolate(DF, q2dd, 6, clean6) == ([False, False, False, True, False, True], 6)
    assert isolate(DF, q2dd, 6, [30.0] * 5 + [29.0]) == ([False, False, False, True, False, False], 4)
    assert isolate(DF[:5] + [0.5], q2dd, 6, clean6) == ([False, False, False, True, False, True], 6)
    # ... and, outside the set, it is a candidate on that evidence alone (the smallest J wins)
    J_q2dd = J[:5] + [1.0]
    assert isolate(DF[:5] + [0.5], zeros, 0, clean6, J_q2dd) == ([False, False, False, False, False, True], 6)
    assert isolate(DF[:5] + [0.5], zeros, 0, [30.0] * 5 + [29.0], J_q2dd) == (
        [False, False, False, True, False, False], 4)
    # a velocity named so does not stay: q2' in the set on J, q2 above the limit
    clean4 = [30.0, 30.0, 30.0, 1.0, 30.0, 30.0]
    DF_v = [0.5, 25.0, 1.0, 9.0, 0.4, 0.3]
    J[1], J[3] = 2.0, 3.0
    assert isolate(DF_v, [0, 0, 0, 1, 0, 0], 4, clean4) == ([False, True, False, False, False, False], 2)


@pytest.fixture(scope="module")
def frozen(block, lap, harness):
    """Each channel's reading held from ON to OFF (a stuck sensor: one noisy reading repeated),
    with the frozen-reading rule on (the default) and off (``n_frozen`` = 0)."""
    Z = []
    for c in range(6):
        z = _noisy(lap, harness, 400 + c)[0]
        z[ON:OFF, c] = z[ON, c]
        Z.append(z)
    Z = np.stack(Z)
    return {n: run(block, Z, lap["tau"], None if n is None else {"n_frozen": n}) for n in (None, 0)}


@pytest.mark.parametrize("channel", range(6))
def test_a_frozen_reading_is_isolated_from_its_third_repeat(frozen, channel):
    """A reading that repeats exactly is faulty whatever its residual: from the third repeat
    (ON + 3) to the end of the fault the channel is in the set, alone, and named; the alarm is
    over 200 ms after the reading moves again. Without the rule the same faults are found
    only once the motion has carried the truth away from the held value."""
    res, on = frozen[None], ON + 3
    assert (res["faulty"][channel, on:OFF] == _only(channel)).all()
    assert (res["sensor"][channel, on:OFF] == channel + 1).all()
    assert not res["alarm"][channel, OFF + RECOVERY:].any()


def test_without_the_frozen_rule_a_held_reading_is_found_later(frozen):
    """The contrast: with n_frozen = 0 the held readings are flagged later on average over
    the six channels (the first samples of a stuck sensor are within noise of the truth)."""
    def first_flag(res, c):
        hit = np.flatnonzero(res["faulty"][c, ON:OFF, c])
        return hit[0] if hit.size else OFF - ON
    on = [first_flag(frozen[None], c) for c in range(6)]
    off = [first_flag(frozen[0], c) for c in range(6)]
    assert max(on) <= 3 and np.mean(off) > np.mean(on) + 2, (on, off)


@pytest.mark.parametrize("channel", [2, 3], ids=["z3", "z4"])
def test_a_stuck_velocity_in_the_closed_loop_is_replaced(block, harness, free_rms, channel):
    """A velocity stuck for 1 s in the numpy closed loop (the adaptive controller fed zhat):
    the frozen reading is excluded and replaced by its reconstruction, which follows the
    motion, and tracking after 1 s stays within twice the fault-free RMS. Measured: 0.20-0.23
    deg against 0.23 fault-free (seeds 3, 4); without the rule (n_frozen = 0), and on raw z,
    the same four runs diverge."""
    _, _, err, _ = harness.simulate_closed_loop(block, faults=[(channel, 0.0, 150, 250, "stuck")],
                                                seed=3, n_samples=N)
    assert len(err) == N * 10, f"diverged at step {len(err)}"
    rms = _tracking_rms(err)
    assert rms <= 2 * free_rms, (rms, free_rms)


@pytest.mark.parametrize("pair", [(0, 2), (1, 3), (2, 3)], ids=["z1+z3", "z2+z4", "z3+z4"])
def test_two_stuck_readings_in_the_closed_loop_never_diverge(block, harness, pair):
    """Two readings stuck at once, an angle and its velocity among them: both are frozen,
    so neither is in doubt, and each is replaced (a frozen channel needs no other channel of
    its joint out of the set). Measured (seeds 3, 4): 0.18-0.90 deg after 1 s, fault-free
    0.23; without the rule all six runs diverge."""
    _, _, err, _ = harness.simulate_closed_loop(block, faults=[(c, 0.0, 150, 250, "stuck") for c in pair],
                                                seed=3, n_samples=N)
    assert len(err) == N * 10, f"diverged at step {len(err)}"
    assert _tracking_rms(err) < 1.0


# ---------------------------------------------------------------- hostile readings
@pytest.fixture(scope="module")
def non_finite(block, lap, harness):
    """NaN on z4, +inf on z2, -inf on z6 (one run each) in samples [ON, OFF), under both
    timings, with accommodation on and off."""
    Z = []
    for c, value in ((3, np.nan), (1, np.inf), (5, -np.inf)):
        z = _noisy(lap, harness, 500 + c)[0]
        z[ON:OFF, c] = value
        Z.append(z)
    Z = np.stack(Z)
    return Z, {(timing, acc): run(block, Z, lap["tau"], {"accommodate": acc}, timing=timing)
               for timing in ("gauss-seidel", "jacobi") for acc in (True, False)}


@pytest.mark.parametrize("timing", ["gauss-seidel", "jacobi"])
def test_a_non_finite_reading_is_faulty_at_once_and_never_passed_on(non_finite, timing):
    """A NaN or infinite reading is a fault beyond doubt: the channel is in the set, alone and
    named, from its first such sample to its last; with accommodation zhat stays finite
    everywhere (the reconstruction or the last finite reading stands in), without it zhat is
    z exactly, NaN included; the alarm is over 200 ms after the readings are finite again."""
    Z, runs = non_finite
    first = ON + (timing == "jacobi")      # (Jacobi reads the outputs one sample late)
    res = runs[timing, True]
    for r, c in enumerate((3, 1, 5)):
        assert (res["faulty"][r, first:OFF] == _only(c)).all(), (r, c)
        assert (res["sensor"][r, first:OFF] == c + 1).all()
        assert np.isfinite(res["zhat"][r]).all()
        assert not res["alarm"][r, OFF + RECOVERY:].any()
    raw = runs[timing, False]["zhat"]
    expected = Z if timing == "gauss-seidel" else np.concatenate([Z[:, :1], Z[:, :-1]], axis=1)
    np.testing.assert_array_equal(raw, expected)


@pytest.mark.parametrize("timing", ["gauss-seidel", "jacobi"])
def test_a_reading_that_drops_out_intermittently_stays_faulty_in_between(block, lap, harness, timing):
    """NaN on every other sample of z2 (a flaky connector): the finite readings in between look
    healthy, but the channel stays in the set, alone, for n_frozen finite readings after each
    non-finite one, so over the whole dropout (before: on its NaN samples only, 50-64 %); the
    alarm is over 200 ms after the last NaN."""
    Z = np.stack([_noisy(lap, harness, 520 + s)[0] for s in range(2)])
    Z[:, ON:OFF:2, 1] = np.nan
    res = run(block, Z, lap["tau"], timing=timing)
    first = ON + (timing == "jacobi")
    assert (res["faulty"][:, first:OFF] == _only(1)).all()
    assert not res["alarm"][:, OFF + RECOVERY:].any()


@pytest.fixture(scope="module")
def dead_bus(lap, harness):
    """A noisy lap whose six readings are all held from ON to OFF."""
    z = _noisy(lap, harness, 600)[0]
    z[ON:OFF] = z[ON]
    return z


@pytest.mark.parametrize("timing", ["gauss-seidel", "jacobi"])
def test_a_dead_bus_is_detected_and_forgotten(block, lap, dead_bus, timing):
    """Every reading held at once (a dead bus: the detector is handed the same sample at every
    instant, which it must not take for the last one seen again): all six channels are in the
    set within 60 ms (measured: 30 ms) and stay there, zhat follows the model instead of the
    held readings, and the alarm is over 200 ms after the bus comes back."""
    z, truth = dead_bus, np.hstack([lap["q"], lap["dq"], lap["ddq"]])
    res = run(block, z[None], lap["tau"], timing=timing)
    assert res["faulty"][0, ON + 6:OFF].all()
    assert res["alarm"][0, ON + 6:OFF].all()
    assert not res["alarm"][0, OFF + RECOVERY:].any()
    late = slice(OFF - 20, OFF)              # the last 200 ms of the outage
    held_error = np.abs(z[late] - truth[late]).mean(axis=0)
    model_error = np.abs(res["zhat"][0, late] - truth[late]).mean(axis=0)
    assert (model_error < held_error).all(), (model_error, held_error)


def test_the_fmu_takes_a_dead_bus_as_the_block_does(block, lap, dead_bus):
    """The FMU (its instants at t_start + k Ts, here from 0.5 s) under a dead bus, driven as a
    Gauss-Seidel master does (inputs set, outputs read, step): the same alarm, set and zhat,
    bit for bit, as the block's own functions, the instants measured from 0."""
    from fmi_harness import harness as fmu_harness
    from workflows.artifacts import ensure_fmus
    z, tau = dead_bus[:260], lap["tau"][:260]
    expected = run(block, z[None], tau)
    names = ["alarm", "sensor"] + [f"faulty[{i}]" for i in range(1, 7)] + [f"zhat[{i}]" for i in range(1, 7)]
    got = []
    with fmu_harness(ensure_fmus(["fdi_model"], quiet=True)["fdi_model"]) as h:
        h.setup(start=0.5)
        for k in range(len(z)):
            h.set_values({**{f"z[{i + 1}]": z[k, i] for i in range(6)}, "tau[1]": tau[k, 0], "tau[2]": tau[k, 1]})
            got.append(h.get(*names))
            h.fmu.doStep(currentCommunicationPoint=0.5 + k * 0.01, communicationStepSize=0.01)
    got = np.array(got, float)
    assert expected["faulty"][0, ON + 6:OFF].all()
    np.testing.assert_array_equal(got[:, 0], expected["alarm"][0])
    np.testing.assert_array_equal(got[:, 1], expected["sensor"][0])
    np.testing.assert_array_equal(got[:, 2:8], expected["faulty"][0])
    np.testing.assert_array_equal(got[:, 8:], expected["zhat"][0])


@pytest.mark.parametrize("timing", ["gauss-seidel", "jacobi"])
def test_a_detector_stepped_over_two_sample_periods_takes_every_other_sample(block, lap, harness, timing):
    """A master that steps the detector at 2 Ts holds its inputs over the second sample instant
    of each step: that repeated sample is no measurement and no dead bus, and the next one is
    predicted over the 2 Ts since the last one taken. Fault-free laps do not alarm after the
    start-up, a 10-sigma bias is isolated as before, and its alarm ends. (Before, the next
    sample was predicted over Ts where 2 Ts had passed: `armcosim run` with the fdi
    component stepped at 20 ms alarmed on 100 % of the fault-free samples, now 0.64 %.)"""
    hold = np.arange(N) // 2 * 2
    Z = [_noisy(lap, harness, 700 + r)[0] for r in range(2)]
    Z += [_noisy(lap, harness, 710 + c, [(c, 10 * SIGMA[c], ON, OFF)])[0] for c in range(6)]
    res = run(block, np.stack(Z)[:, hold], lap["tau"][hold], timing=timing)
    assert not res["alarm"][:2, 50:].any()
    for c in range(6):
        assert (res["faulty"][2 + c, ON + 4:OFF] == _only(c)).all(), c
        assert not res["alarm"][2 + c, OFF + RECOVERY:].any()


def test_a_non_finite_reading_in_the_closed_loop_is_replaced(block, harness, free_rms):
    """NaN on the angle z1 and on the velocity z4 for 1 s in the numpy closed loop: tracking
    after 1 s stays within twice the fault-free RMS. Measured (seeds 3, 4): 0.22-0.25 deg
    against 0.23 fault-free; on raw z the controller is fed NaN and the loop fails at once."""
    for c in (0, 3):
        _, _, err, _ = harness.simulate_closed_loop(block, faults=[(c, np.nan, 150, 250, "value")],
                                                    seed=3, n_samples=N)
        assert len(err) == N * 10, f"z{c + 1}: diverged at step {len(err)}"
        assert _tracking_rms(err) <= 2 * free_rms
    _, _, err, _ = harness.simulate_closed_loop(block, params={"accommodate": False},
                                                faults=[(3, np.nan, 150, 250, "value")], seed=3, n_samples=N)
    assert len(err) < N * 10


def test_a_dead_bus_in_the_closed_loop_is_bridged_by_the_model(block, harness, free_rms):
    """Every reading held in the numpy closed loop: the observers run on the model and the
    torque, and their estimates feed the controller. A 100 ms outage stays within twice the
    fault-free RMS after 1 s (measured, seeds 3 and 4: 0.22-0.23 deg against 0.23; raw z, the
    held readings: 0.98-1.01 deg); a 200 ms one does not diverge (0.48 deg; raw z diverges).
    (The model's open-loop prediction drifts: 300 ms costs 1.2 deg, 500 ms 4.0 deg.)"""
    def rms(length, accommodate):
        dead = [(c, 0.0, 150, 150 + length, "stuck") for c in range(6)]
        return _tracking_rms(harness.simulate_closed_loop(block, params={"accommodate": accommodate},
                                                          faults=dead, seed=3, n_samples=N)[2])

    assert rms(10, True) <= 2 * free_rms < rms(10, False)
    assert rms(20, True) < 1.0
    assert rms(20, False) == np.inf


def _observers(n_states=8):
    """Six distinguishable observer states: observer j holds j + 1 everywhere."""
    return [(ca.DM.ones(n_states) * (j + 1), ca.DM.eye(n_states) * (j + 1)) for j in range(6)]


def test_the_channel_layout_gives_each_channel_its_joint_and_its_derivatives():
    """z = [q1, q2, q1', q2', q1'', q2'']: joint and derivative order come from the names."""
    from models.channels import JOINT, ORDER
    from models.fdi_model import _derivatives, _same_joint
    assert JOINT == (0, 1, 0, 1, 0, 1) and ORDER == (0, 0, 1, 1, 2, 2)
    assert [_derivatives(j) for j in range(6)] == [[2, 4], [3, 5], [4], [5], [], []]
    assert [_same_joint(j) for j in range(6)] == [[2, 4], [3, 5], [0, 4], [1, 5], [0, 2], [1, 3]]


def test_an_angle_in_the_set_with_its_velocity_adopts_the_velocity_observer():
    """An angle in the set with its velocity takes the velocity observer's state, unless
    its own residual has been clearly beyond the limit (strong); nobody else changes."""
    faulty = [0, 1, 0, 1, 0, 0]                       # z2 and z4 (joint 2)
    entered = [0, 0, 0, 1, 0, 0]                      # z4 entering
    post = _adopt_from_derivative(_observers(), faulty, entered, [0] * 6)
    assert [float(x[0]) for x, _ in post] == [1, 4, 3, 4, 5, 6]
    assert [float(P[0, 0]) for _, P in post] == [1, 4, 3, 4, 5, 6]
    post = _adopt_from_derivative(_observers(), faulty, entered, [0, 1, 0, 0, 0, 0])
    assert [float(x[0]) for x, _ in post] == [1, 2, 3, 4, 5, 6]
    post = _adopt_from_derivative(_observers(), [0, 1, 0, 0, 0, 1], [0, 0, 0, 0, 0, 1], [0] * 6)
    assert [float(x[0]) for x, _ in post] == [1, 6, 3, 4, 5, 6]     # z6 is a derivative of z2 too


def test_no_alarm_under_unknown_constant_disturbance(block, harness):
    """d = [3, -2] N.m unknown to the detector, no fault: no alarm, noise-free or noisy."""
    lap = harness.simulate_lap(n_samples=N, d=(3.0, -2.0))
    z = np.hstack([lap["q"], lap["dq"], lap["ddq"]])
    Z = np.stack([z] + [_noisy(lap, harness, s)[0] for s in range(4)])
    res = run(block, Z, lap["tau"])
    assert not res["alarm"][0].any()
    assert res["DF"][0, 20:].max() < 1
    assert res["alarm"][1:, 50:].sum() <= 2


# ---------------------------------------------------------------- faults inside the start-up
START_ON, START_OFF = 20, 60   # an angle fault from 0.2 s (inside the 0.5 s start-up) to 0.6 s

#: (channel, kind code, size): 10-sigma biases on both angles, a gain of 1.2 on q1
START_UP_ANGLE_FAULTS = [(0, 1, 10 * SIGMA[0]), (1, 1, 10 * SIGMA[1]), (0, 4, 0.2)]


def _injected(lap, harness, seed, faults):
    """A noisy lap with ``faults`` ``(channel, kind code, size, k_on, k_off)`` injected as the
    sensors block does (benchmarks/eval_fdi_model.py's ``inject``)."""
    z = _noisy(lap, harness, seed)[0]
    return harness.inject(z, lap["time"], [(c, kind, size, on * 0.01, off * 0.01)
                                           for c, kind, size, on, off in faults])[0]


@pytest.mark.parametrize("timing", ["gauss-seidel", "jacobi"])
def test_an_angle_fault_starting_inside_the_start_up_is_isolated_and_forgotten(block, lap, harness,
                                                                               timing):
    """Until anchor_start an angle's own observer knows it from the dynamics alone (to 20-30
    noise stds), too loosely to see a 10-sigma step; every other observer has used it at full
    weight and sees it. The set is exactly the channel from the fault's fourth sample to its
    end, and the alarm is over 200 ms after it (before: found on 0-14 % of the samples, and
    the alarm then stayed on until max_exclusion)."""
    cases = [(c, kind, size, seed) for c, kind, size in START_UP_ANGLE_FAULTS for seed in (700, 701)]
    Z = np.stack([_injected(lap, harness, seed, [(c, kind, size, START_ON, START_OFF)])
                  for c, kind, size, seed in cases])
    res = run(block, Z, lap["tau"], timing=timing)
    first = START_ON + 3 + (timing == "jacobi")
    for r, (c, kind, size, seed) in enumerate(cases):
        assert (res["faulty"][r, first:START_OFF] == _only(c)).all(), (c, kind, seed)
        assert not res["alarm"][r, START_OFF + RECOVERY:].any(), (c, kind, seed)


@pytest.mark.parametrize("timing", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("channel", [2, 4, 5], ids=["z3", "z5", "z6"])
def test_observers_misled_by_a_fault_present_from_the_start_recover(block, lap, harness, channel,
                                                                    timing):
    """A 10-sigma rate bias present from the first sample is learnt by every observer that uses
    it (into its disturbance torques) before it can be told from them; when it ends (inside
    the start-up or after it) those observers contradict their channels while the one that
    never used it agrees. They adopt its state: 200 ms after the fault no alarm is sustained
    (before, an acceleration bias ending at 1.05 s left a healthy channel excluded, and an
    alarm on up to 100 % of the rest of the run)."""
    cases = [(off, seed) for off in (40, 105) for seed in (700, 701, 702)]
    Z = np.stack([_injected(lap, harness, seed, [(channel, 1, 10 * SIGMA[channel], 0, off)])
                  for off, seed in cases])
    res = run(block, Z, lap["tau"], timing=timing)
    for r, (off, seed) in enumerate(cases):
        assert _no_latched_alarm(res["alarm"][r, off + RECOVERY:]), (off, seed)


# ---------------------------------------------------------------- timing of the inputs
def _false_alarm_bound(n, p=1e-3, level=1e-4):
    """Largest alarm count over n fault-free samples compatible with a rate p (binomial)."""
    return int(binom.ppf(1 - level, n, p))


@pytest.fixture(scope="module")
def fault_free(lap, harness):
    return np.stack([_noisy(lap, harness, 500 + s)[0] for s in range(6)])


def test_one_step_input_delay_keeps_the_false_alarm_rate(block, lap):
    """The measurements one sample late against the torque from the first sample on, and the
    outputs read before the new inputs are set (what a Jacobi master at the sample rate
    delivers): the false alarms after the start-up stay within the binomial bound of a 0.1 %
    rate, as without the delay."""
    clean = np.hstack([lap["q"], lap["dq"], lap["ddq"]])
    late = np.vstack([clean[:1], clean[:-1]])
    noise = np.stack([np.random.default_rng(500 + s).standard_normal(clean.shape) * SIGMA
                      for s in range(6)])
    plain = run(block, clean[None] + noise, lap["tau"])
    delayed = run(block, late[None] + noise, lap["tau"], timing="jacobi")
    bound = _false_alarm_bound(noise.shape[0] * (N - 50))
    assert plain["alarm"][:, 50:].sum() <= bound
    assert delayed["alarm"][:, 50:].sum() <= bound


#: First samples off the plant, as importers that do not settle the initial loop deliver them:
#: (name, channels, value set or added)
FIRST_SAMPLE_OFF = [("zero_start", slice(None), "set", 0.0), ("q1_zero", 0, "set", 0.0),
                    ("q2_zero", 1, "set", 0.0), ("q1_plus_0.3", 0, "add", 0.3),
                    ("q2_minus_0.5", 1, "add", -0.5)]


@pytest.mark.parametrize("timing", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("channels, how, value", [c[1:] for c in FIRST_SAMPLE_OFF],
                         ids=[c[0] for c in FIRST_SAMPLE_OFF])
def test_a_first_sample_off_the_plant_is_forgotten(block, lap, fault_free, channels, how, value,
                                                   timing):
    """A master whose initialization does not settle the loop plant -> sensors -> detector
    delivers a first sample far off the plant (fmpy.ssp starts every connector at 0; Ecos
    propagates the initial outputs once). The observers start again from the first warm-up
    sample that lies beyond ``reinit_gate`` std of every observer's prediction: after the
    start-up the false alarms stay within the binomial bound of a 0.1 % rate (started from the
    first sample they alarmed on 18-100 % of the remaining samples)."""
    Z = fault_free.copy()
    Z[:, 0, channels] = value if how == "set" else Z[:, 0, channels] + value
    res = run(block, Z, lap["tau"], timing=timing)
    assert res["alarm"][:, 50:].sum() <= _false_alarm_bound(Z.shape[0] * (N - 50))


def test_the_torque_lag_is_estimated(block, lap):
    """delta (the torque lag in samples) converges to the lag put into the data."""
    names = [v.name for v in block.discrete_states]
    p = parameter_vector(block)
    nz = len(names)
    clean = np.hstack([lap["q"], lap["dq"], lap["ddq"]])
    noise = np.random.default_rng(600).standard_normal(clean.shape) * SIGMA
    for lag in (0, 1):
        z = np.vstack([clean[:1]] * lag + [clean[:N - lag]]) + noise
        zs = np.array(block.initial(0, [], np.zeros(nz), np.zeros(8), p)[1]).ravel()
        for k in range(N):
            zs = np.array(block.update(k * 0.01, [], zs, np.concatenate([z[k], lap["tau"][k]]),
                                       p)).ravel()
        delta = [zs[names.index(f"obs[{j}].x[9]")] for j in range(1, 7)]
        np.testing.assert_allclose(delta, lag, atol=0.25)


def test_a_sample_seen_again_changes_nothing(block, lap, fault_free):
    """A Jacobi master reads the outputs at t_k before setting the new inputs: the update is
    called with the last sample again, which must leave the state as it is."""
    p = parameter_vector(block)
    nz = len(block.discrete_states)
    zs = np.array(block.initial(0, [], np.zeros(nz), np.zeros(8), p)[1]).ravel()
    for k in range(60):
        u = np.concatenate([fault_free[0, k], lap["tau"][k]])
        zs = np.array(block.update(k * 0.01, [], zs, u, p)).ravel()
    again = np.array(block.update(60 * 0.01, [], zs, u, p)).ravel()
    np.testing.assert_array_equal(again, zs)


def test_jacobi_outputs_are_the_last_samples_verdict(block, lap, biased):
    """run(timing="jacobi") equals the Gauss-Seidel run one sample late."""
    Z, res = biased
    late = run(block, Z[:2], lap["tau"], timing="jacobi")
    np.testing.assert_array_equal(late["alarm"][:, 1:], res["alarm"][:2, :-1])
    np.testing.assert_array_equal(late["faulty"][:, 1:], res["faulty"][:2, :-1])


def test_closed_loop_on_zhat_keeps_tracking_through_a_fault(block, harness):
    """fdi_closed_loop in numpy: the controller fed zhat steps its torque at every sample
    (the detector's torque roughness estimate must absorb that); a 0.25 rad bias on q2
    from the start is isolated and accommodated, the alarm ends with the fault, tracking
    kept."""
    truth, res, err, active = harness.simulate_closed_loop(
        block, faults=[(1, 0.25, 0, 105)], seed=3, n_samples=N)
    assert len(err) == N * 10                                 # ran to the end
    faulty = active[0].any(axis=1)
    alarm, sensor = res["alarm"][0], res["sensor"][0]
    assert alarm[20:105].all() and (sensor[alarm & faulty] == 2).all()
    assert not alarm[105 + RECOVERY:].any()
    assert np.degrees(np.abs(err[1000:])).max() < 1.0         # deg, after the start transient


@pytest.mark.parametrize("channel", [2, 3], ids=["z3", "z4"])
def test_a_velocity_bias_in_the_closed_loop_is_replaced(block, harness, channel):
    """A 0.5 rad/s (100 noise std) velocity bias in the numpy closed loop: its reconstruction is
    wider than reconstruction_sd_max but steady, so zhat carries it (within 10 noise std of the
    truth on most samples of the fault) and tracking after 1 s stays within 0.5 deg RMS; with
    the rate rule off (precision_ratio_rate = 0) it is never replaced."""
    fault = [(channel, 0.5, 150, 255)]
    for ratio, share_ok, rms_ok in ((None, lambda s: s >= 0.6, lambda r: r <= 0.5),
                                    (0.0, lambda s: s == 0.0, lambda r: r > 1.0)):
        params = None if ratio is None else {"precision_ratio_rate": ratio}
        truth, res, err, _ = harness.simulate_closed_loop(block, params=params, faults=fault, seed=3,
                                                          n_samples=N)
        dev = np.abs(res["zhat"][0][170:255, channel] - np.asarray(truth)[170:255, channel])
        share = float((dev < 10 * SIGMA[channel]).mean())
        rms = float(np.degrees(np.sqrt(np.mean(err[1000:] ** 2))))
        assert share_ok(share) and rms_ok(rms), (ratio, share, rms)


def test_limits_follow_alpha(block, lap):
    res = run(block, np.hstack([lap["q"], lap["dq"], lap["ddq"]])[None, :3], lap["tau"][None, :3],
              {"alpha": 1e-2})
    assert res["T_limit"] == pytest.approx(11.1655, abs=1e-3)     # chi2(1) quantile at 0.01/12
    assert res["Q_limit"] == pytest.approx(16.812, rel=0.01)      # chi2(6) at 0.01 (approximate)


# ---------------------------------------------------------------- block contract
def test_same_outputs_as_fdi_pca_and_the_faulty_set(block):
    from models.fdi_pca import fdi_pca_block
    ours = {v.name: v.type for v in block.outputs}
    for v in fdi_pca_block().outputs:
        assert ours.get(v.name) == v.type, v.name
    assert [n for n in ours if n.startswith("faulty[")] == [f"faulty[{i}]" for i in range(1, 7)]
    assert all(ours[f"faulty[{i}]"] == "Boolean" for i in range(1, 7))
    assert block.sample_period == "Ts"
    assert [v.name for v in block.inputs] == [f"z[{i}]" for i in range(1, 7)] + ["tau[1]", "tau[2]"]


def test_accommodate_is_a_tunable_boolean_defaulting_to_true(block):
    acc = block.parameters[block.index("p", "accommodate")]
    assert acc.type == "Boolean" and acc.tunable and acc.start == 1


def _failed_checks(block, **params):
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
    ({"delay_min": 1.0, "delay_max": 0.5}, r"delay_min=1 must not exceed delay_max=0.5"),
    ({"correction_max": -1.0}, r"correction_max=-1 must not be negative"),
    ({"reinit_gate": 0.0}, r"reinit_gate=0 must be positive"),
    ({"scale_e[2]": 0.0}, r"scale_e\[2\]=0 must be positive \(rerun armcosim fit-fdi\)"),
    ({"lambda_g": 0.0}, r"lambda_g=0 must lie in \(0, 1\] \(an EWMA weight\)"),
    ({"lambda_c": 1.5}, r"lambda_c=1.5 must lie in \(0, 1\]"),
    ({"anchor_start": -1}, r"anchor_start=-1 must be at least 0 \(samples\)"),
    ({"n_alarm": 0}, r"n_alarm=0 must be at least 1 \(samples\)"),
    ({"init_factor": 0.0}, r"init_factor=0 must be positive"),
    ({"m2": -1.0}, r"m2=-1 must be positive"),
    ({"own_weight": -0.1}, r"own_weight=-0.1 must not be negative"),
    ({"correction_fade": 2.0}, r"correction_fade=2 must lie in \[0, 1\] \(a factor per sample\)"),
])
def test_initialization_checks_name_the_parameter(block, params, message):
    failed = _failed_checks(block, **params)
    assert len(failed) == 1
    assert re.search(message, failed[0]) and failed[0].startswith("fdi_model: ")


def test_every_parameter_at_its_domain_edge_passes_the_initialization_checks(block):
    """The edges the checks allow are values a user may mean (0: no process noise, no anchor,
    no hold; 1: an EWMA without memory); each passes alone."""
    edges = {"lambda_g": 1.0, "lambda_c": 1.0, "lambda_rough": 1.0, "correction_fade": 0.0, "own_weight": 0.0,
             "sigma_jerk": 0.0, "d_std0": 0.0, "K_misled": 0.0, "n_frozen": 0, "anchor_start": 0, "n_alarm": 1,
             "max_exclusion": 1, "n_warmup": 0}
    for name, value in edges.items():
        assert _failed_checks(block, **{name: value}) == [], name


def test_every_unit_is_si(block):
    from fmu.units import base_exponents
    for v in block.parameters + block.inputs + block.outputs + block.discrete_states:
        base_exponents(v.unit)


# ---------------------------------------------------------------- calibration
def test_calibration_gives_unit_scales_near_one(lap, harness):
    Z = [_noisy(lap, harness, 200 + s)[0] for s in range(3)]
    cal = calibrate_fdi_model(harness.records_from(lap, Z))
    assert sorted(cal) == sorted([f"scale[{j}]" for j in range(1, 7)]
                                 + [f"scale_e[{j}]" for j in range(1, 7)])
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
    with pytest.raises(CalibrationError, match=r"record 0 has 5 samples, needs more than 50 "
                                               r"\(the start-up window skip = 0.5 s is left out\)"):
        calibrate_fdi_model([short])


@pytest.mark.parametrize("item, message", [
    ("fdi.alhpa=1e-4", r"fdi_model has no parameter 'alhpa' \(did you mean alpha\?\)"),
    ("fdi.nosuch=1", r"no parameter 'nosuch'; its parameters are listed in docs/blocks.md"),
    ("fdi.alpha", r"expected fdi.NAME=NUMBER, e.g. --set fdi.alpha=1e-4"),
    ("fdi.alpha=often", r"expected fdi.NAME=NUMBER"),
])
def test_the_benchmarks_refuse_an_unknown_or_malformed_override(harness, block, capsys, item, message):
    """``--set`` of eval_fdi_model and the sweeps: a clear error and exit 2, not a KeyError
    from deep inside the replay."""
    import argparse
    parser = argparse.ArgumentParser(prog="eval_fdi_model.py")
    with pytest.raises(SystemExit) as stop:
        harness.detector_overrides(parser, [item], block, prefix="fdi.")
    assert stop.value.code == 2
    assert re.search(message, capsys.readouterr().err)
    assert harness.detector_overrides(parser, ["fdi.alpha=1e-4", "accommodate=0"], block,
                                      prefix="fdi.") == {"alpha": 1e-4, "accommodate": 0.0}


@pytest.mark.parametrize("seeds, windows, message", [
    ("201-205", None, r"--seeds and --windows go together"),
    ("a-b", "1:2", r"--seeds 'a-b': expected integers or ranges"),
    ("205-201", "1:2", r"--seeds '205-201': the range '205-201' is empty \(write it low-high\)"),
    ("7", "1-2", r"'1-2' is not t_on:t_off in seconds"),
    ("7", "0.2:1", r"'0.2:1' must satisfy 0.5 <= t_on < t_off <= 6.28"),
    ("7", "2:1", r"'2:1' must satisfy"),
    ("7", "1:2,2.3:3", r"windows must be 0.5 s apart"),
    ("7", "1:2,3:3.005", r"'3:3.005' is shorter than one sample \(0.01 s\)"),
    ("7", "1:1.05,3:4", r"the first window holds the two-fault case, judged from 0.1 s after its onset: "
                        r"make it at least 0.11 s long"),
])
def test_an_evaluation_set_of_one_s_own_is_checked_before_any_lap_runs(harness, capsys, seeds, windows, message):
    """``--seeds`` / ``--windows`` of eval_fdi_model: a clear error and exit 2."""
    import argparse
    parser = argparse.ArgumentParser(prog="eval_fdi_model.py")
    with pytest.raises(SystemExit) as stop:
        harness.custom_set(parser, seeds, windows)
    assert stop.value.code == 2
    assert re.search(message, capsys.readouterr().err)


def test_a_cache_directory_that_cannot_be_made_is_an_error_before_any_lap_runs(harness, capsys, tmp_path):
    import argparse
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    with pytest.raises(SystemExit) as stop:
        harness.cache_directory(argparse.ArgumentParser(prog="eval_fdi_model.py"), blocker / "laps")
    assert stop.value.code == 2
    assert re.search(r"--cache '.*a-file/laps': cannot make the directory for the recorded laps "
                     r"\(Not a directory\); pass a writable one", capsys.readouterr().err)
    made = harness.cache_directory(argparse.ArgumentParser(), tmp_path / "new" / "laps")
    assert made.is_dir()


def test_an_evaluation_set_of_one_s_own_takes_its_seeds_and_sorted_windows(harness):
    import argparse
    made = harness.custom_set(argparse.ArgumentParser(), "201-203,9", "3.2:4.1,0.9:1.8")
    assert made.seeds == (201, 202, 203, 9)
    assert made.windows == ((0.9, 1.8), (3.2, 4.1))
    assert made.pair_window == made.loop_window == (0.9, 1.8)


def test_the_fault_free_laps_alarms_are_named_by_seed_and_instant(harness):
    assert harness._alarmed_at([]) == ""
    text = harness._alarmed_at([(204, 2.42), (204, 2.44), (7, 1.0)])
    assert text.startswith(" (alarmed: seed 204 at 2.42, 2.44 s; seed 7 at 1.00 s; the fault runs")


def test_the_table_sets_each_drift_delay_beside_the_drift_floor(harness):
    """eval_fdi_model's drift-floor line: the floor at the set's onsets and the detector's alpha,
    per channel, beside the table's own delay."""
    from models.detectability import drift_floor
    t = np.arange(N) * harness.TS
    q = np.column_stack([0.5 * np.sin(t), 1.0 + 0.3 * np.cos(0.7 * t)])
    dq = np.column_stack([0.5 * np.cos(t), -0.21 * np.sin(0.7 * t)])
    ddq = np.column_stack([-0.5 * np.sin(t), -0.147 * np.cos(0.7 * t)])
    tau = np.array([np.array(arm.inverse_dynamics(q[k], dq[k], ddq[k], *MODEL)).ravel() for k in range(N)])
    laps = {"time": t, "REF": np.hstack([q, dq, ddq])[None], "TAU": tau[None]}
    set_ = harness.CaseSet("mine", (7,), ((0.9, 1.8), (2.0, 2.6)), (0.9, 1.8), (0.9, 1.8))
    floor = harness.drift_floor_of(laps, set_, 2e-4)
    np.testing.assert_allclose(floor.onsets, [0.9, 2.0])
    assert floor.alpha == 2e-4 and floor.rate == pytest.approx(10.0) and floor.horizon == pytest.approx(0.6)
    same = drift_floor(t, laps["REF"][0], tau, SIGMA, rate=10.0, alpha=2e-4, horizon=0.6, onsets=[0.9, 2.0])
    np.testing.assert_array_equal(floor.delays, same.delays)
    table = {("drift10", (c,)): {"delay_max_ms": 300.0 + 10 * c} for c in range(6)}
    lines = []
    harness.print_drift_floor(table, floor, range(6), out=lines.append)
    assert "alpha 0.0002" in lines[0] and "10 sigma/s" in lines[0] and "visible from 300 ms" in lines[0]
    short = harness.drift_floor_of(laps, harness.CaseSet("short", (7,), ((0.9, 1.0), (2.0, 2.6)), (0.9, 1.0),
                                                          (0.9, 1.0)), 2e-4)
    said = []
    harness.print_drift_floor(table, short, range(6), out=said.append)
    assert "z1 not within 100 ms vs 300" in said[1]
    for c in range(6):
        assert f"z{c + 1} {1e3 * floor.high[c]:.0f} ms ({10 * floor.high[c]:.1f} sigma) vs {300 + 10 * c}" in lines[1]


def test_a_check_with_nothing_visible_to_judge_is_not_failed(harness):
    """A drift too short to become visible (windows of your own under 300 ms) has no visible
    samples: its check reads n/a and is not a failed check; one with visible samples is judged."""
    row = dict(detection=0.0, isolation=float("nan"), detection_visible=float("nan"),
               isolation_visible=float("nan"), delay_max_ms=float("inf"), false_alarms_nominal=0.0,
               false_alarms=0.0, alarm_end_max_ms=0.0)
    pair = dict(both_flagged=1.0, healthy_flagged=0.0, alarm_end_max_ms=0.0, false_alarms_nominal=0.0)
    table = {("drift10", (0,)): row, ("drift10", (1,)): dict(row, detection_visible=0.5, isolation_visible=1.0),
             ("free", None): dict(false_alarms=0.0, alarmed_at=[])}
    table.update({("pair", p): pair for p in harness.PAIRS})
    set_ = harness.CaseSet("mine", (7,), ((0.9, 1.1),), (0.9, 1.1), (0.9, 1.1))
    lines = []
    failed = harness.print_open_loop(table, set_, "gauss-seidel", ["drift10"], [0, 1], out=lines.append)
    assert failed == ["mine/gauss-seidel: drift10 z[2]"]
    assert next(line for line in lines if line.startswith("drift10  z[1]")).endswith("n/a/pass")
