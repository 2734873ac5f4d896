"""The trajectory block: an ellipse in Cartesian space, in joint space (docs/blocks.md, *trajectory*).

Path (phase chosen so the lap starts on the positive x semi-axis and runs
counter-clockwise for ``omega > 0``)::

    xd = xc + a cos(omega t),   yd = yc + b sin(omega t)

Joint space by closed-form inverse kinematics::

    r^2 = xd^2 + yd^2,   c2 = (r^2 - l1^2 - l2^2) / (2 l1 l2)
    qd2 = elbow * acos(c2)
    qd1 = phi - atan2(l2 sin qd2, l1 + l2 cos qd2)

with ``phi`` the polar angle of the tip, *unwrapped* so ``qd1`` is continuous
through +-pi. Velocities and accelerations use the arm's Jacobian::

    dqd  = J(qd)^-1 xd'
    ddqd = J(qd)^-1 (xd'' - J'(qd, dqd) dqd)

Cost: everything follows from ``cos s``, ``sin s``, one ``acos``, one ``sqrt``
and two ``atan2`` per evaluation: ``sin qd2 = elbow sqrt(1 - c2^2)``,
``cos qd2 = c2``; ``cos qd1``, ``sin qd1`` from the tip and the elbow triangle
(both sides of ``qd1 = phi - atan2(l2 sin qd2, l1 + l2 cos qd2)`` are angles of
known vectors of length ``r``); ``J`` and ``J'`` from the tip and elbow
positions and the tip's velocity, and the two ``atan2`` of ``phi`` merged into
one (below). Each is an identity, so the outputs equal the textbook formulas
(``sin``/``cos`` of the angles, :func:`models.arm.jacobian`) up to rounding:
within 1e-12 over random reachable paths (``tests/test_trajectory_closed_form.py``).

Unwrapping the polar angle
--------------------------
``atan2(yd, xd)`` jumps by 2 pi where the path crosses the negative x-axis,
which the default path (centred on the base) does once per lap. The block
uses an angle that is continuous by construction, with no state and no
sampling, valid for any centre:

1. Map the path by ``A = diag(1/a, 1/b)`` (``a, b > 0``): it becomes the unit
   circle ``P' = c' + u(s)``, ``c' = (xc/a, yc/b)``, ``u = (cos s, sin s)``,
   ``s = omega t``. A linear map with positive determinant maps rays from the
   base to rays from the base, preserving their order.
2. In the mapped plane the angle of ``P'`` is, without any jump,

   * base inside the ellipse (``|c'| < 1``, the path circles the base):
     ``s + atan2(u x P', u . P')``, since ``u . P' >= 1 - |c'| > 0``; the angle
     winds once per lap with ``s``;
   * base outside (``|c'| > 1``, the path does not circle the base):
     ``atan2(c') + atan2(c' x P', c' . P')``, since ``c' . P' >= |c'|^2 - |c'| > 0``;
     the angle oscillates and returns to its start after every lap.
3. Back to the real plane: ``phi = angle(P') + atan2(P' x P, P' . P)``, where
   ``P' . P = a P'x^2 + b P'y^2 > 0``.

Each ``atan2`` therefore has a positive second argument (its value lies in
``(-pi/2, pi/2)``), so none can jump, and the two that depend on ``s`` (the
angle of ``P'`` from its reference ray, ``u`` or ``c'``, and the angle of ``P``
from ``P'``) sum to less than ``pi`` in magnitude: their sum is the argument of
the product of the two complex numbers, one ``atan2``. Finally a parameter-only multiple of
2 pi makes ``phi(0)`` equal to the principal ``atan2(yd(0), xd(0))``, so both
branches start where a plain inverse kinematics would. ``|c'| = 1`` puts the
base on the path (radius 0), refused by the workspace check unless
``l1 = l2``, in which case the path runs through the arm's singularity.

Checks at initialization
------------------------
* the path stays in the reachable annulus ``|l1 - l2| <= r <= l1 + l2``: the
  lap ``0 <= t < 2 pi / |omega|`` is sampled, the exit time refined by
  bisection, and the error gives that time, the extreme radius and the
  reachable range (see :func:`_workspace_check`; on the annulus' boundary
  itself the inverse kinematics is singular, ``dqd`` unbounded, as for any
  arm);
* the semi-axes are positive (the direction of travel is the sign of ``omega``);
* ``elbow`` is +1 or -1;
* the link lengths ``l1``, ``l2`` are positive.
"""
from __future__ import annotations

import math

import casadi as ca

from models import arm
from models.block import Block, Check, Named, Variable, make_functions, symbols, vector_variables
from models.plant import positive_checks

#: Number of samples over one lap used by the workspace check.
CHECK_SAMPLES = 2000


def _parameters():
    return [
        Variable("xc", "centre of the ellipse, x", "m", 0.0),
        Variable("yc", "centre of the ellipse, y", "m", 0.0),
        Variable("a", "semi-axis of the ellipse along x (positive)", "m", 1.5),
        Variable("b", "semi-axis of the ellipse along y (positive)", "m", 1.0),
        Variable("omega", "angular rate of the ellipse parameter (one lap takes 2 pi/|omega|; "
                          "sign = direction, positive counter-clockwise)", "rad/s", 1.0),
        Variable("elbow", "elbow branch of the inverse kinematics, +1 or -1 (qd2 = elbow*acos(...))",
                 "1", 1.0),
        Variable("l1", "length of link 1", "m", arm.NOMINAL["l1"]),
        Variable("l2", "length of link 2", "m", arm.NOMINAL["l2"]),
    ]


def _outputs():
    return (vector_variables("qd", 2, "desired angle of joint {i}", "rad")
            + vector_variables("dqd", 2, "desired velocity of joint {i}", "rad/s")
            + vector_variables("ddqd", 2, "desired acceleration of joint {i}", "rad/s2")
            + [Variable("xd", "desired tip position along x", "m"),
               Variable("yd", "desired tip position along y", "m")])


def _cross(u, v):
    return u[0] * v[1] - u[1] * v[0]


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1]


def _solve2(A, rhs):
    """A^-1 rhs for a 2x2 matrix, in closed form."""
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return ca.vertcat(A[1, 1] * rhs[0] - A[0, 1] * rhs[1],
                      -A[1, 0] * rhs[0] + A[0, 0] * rhs[1]) / det


def ellipse(s, xc, yc, a, b):
    """Tip position on the ellipse at parameter ``s = omega t``.

    Parameters
    ----------
    s : casadi.SX or float
        Ellipse parameter (rad); ``s = 0`` is the point ``(xc + a, yc)``.
    xc, yc, a, b : casadi.SX or float
        Centre and semi-axes (m).

    Returns
    -------
    casadi.SX
        ``[xc + a cos s, yc + b sin s]`` (2x1).
    """
    return ca.vertcat(xc + a * ca.cos(s), yc + b * ca.sin(s))


def polar_angle(s, xc, yc, a, b):
    """Continuous polar angle of the ellipse point at ``s`` (see module doc).

    Parameters
    ----------
    s : casadi.SX
        Ellipse parameter ``omega t`` (rad).
    xc, yc, a, b : casadi.SX
        Centre and positive semi-axes (m).

    Returns
    -------
    casadi.SX
        ``phi(s)`` with ``(cos phi, sin phi)`` the direction of the point, free
        of 2 pi jumps, and equal to the principal ``atan2`` at ``s = 0``.
    """
    def raw(s):
        P = ellipse(s, xc, yc, a, b)
        c = ca.vertcat(xc / a, yc / b)
        u = ca.vertcat(ca.cos(s), ca.sin(s))
        Pm = c + u
        inside = _dot(c, c) < 1
        # the angle of P' from a reference ray: u (angle s) inside, c' (a parameter-only angle) outside
        ref = ca.if_else(inside, u, c)
        base = ca.if_else(inside, s, ca.atan2(c[1], c[0]))
        # both angles (P' from the ray, P from P') lie in (-pi/2, pi/2), so their sum is the argument of
        # the product of the two complex numbers, in (-pi, pi): one atan2 instead of two
        re1, im1, re2, im2 = _dot(ref, Pm), _cross(ref, Pm), _dot(Pm, P), _cross(Pm, P)
        return base + ca.atan2(re1 * im2 + im1 * re2, re1 * re2 - im1 * im2)

    P0 = ellipse(0, xc, yc, a, b)
    offset = raw(0) - ca.atan2(P0[1], P0[0])
    return raw(s) - 2 * math.pi * ca.floor(offset / (2 * math.pi) + 0.5)


def desired_joint_motion(t, xc, yc, a, b, omega, elbow, l1, l2):
    """Desired joint angles, velocities, accelerations and tip position at ``t``.

    Parameters
    ----------
    t : casadi.SX
        Time (s).
    xc, yc, a, b, omega, elbow, l1, l2 : casadi.SX
        The block's parameters (see :func:`trajectory_block`).

    Returns
    -------
    tuple of casadi.SX
        ``(qd, dqd, ddqd, xy)``, each 2x1.
    """
    s = omega * t
    xy = ellipse(s, xc, yc, a, b)
    dxy = ca.vertcat(-a * omega * ca.sin(s), b * omega * ca.cos(s))
    ddxy = ca.vertcat(-a * omega**2 * ca.cos(s), -b * omega**2 * ca.sin(s))
    r2 = _dot(xy, xy)
    c2 = (r2 - l1**2 - l2**2) / (2 * l1 * l2)
    q2 = elbow * ca.acos(c2)
    s2 = elbow * ca.sqrt(1 - c2**2)          # sin q2 (and cos q2 = c2), without evaluating them
    k1, k2 = l1 + l2 * c2, l2 * s2           # the elbow triangle: |(k1, k2)| = r, atan2(k2, k1) = q1's offset
    q1 = polar_angle(s, xc, yc, a, b) - ca.atan2(k2, k1)
    qd = ca.vertcat(q1, q2)
    c1, s1 = (xy[0] * k1 + xy[1] * k2) / r2, (xy[1] * k1 - xy[0] * k2) / r2   # cos q1, sin q1
    J = _tip_jacobian(xy, l1 * c1, l1 * s1)
    dqd = _solve2(J, dxy)
    w12 = dqd[0] + dqd[1]
    J_dot = ca.vertcat(ca.horzcat(-dxy[1], -J[1, 1] * w12), ca.horzcat(dxy[0], J[0, 1] * w12))
    ddqd = _solve2(J, ddxy - J_dot @ dqd)
    return qd, dqd, ddqd, xy


def _tip_jacobian(tip, ex, ey):
    """The arm's Jacobian (:func:`models.arm.jacobian`) from the tip and elbow positions:
    ``[[-y, -(y - ey)], [x, x - ex]]``, since the tip is ``(l1 c1 + l2 c12, l1 s1 + l2 s12)`` and the
    elbow ``(l1 c1, l1 s1)``. Its derivative follows from the tip's velocity the same way."""
    return ca.vertcat(ca.horzcat(-tip[1], -(tip[1] - ey)), ca.horzcat(tip[0], tip[0] - ex))


def _radius_squared_series(xc, yc, a, b):
    """Coefficients of ``r^2(s) = A0 + A1 cos s + B1 sin s + A2 cos 2s`` on the ellipse."""
    return xc**2 + yc**2 + (a**2 + b**2) / 2, 2 * xc * a, 2 * yc * b, (a**2 - b**2) / 2


def _workspace_check(p, P):
    """First time the path leaves the reachable annulus, and how far it goes.

    The lap is sampled at :data:`CHECK_SAMPLES` points by one scalar function
    mapped serially (a loop in the generated C, not unrolled copies, which
    took gcc minutes), the first sample outside is located, and bisection
    between it and the sample before pins the exit time to ~1e-12 of a lap.
    An excursion between two samples is missed only if it is shallower than
    ``ds^2/8 max|r^2''|`` (``ds = 2 pi / CHECK_SAMPLES``: about
    1.2e-6 (|A1| + |B1| + 4 |A2|) m^2 in ``r^2``, i.e. a few micrometres in
    radius for paths of a few metres), a path grazing the annulus' boundary,
    where the arm is singular anyway. The reported radius is the extreme
    sample of the first kind of violation (the largest radius for a path
    that goes too far out, the smallest for one that comes too close to the
    base).
    """
    xc, yc, a, b, omega = (P[n] for n in ("xc", "yc", "a", "b", "omega"))
    l1, l2 = P["l1"], P["l2"]
    rmin, rmax = ca.fabs(l1 - l2), l1 + l2
    A0, A1, B1, A2 = _radius_squared_series(xc, yc, a, b)
    lap = ca.if_else(omega != 0, 2 * math.pi / ca.fabs(omega), 0)

    def r2_at(t):
        s = omega * t
        return A0 + A1 * ca.cos(s) + B1 * ca.sin(s) + A2 * ca.cos(2 * s)

    def outside(r2):
        return ca.logic_or(r2 > rmax**2, r2 < rmin**2)

    # one sample: its index if outside (CHECK_SAMPLES if inside) and r^2;
    # omega = 0 holds the start point, so every sample is t = 0
    k = ca.SX.sym("k")
    r2k = r2_at(lap * k / CHECK_SAMPLES)
    sample = ca.Function("workspace_sample", [k, p], [ca.if_else(outside(r2k), k, CHECK_SAMPLES), r2k])

    # after the scan: bisection of the exit time, radius to report
    first, r2_max, r2_min = ca.SX.sym("first"), ca.SX.sym("r2_max"), ca.SX.sym("r2_min")
    violated = first < CHECK_SAMPLES
    hi = ca.if_else(violated, lap * first / CHECK_SAMPLES, 0)
    lo = ca.fmax(hi - lap / CHECK_SAMPLES, 0)       # inside (or hi = 0: outside from the start)
    for _ in range(40):
        mid = (lo + hi) / 2
        bad = ca.if_else(hi > 0, outside(r2_at(mid)), 1)
        hi, lo = ca.if_else(bad, mid, hi), ca.if_else(bad, lo, mid)
    going_out = r2_at(hi) > rmax**2
    r_report = ca.sqrt(ca.if_else(going_out, r2_max, r2_min))
    finish = ca.Function("workspace_exit", [first, r2_max, r2_min, p],
                         [ca.vertcat(violated, hi, r_report, rmin, rmax)])

    pm = ca.MX.sym("p", p.numel())
    index, r2 = sample.map(CHECK_SAMPLES, "serial")(ca.DM(list(range(CHECK_SAMPLES))).T,
                                                      ca.repmat(pm, 1, CHECK_SAMPLES))
    f = ca.Function("workspace", [pm], [finish(ca.mmin(index), ca.mmax(r2), ca.mmin(r2), pm)])
    return Check(f, "trajectory: path leaves the workspace at t=%g s, reaching radius %g m outside "
                    "the reachable [%g, %g] m; shrink a/b or move xc/yc")


def trajectory_block() -> Block:
    """The desired path: ellipse, closed-form IK, J^-1 velocities and accelerations.

    Returns
    -------
    Block
        Named ``"trajectory"``: no inputs, no states; outputs ``qd[1..2]``,
        ``dqd[1..2]``, ``ddqd[1..2]``, ``xd``, ``yd`` as pure functions of
        ``t`` and the parameters (see module doc for the formulas and checks).
    """
    parameters, outputs = _parameters(), _outputs()
    t, x, z, u, p = symbols({"p": len(parameters)})
    P = Named(parameters, p)
    qd, dqd, ddqd, xy = desired_joint_motion(
        t, *(P[n] for n in ("xc", "yc", "a", "b", "omega", "elbow", "l1", "l2")))
    functions = make_functions(t, x, z, u, p, y=ca.vertcat(qd, dqd, ddqd, xy))
    checks = [
        Check(ca.Function("semi_axes", [p], [ca.vertcat(
            ca.logic_or(P["a"] <= 0, P["b"] <= 0), P["a"], P["b"])]),
            "trajectory: semi-axes a=%g m, b=%g m must be positive; "
            "set the direction of travel with the sign of omega"),
        Check(ca.Function("elbow", [p], [ca.vertcat(
            ca.logic_and(P["elbow"] != 1, P["elbow"] != -1), P["elbow"])]),
            "trajectory: elbow=%g must be +1 or -1"),
        *positive_checks("trajectory", parameters, p, ("l1", "l2")),
        _workspace_check(p, P),
    ]
    return Block(name="trajectory",
                 description="Ellipse in Cartesian space, joint space by closed-form inverse "
                             "kinematics; desired velocity and acceleration by the inverse Jacobian",
                 parameters=parameters, inputs=[], outputs=outputs, checks=checks, **functions)
