"""The trajectory block: kinematics, derivatives, continuity, workspace checks."""
from __future__ import annotations

import math
import re

import casadi as ca
import numpy as np
import pytest

from models.trajectory import CHECK_SAMPLES, trajectory_block

BLOCK = trajectory_block()
NAMES = [v.name for v in BLOCK.outputs]
LAP = 2 * math.pi


def params(**kw):
    p = BLOCK.default_vector("p")
    for k, v in kw.items():
        p[BLOCK.index("p", k)] = v
    return p


def evaluate(p, ts):
    """Outputs at times ``ts`` as a dict name -> array."""
    ts = np.atleast_1d(np.asarray(ts, float))
    n = len(ts)
    f = BLOCK.outputs_function.map(n)
    y = np.array(f(ts[None, :], ca.DM(0, n), ca.DM(0, n), ca.DM(0, n),
                   np.tile(np.asarray(p, float)[:, None], (1, n))))
    return {name: y[i] for i, name in enumerate(NAMES)}


def fk(q1, q2, l1, l2):
    """Independent forward kinematics of the planar arm."""
    return (l1 * np.cos(q1) + l2 * np.cos(q1 + q2), l1 * np.sin(q1) + l2 * np.sin(q1 + q2))


def check_result(p, name):
    """(violated, formatted message) of the named check, as the FMU would report it."""
    (check,) = [c for c in BLOCK.checks if c.function.name() == name]
    vals = np.array(check.function(p)).ravel()
    n = check.message.count("%")
    return vals[0] > 0, check.message % tuple(vals[1:1 + n])


# reachable paths: default (circles the base), off-centre circling, not circling
# and crossing the negative x-axis (atan2 would jump there), elbow down, clockwise
CASES = {
    "default": {},
    "off_centre": dict(xc=0.2, yc=-0.1, a=1.2, b=0.9, omega=1.7),
    "not_circling": dict(xc=-1.2, yc=0.1, a=0.4, b=0.3, omega=2.0),
    "elbow_down": dict(elbow=-1.0, l1=1.2, l2=0.9, a=1.3, b=0.8),
    "clockwise": dict(omega=-0.8, xc=0.1, yc=0.05),
}


@pytest.mark.parametrize("case", CASES)
def test_forward_kinematics_reproduce_the_ellipse(case):
    p = params(**CASES[case])
    P = {v.name: p[i] for i, v in enumerate(BLOCK.parameters)}
    ts = np.linspace(0, LAP / abs(P["omega"]), 997)
    y = evaluate(p, ts)
    s = P["omega"] * ts
    x_ref, y_ref = P["xc"] + P["a"] * np.cos(s), P["yc"] + P["b"] * np.sin(s)
    x, yy = fk(y["qd[1]"], y["qd[2]"], P["l1"], P["l2"])
    np.testing.assert_allclose(x, x_ref, atol=1e-9)
    np.testing.assert_allclose(yy, y_ref, atol=1e-9)
    np.testing.assert_allclose(y["xd"], x_ref, atol=1e-12)
    np.testing.assert_allclose(y["yd"], y_ref, atol=1e-12)
    assert np.all(np.sign(y["qd[2]"]) == P["elbow"])


@pytest.mark.parametrize("case", CASES)
def test_velocity_and_acceleration_match_finite_differences(case):
    p = params(**CASES[case])
    rng = np.random.default_rng(3)
    ts = rng.uniform(0, 7, 40)
    h = 1e-5
    lo, mid, hi = evaluate(p, ts - h), evaluate(p, ts), evaluate(p, ts + h)
    for i in (1, 2):
        dq_fd = (hi[f"qd[{i}]"] - lo[f"qd[{i}]"]) / (2 * h)
        ddq_fd = (hi[f"dqd[{i}]"] - lo[f"dqd[{i}]"]) / (2 * h)
        np.testing.assert_allclose(mid[f"dqd[{i}]"], dq_fd, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(mid[f"ddqd[{i}]"], ddq_fd, rtol=1e-6, atol=1e-5)


@pytest.mark.parametrize("case", CASES)
def test_joint_angles_are_continuous_over_a_lap(case):
    p = params(**CASES[case])
    omega = p[BLOCK.index("p", "omega")]
    dt = 1e-3
    ts = np.arange(0, 1.5 * LAP / abs(omega), dt)
    y = evaluate(p, ts)
    for i in (1, 2):
        jump = np.abs(np.diff(y[f"qd[{i}]"]))
        bound = np.abs(y[f"dqd[{i}]"]).max() * dt * 1.01 + 1e-9
        assert jump.max() <= bound, f"qd[{i}] jumps by {jump.max()} between 1 ms samples"


def test_default_path_winds_once_per_lap_and_starts_at_the_principal_angle():
    y = evaluate(params(), [0.0, LAP, 2 * LAP])
    q1 = y["qd[1]"]
    # the tip starts on the positive x semi-axis: phi(0) = 0
    assert q1[0] == pytest.approx(-math.atan2(math.sin(y["qd[2]"][0]), 1 + math.cos(y["qd[2]"][0])))
    np.testing.assert_allclose(np.diff(q1), 2 * math.pi, atol=1e-9)


def test_path_that_does_not_circle_the_base_returns_to_its_start():
    p = params(**CASES["not_circling"])
    y = evaluate(p, [0.0, LAP / 2.0, LAP])        # omega = 2: two laps
    np.testing.assert_allclose(y["qd[1]"], y["qd[1]"][0], atol=1e-9)
    # the path lies on the far side of the base, around the atan2 branch cut
    assert abs(math.atan2(y["yd"][0], y["xd"][0])) > 2.5


def test_default_path_is_reachable():
    for c in BLOCK.checks:
        assert np.array(c.function(params())).ravel()[0] == 0, c.function.name()


def test_outer_workspace_violation_reports_first_time_and_radius():
    # r(s)^2 = 1.5^2 cos^2 s + 2.2^2 sin^2 s leaves r <= 2 at sin^2 s = 1.75 / 2.59
    p = params(b=2.2)
    violated, msg = check_result(p, "workspace")
    assert violated
    s_exit = math.asin(math.sqrt(1.75 / 2.59))
    m = re.search(r"at t=(\S+) s: radius (\S+) m outside \[0, 2\] m", msg)
    assert m, msg
    t, r = float(m.group(1)), float(m.group(2))
    assert s_exit <= t <= s_exit + LAP / CHECK_SAMPLES
    assert 2.0 < r < 2.0 + 1e-2
    assert "shrink a/b or move xc/yc" in msg


def test_inner_workspace_violation_is_refused_too():
    # reachable annulus [0.7, 1.3]; r(pi/2) = 0.6
    p = params(l2=0.3, a=1.2, b=0.6, omega=2.0)
    violated, msg = check_result(p, "workspace")
    assert violated
    s_exit = math.asin(math.sqrt((1.44 - 0.49) / 1.08))
    m = re.search(r"at t=(\S+) s: radius (\S+) m outside \[0\.7, 1\.3\] m", msg)
    assert m, msg
    assert s_exit / 2 <= float(m.group(1)) <= (s_exit + LAP / CHECK_SAMPLES) / 2
    assert 0.6 <= float(m.group(2)) < 0.7


def test_path_outside_from_the_start_is_reported_at_t_zero():
    violated, msg = check_result(params(a=2.5), "workspace")
    assert violated
    assert re.search(r"at t=0 s: radius 2\.5 m outside \[0, 2\] m", msg), msg


@pytest.mark.parametrize("kw", [dict(a=0.0), dict(b=-1.0)])
def test_semi_axes_must_be_positive(kw):
    violated, msg = check_result(params(**kw), "semi_axes")
    assert violated
    assert re.search(r"semi-axes a=\S+ m, b=\S+ m must be positive; set the direction of travel "
                     r"with the sign of omega", msg)


def test_elbow_must_be_plus_or_minus_one():
    assert not check_result(params(elbow=-1.0), "elbow")[0]
    violated, msg = check_result(params(elbow=0.5), "elbow")
    assert violated
    assert msg == "trajectory: elbow=0.5 must be +1 or -1"
