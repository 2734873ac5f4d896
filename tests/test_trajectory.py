"""The trajectory block: kinematics, derivatives, continuity, workspace checks."""
from __future__ import annotations

import math
import re

import casadi as ca
import numpy as np
import pytest

from models.trajectory import trajectory_block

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


def first_exit(xc=0.0, yc=0.0, a=1.5, b=1.0, omega=1.0, l1=1.0, l2=1.0, **_):
    """Independent reference: first time the path leaves the annulus, and the radii it visits."""
    rmin, rmax = abs(l1 - l2), l1 + l2

    def excess(t):
        r = math.hypot(xc + a * math.cos(omega * t), yc + b * math.sin(omega * t))
        return max(r - rmax, rmin - r)

    ts = np.linspace(0, LAP / abs(omega), 100_001)
    bad = np.array([excess(t) > 0 for t in ts])
    k = int(np.argmax(bad))
    if k == 0:
        return 0.0
    lo, hi = ts[k - 1], ts[k]
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if excess(mid) > 0 else (mid, hi)
    return hi


def parse(msg):
    m = re.fullmatch(r"trajectory: path leaves the workspace at t=(\S+) s, reaching radius (\S+) m "
                     r"outside the reachable \[(\S+), (\S+)\] m; shrink a/b or move xc/yc", msg)
    assert m, msg
    return [float(g) for g in m.groups()]


@pytest.mark.parametrize("kw, r_extreme", [
    (dict(b=2.2), 2.2),                                   # too far out at the top
    (dict(yc=0.3, b=2.0, omega=-0.7), 2.3),               # clockwise: exits at the bottom first
    (dict(yc=0.3, b=2.0, omega=1.3), 2.3),
    (dict(l2=0.3, a=1.2, b=0.6, omega=2.0), 0.6),         # comes too close to the base
    (dict(xc=0.6, yc=0.1, a=0.85, b=0.5, l2=0.5, omega=1.0), None),    # off-centre, inner
])
def test_workspace_violation_reports_first_exit_time_and_radius(kw, r_extreme):
    violated, msg = check_result(params(**kw), "workspace")
    assert violated
    t, r, rmin, rmax = parse(msg)
    assert t == pytest.approx(first_exit(**kw), abs=1e-5)      # %g prints 6 digits
    P = dict(zip([v.name for v in BLOCK.parameters], params(**kw)))
    assert (rmin, rmax) == (pytest.approx(abs(P["l1"] - P["l2"])), pytest.approx(P["l1"] + P["l2"]))
    assert not rmin <= r <= rmax
    if r_extreme is not None:
        assert r == pytest.approx(r_extreme, abs=1e-5)


def test_exit_time_is_exact_not_just_a_sample():
    fn = [c for c in BLOCK.checks if c.function.name() == "workspace"][0].function
    t = float(np.array(fn(params(b=2.2))).ravel()[1])
    assert t == pytest.approx(math.asin(math.sqrt(1.75 / 2.59)), abs=1e-9)


def test_path_outside_from_the_start_is_reported_at_t_zero():
    violated, msg = check_result(params(a=2.5), "workspace")
    assert violated
    assert parse(msg) == [0.0, 2.5, 0.0, 2.0]


def test_resting_path_checks_only_its_start_point():
    # omega = 0 holds the tip at (xc + a, yc): reachable although the ellipse is not
    assert not check_result(params(l2=0.3, a=1.2, b=0.6, omega=0.0), "workspace")[0]
    violated, msg = check_result(params(l2=0.3, a=1.4, b=0.6, omega=0.0), "workspace")
    assert violated and parse(msg)[:2] == [0.0, 1.4]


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


# --- the FMU ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def trajectory_fmu(build_block):
    return build_block("trajectory")


def test_fmu_outputs_match_the_casadi_functions(trajectory_fmu):
    from fmpy import simulate_fmu
    rng = np.random.default_rng(42)
    for case in ("off_centre", "not_circling", "elbow_down"):
        kw = {k: v * rng.uniform(0.97, 1.0) for k, v in CASES[case].items() if k != "elbow"}
        kw.update({k: v for k, v in CASES[case].items() if k == "elbow"})
        p = params(**kw)
        start = {v.name: p[i] for i, v in enumerate(BLOCK.parameters)}
        res = simulate_fmu(str(trajectory_fmu), stop_time=3.0, output_interval=0.05,
                           start_values=start, output=NAMES)
        ref = evaluate(p, res["time"])
        for name in NAMES:
            np.testing.assert_allclose(res[name], ref[name], rtol=1e-12, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("values, reason", [
    ({"b": 2.2}, r"t=0\.964905 s, reaching radius 2\.2 m outside the reachable \[0, 2\] m"),
    ({"l2": 0.3, "a": 1.2, "b": 0.6}, r"t=1\.21\d* s, reaching radius 0\.6 m outside the reachable "
                                      r"\[0\.7, 1\.3\] m"),
])
def test_fmu_refuses_unreachable_path_at_initialization(trajectory_fmu, values, reason):
    from fmi_harness import harness
    with harness(trajectory_fmu) as h:
        h.fmu.setupExperiment(startTime=0.0)
        h.fmu.enterInitializationMode()
        h.set_values(values)
        logged = h.expect_error(h.fmu.exitInitializationMode)
    assert re.fullmatch(r"fmi2ExitInitializationMode: trajectory: path leaves the workspace at "
                        + reason + r"; shrink a/b or move xc/yc", logged), logged


def test_the_checks_run_again_whenever_a_parameter_changed_after_they_passed(trajectory_fmu):
    # the wrapper skips checks on the parameters they last passed on (fmi2Reset, then other values set)
    from fmi_harness import harness
    with harness(trajectory_fmu) as h:
        h.setup()
        for values, fails in [({}, False), ({"b": 2.2}, True), ({"b": 2.2}, True), ({}, False),
                              ({"b": 1.9}, False), ({"b": 2.2}, True), ({"l2": 0.3, "a": 1.2, "b": 0.6}, True)]:
            h.fmu.reset()
            h.fmu.setupExperiment(startTime=0.0)
            h.fmu.enterInitializationMode()
            h.set_values(values)
            if fails:
                assert "path leaves the workspace" in h.expect_error(h.fmu.exitInitializationMode)
            else:
                h.fmu.exitInitializationMode()
                h.fmu.doStep(0.0, 0.01)


def test_fmu_refuses_unreachable_path_in_fmpy_simulate(trajectory_fmu):
    # (the logged reason is pinned through the harness above: fmpy's simulate_fmu(logger=...)
    # re-targets fmpy's process-wide logger proxy at a callback that dies with the call,
    # which crashes the next FMU that logs through fmpy's default callbacks)
    from fmpy import simulate_fmu
    from fmpy.fmi1 import FMICallException
    with pytest.raises(FMICallException, match="fmi2ExitInitializationMode failed"):
        simulate_fmu(str(trajectory_fmu), stop_time=1.0, start_values={"l2": 0.3, "a": 1.2, "b": 0.6})


def test_random_reachable_paths_are_continuous_and_exact():
    """Random centres, sizes, directions and links: FK exact, no jumps, right winding."""
    rng = np.random.default_rng(2024)
    checked = 0
    while checked < 25:
        kw = dict(xc=rng.uniform(-1.5, 1.5), yc=rng.uniform(-1.5, 1.5), a=rng.uniform(0.05, 1.5),
                  b=rng.uniform(0.05, 1.5), omega=rng.choice([-1, 1]) * rng.uniform(0.3, 3),
                  elbow=rng.choice([-1.0, 1.0]), l1=rng.uniform(0.5, 1.5), l2=rng.uniform(0.5, 1.5))
        p = params(**kw)
        if any(np.array(c.function(p)).ravel()[0] > 0 for c in BLOCK.checks):
            continue
        checked += 1
        lap = LAP / abs(kw["omega"])
        dt = lap / 4000
        ts = np.arange(0, lap + dt / 2, dt)
        y = evaluate(p, ts)
        x, yy = fk(y["qd[1]"], y["qd[2]"], kw["l1"], kw["l2"])
        np.testing.assert_allclose(x, y["xd"], atol=1e-9)
        np.testing.assert_allclose(yy, y["yd"], atol=1e-9)
        for i in (1, 2):
            jump = np.abs(np.diff(y[f"qd[{i}]"]))
            assert jump.max() <= np.abs(y[f"dqd[{i}]"]).max() * dt * 1.05 + 1e-9, (kw, i)
        inside = (kw["xc"] / kw["a"]) ** 2 + (kw["yc"] / kw["b"]) ** 2 < 1
        winding = (y["qd[1]"][-1] - y["qd[1]"][0]) / (2 * math.pi)
        assert winding == pytest.approx(np.sign(kw["omega"]) if inside else 0.0, abs=1e-6), kw
