"""The 2-DOF planar arm, written once in CasADi.

Revolute joints, point masses at the link tips, gravity along -y; ``q1`` from
the x-axis, ``q2`` relative to link 1 (docs/blocks.md, *arm2dof*)::

    M(q) q'' + C(q, q') q' + G(q) = tau + d

Every expression here is a plain CasADi function of symbols, reused by the
plant, the computed-torque and adaptive controllers, the regressor training
and the model-based detector. Nothing here knows of FMI.
"""
from __future__ import annotations

import casadi as ca

#: Paper's values: link masses (kg), lengths (m), gravity (m/s^2).
NOMINAL = {"m1": 2.0, "m2": 1.0, "l1": 1.0, "l2": 1.0, "g": 9.81}

#: Names of the regressor parameters, in order.
THETA_NAMES = ("m2 l1 l2", "m2 l2^2", "m2 l2", "(m1+m2) l1^2", "(m1+m2) l1")


def mass_matrix(q, m1, m2, l1, l2):
    """Inertia matrix M(q) (2x2)."""
    c2 = ca.cos(q[1])
    m11 = (m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c2
    m12 = m2 * l2**2 + m2 * l1 * l2 * c2
    m22 = m2 * l2**2
    return ca.vertcat(ca.horzcat(m11, m12), ca.horzcat(m12, m22))


def coriolis_matrix(q, dq, m1, m2, l1, l2):
    """C(q, q') such that C q' = [-h (2 q1' q2' + q2'^2), h q1'^2], h = m2 l1 l2 sin q2."""
    h = m2 * l1 * l2 * ca.sin(q[1])
    return ca.vertcat(ca.horzcat(-h * dq[1], -h * (dq[0] + dq[1])),
                      ca.horzcat(h * dq[0], 0))


def gravity(q, m1, m2, l1, l2, g):
    """Gravity torque G(q)."""
    c1, c12 = ca.cos(q[0]), ca.cos(q[0] + q[1])
    return ca.vertcat((m1 + m2) * g * l1 * c1 + m2 * g * l2 * c12, m2 * g * l2 * c12)


def inverse_dynamics(q, dq, ddq, m1, m2, l1, l2, g):
    """M(q) q'' + C(q, q') q' + G(q)."""
    return (mass_matrix(q, m1, m2, l1, l2) @ ddq
            + coriolis_matrix(q, dq, m1, m2, l1, l2) @ dq
            + gravity(q, m1, m2, l1, l2, g))


def forward_dynamics(q, dq, tau, m1, m2, l1, l2, g):
    """q'' = M^-1 (tau - C q' - G), solved in closed form (2x2)."""
    M = mass_matrix(q, m1, m2, l1, l2)
    rhs = tau - coriolis_matrix(q, dq, m1, m2, l1, l2) @ dq - gravity(q, m1, m2, l1, l2, g)
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    return ca.vertcat(M[1, 1] * rhs[0] - M[0, 1] * rhs[1],
                      -M[1, 0] * rhs[0] + M[0, 0] * rhs[1]) / det


def theta(m1, m2, l1, l2):
    """Regressor parameters [m2 l1 l2, m2 l2^2, m2 l2, (m1+m2) l1^2, (m1+m2) l1]."""
    return ca.vertcat(m2 * l1 * l2, m2 * l2**2, m2 * l2, (m1 + m2) * l1**2, (m1 + m2) * l1)


def regressor(q, dq, v, a, g):
    """Y(q, q', v, a) (2x5) with ``Y theta = M(q) a + C(q, q') v + G(q)``.

    ``v`` multiplies the Coriolis matrix (Slotine-Li: ``v = qr'``), ``a`` the
    inertia (``a = qr''``). With ``v = q'``, ``a = q''`` it is the equation
    of motion, linear in theta.
    """
    c1, c2, s2, c12 = ca.cos(q[0]), ca.cos(q[1]), ca.sin(q[1]), ca.cos(q[0] + q[1])
    # C v = [-s2 (dq2 v1 + (dq1 + dq2) v2), s2 dq1 v1] * (m2 l1 l2)
    cv1 = -s2 * (dq[1] * v[0] + (dq[0] + dq[1]) * v[1])
    cv2 = s2 * dq[0] * v[0]
    row1 = ca.horzcat(2 * c2 * a[0] + c2 * a[1] + cv1, a[0] + a[1], g * c12, a[0], g * c1)
    row2 = ca.horzcat(c2 * a[0] + cv2, a[0] + a[1], g * c12, 0, 0)
    return ca.vertcat(row1, row2)


def tip_position(q, l1, l2):
    """Cartesian tip position [x, y]."""
    return ca.vertcat(l1 * ca.cos(q[0]) + l2 * ca.cos(q[0] + q[1]),
                      l1 * ca.sin(q[0]) + l2 * ca.sin(q[0] + q[1]))


def jacobian(q, l1, l2):
    """Tip Jacobian d[x, y]/dq (2x2)."""
    s1, c1 = ca.sin(q[0]), ca.cos(q[0])
    s12, c12 = ca.sin(q[0] + q[1]), ca.cos(q[0] + q[1])
    return ca.vertcat(ca.horzcat(-l1 * s1 - l2 * s12, -l2 * s12),
                      ca.horzcat(l1 * c1 + l2 * c12, l2 * c12))


def jacobian_dot(q, dq, l1, l2):
    """Time derivative of the Jacobian, J'(q, q') (2x2)."""
    s1, c1 = ca.sin(q[0]), ca.cos(q[0])
    s12, c12 = ca.sin(q[0] + q[1]), ca.cos(q[0] + q[1])
    w1, w12 = dq[0], dq[0] + dq[1]
    return ca.vertcat(ca.horzcat(-l1 * c1 * w1 - l2 * c12 * w12, -l2 * c12 * w12),
                      ca.horzcat(-l1 * s1 * w1 - l2 * s12 * w12, -l2 * s12 * w12))


def kinetic_energy(q, dq, m1, m2, l1, l2):
    """(1/2) q'^T M(q) q'."""
    return 0.5 * ca.dot(dq, mass_matrix(q, m1, m2, l1, l2) @ dq)


def potential_energy(q, m1, m2, l1, l2, g):
    """Potential energy with zero at y = 0 (gradient is G(q))."""
    y1 = l1 * ca.sin(q[0])
    y2 = y1 + l2 * ca.sin(q[0] + q[1])
    return m1 * g * y1 + m2 * g * y2
