"""The trajectory's cheap closed form equals the textbook formulas up to rounding, and so do the loops it drives.

models/trajectory.py computes ``sin qd2`` as ``elbow sqrt(1 - c2^2)``, ``cos qd1`` and
``sin qd1`` from the tip and the elbow triangle, the Jacobian and its derivative from the
tip and elbow positions and the tip's velocity, and merges two ``atan2`` of the polar
angle into one (its module docstring): four library calls per evaluation instead of nine.
Each step is an identity, exact in exact arithmetic, so the outputs move by rounding only.
The reference here is the textbook form (``sin``/``cos`` of the joint angles,
:func:`models.arm.jacobian` and :func:`models.arm.jacobian_dot`, the polar angle's three
``atan2``), as the block computed it before.

Tolerances: block outputs within ``1e-11 (1 + |reference|)`` on random reachable paths
(the largest seen is 1.6e-13, in ``ddqd`` near a singular pose); a closed loop driven by
either within ``1e-9 (1 + |value|)`` on every Real column and identical Integer and
Boolean columns (largest seen: 4.3e-12 in fdi_paper's detector statistics).
"""
from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
from standin_params import standin_build_root as build_root  # noqa: F401 (a fixture)

from models import arm
from models.block import Named, make_functions, symbols
from models.trajectory import _cross, _dot, _solve2, ellipse, trajectory_block

BLOCK = trajectory_block()
PARAMS = ("xc", "yc", "a", "b", "omega", "elbow", "l1", "l2")


def textbook_polar_angle(s, xc, yc, a, b):
    """The unwrapped polar angle with both branches and three atan2."""
    def raw(s):
        P = ellipse(s, xc, yc, a, b)
        c = ca.vertcat(xc / a, yc / b)
        u = ca.vertcat(ca.cos(s), ca.sin(s))
        Pm = c + u
        inside = s + ca.atan2(_cross(u, Pm), _dot(u, Pm))
        outside = ca.atan2(c[1], c[0]) + ca.atan2(_cross(c, Pm), _dot(c, Pm))
        return ca.if_else(_dot(c, c) < 1, inside, outside) + ca.atan2(_cross(Pm, P), _dot(Pm, P))
    P0 = ellipse(0, xc, yc, a, b)
    offset = raw(0) - ca.atan2(P0[1], P0[0])
    return raw(s) - 2 * math.pi * ca.floor(offset / (2 * math.pi) + 0.5)


def textbook_motion(t, xc, yc, a, b, omega, elbow, l1, l2):
    s = omega * t
    xy = ellipse(s, xc, yc, a, b)
    dxy = ca.vertcat(-a * omega * ca.sin(s), b * omega * ca.cos(s))
    ddxy = ca.vertcat(-a * omega**2 * ca.cos(s), -b * omega**2 * ca.sin(s))
    q2 = elbow * ca.acos((_dot(xy, xy) - l1**2 - l2**2) / (2 * l1 * l2))
    q1 = textbook_polar_angle(s, xc, yc, a, b) - ca.atan2(l2 * ca.sin(q2), l1 + l2 * ca.cos(q2))
    qd = ca.vertcat(q1, q2)
    J = arm.jacobian(qd, l1, l2)
    dqd = _solve2(J, dxy)
    return qd, dqd, _solve2(J, ddxy - arm.jacobian_dot(qd, dqd, l1, l2) @ dqd), xy


def textbook_block():
    """The shipped trajectory block with its outputs computed the textbook way."""
    t, x, z, u, p = symbols({"p": len(BLOCK.parameters)})
    P = Named(BLOCK.parameters, p)
    qd, dqd, ddqd, xy = textbook_motion(t, *(P[n] for n in PARAMS))
    return dataclasses.replace(BLOCK, **make_functions(t, x, z, u, p, y=ca.vertcat(qd, dqd, ddqd, xy)))


def outputs(block, p, ts):
    n = len(ts)
    f = block.outputs_function.map(n)
    return np.array(f(np.asarray(ts)[None, :], ca.DM(0, n), ca.DM(0, n), ca.DM(0, n),
                      np.tile(np.asarray(p, float)[:, None], (1, n))))


def reachable(p) -> bool:
    return all(float(np.ravel(np.array(c.function(ca.DM(p))))[0]) <= 0 for c in BLOCK.checks)


def test_outputs_equal_the_textbook_formulas_up_to_rounding():
    rng = np.random.default_rng(7)
    reference = textbook_block()
    seen = set()
    checked = 0
    while checked < 60:
        l1, l2 = rng.uniform(0.5, 1.5, 2)
        a, b = rng.uniform(0.1, 1.5, 2)
        xc, yc = rng.uniform(-1.5, 1.5, 2)
        p = [xc, yc, a, b, rng.choice([-1, 1]) * rng.uniform(0.3, 3.0), rng.choice([-1.0, 1.0]), l1, l2]
        if not reachable(p):
            continue
        checked += 1
        seen.add((xc**2 / a**2 + yc**2 / b**2 < 1, p[5], p[4] > 0))
        ts = np.linspace(0.0, 2 * math.pi / abs(p[4]), 500)
        new, ref = outputs(BLOCK, p, ts), outputs(reference, p, ts)
        bad = np.abs(new - ref) > 1e-11 * (1 + np.abs(ref))
        assert not bad.any(), (p, BLOCK.outputs[int(np.argwhere(bad)[0][0])].name)
    assert len(seen) == 8, seen       # base inside and outside the ellipse, both elbows, both directions


@pytest.mark.parametrize("scenario", ["nn", "fdi_paper"])
def test_closed_loops_equal_the_textbook_trajectory_s_up_to_rounding(scenario, build_root, tmp_path):
    import cosim
    from fmu.build import build_fmu
    ours = cosim.load(scenario).simulate(progress=False)
    textbook = cosim.load(scenario).use("trajectory", build_fmu(textbook_block(), tmp_path)).simulate(progress=False)
    assert ours.columns == textbook.columns and len(ours) == len(textbook)
    for i, name in enumerate(ours.columns):
        a, b = ours[name], textbook[name]
        if ours.types[i] == "Real":
            bad = np.abs(a - b) > 1e-9 * (1 + np.abs(b))
            assert not bad.any(), (name, float(np.max(np.abs(a - b))))
        else:
            assert np.array_equal(a, b), name
