"""An extended Kalman filter on the CasADi arm model, written symbolically.

The state of one observer is ``x = [q(2), q'(2), a(2), d(2)]``: joint angles,
velocities, accelerations and the (unknown, slowly varying) disturbance
torque of ``M(q) q'' + C(q, q') q' + G(q) = tau + d``.

Process model (over one sampling interval ``Ts``)
    *constant jerk* for the joints: ``j ~ N(0, sigma_jerk^2)`` on each joint,
    ``q+ = q + Ts q' + Ts^2/2 a + Ts^3/6 j``, ``q'+ = q' + Ts a + Ts^2/2 j``,
    ``a+ = a + Ts j``; a random walk for ``d`` (``sigma_d`` per sample).
    With ``a`` pinned at both ends of the interval by the torque balance this
    is the exact kinematics of a linearly varying acceleration
    (``q'+ = q' + Ts (a + a+)/2``, ``q+ = q + Ts q' + Ts^2 (2 a + a+)/6``),
    so noise-free data from such a trajectory give zero innovations.
Measurements
    ``z_c = x_c + noise`` for the six sensor channels (``c = 0..5`` map to the
    first six states), and the torque balance as a pseudo-measurement of the
    known commanded torque, ``tau = M(q) a + C(q, q') q' + G(q) - d`` with a
    small std ``sigma_tau`` (the torque the plant really saw at the sample
    instant can differ from the sampled command by a fraction of a
    communication step).

Measurements are processed one scalar at a time (no matrix inverse in the
generated code); each scalar update can be switched off by a weight
``w in {0, 1}`` (channel excluded or gated).
"""
from __future__ import annotations

import casadi as ca

from models import arm

#: Number of observer states: q, q', a, d (two each).
NX = 8
#: Number of sensor channels (the first NX - 2 states are measured directly).
NZ = 6


def transition_matrix(Ts):
    """Constant-jerk transition ``F`` (8x8) and jerk input ``Gj`` (8x2)."""
    I2, Z2 = ca.SX.eye(2), ca.SX.zeros(2, 2)
    F = ca.blockcat([[I2, Ts * I2, Ts**2 / 2 * I2, Z2],
                     [Z2, I2, Ts * I2, Z2],
                     [Z2, Z2, I2, Z2],
                     [Z2, Z2, Z2, I2]])
    Gj = ca.vertcat(Ts**3 / 6 * I2, Ts**2 / 2 * I2, Ts * I2, Z2)
    return F, Gj


def predict(x, P, Ts, sigma_jerk, sigma_d, sigma_jump=0):
    """Time update over one interval: ``(x, P) -> (F x, F P F^T + Q)``.

    ``sigma_jump`` (rad/s2, scalar or one per joint): std of a jump of the
    accelerations just after the sample instant, before the interval starts. A controller fed sampled
    measurements changes its torque in steps at the sample instants, so the
    acceleration the interval starts from is not the one measured at the
    instant (which the plant delivered with the torque before the step).
    """
    jump = sigma_jump * ca.DM.ones(2) if not hasattr(sigma_jump, "shape") else sigma_jump
    P = P + ca.diag(ca.vertcat(0, 0, 0, 0, jump[0] ** 2, jump[1] ** 2, 0, 0))
    F, Gj = transition_matrix(Ts)
    Q = sigma_jerk**2 * (Gj @ Gj.T)
    Q[6, 6] += sigma_d**2
    Q[7, 7] += sigma_d**2
    return F @ x, F @ P @ F.T + Q


def scalar_update(x, P, innovation, h, r, w):
    """One scalar measurement update, switched by weight ``w`` (0 or 1).

    Parameters
    ----------
    x, P : SX
        Prior state (8) and covariance (8x8).
    innovation : SX
        Measured minus predicted value.
    h : SX
        Measurement Jacobian row (1x8).
    r : SX
        Measurement noise variance.
    w : SX
        1 to apply the update, 0 to skip it.

    Returns
    -------
    x, P : SX
        Posterior state and covariance (symmetrised).
    """
    Ph = P @ h.T
    s = ca.mtimes(h, Ph) + r
    K = w * Ph / s
    x = x + K * innovation
    P = P - K @ Ph.T
    return x, 0.5 * (P + P.T)


def torque_balance(x, m1, m2, l1, l2, g):
    """Model torque ``M(q) a + C(q, q') q' + G(q) - d`` (2) of an observer state."""
    q, dq, a, d = x[0:2], x[2:4], x[4:6], x[6:8]
    return arm.inverse_dynamics(q, dq, a, m1, m2, l1, l2, g) - d


def torque_update(x, P, tau, sigma_tau, model, variance=None):
    """Both torque-balance pseudo-measurements, linearised at the running estimate.

    ``model`` is ``(m1, m2, l1, l2, g)``; ``sigma_tau`` a scalar or one std per
    joint. Each joint is one scalar EKF update
    whose Jacobian row is taken at the estimate after the previous update.
    ``variance(innovation, prior_var, r) -> r_used`` may down-weight outliers.
    """
    xs = ca.SX.sym("xs", NX)
    h = torque_balance(xs, *model)
    H = ca.jacobian(h, xs)
    for i in range(2):
        hx, Hx = ca.substitute([h, H], [xs], [x])
        H_i = Hx[i, :]
        nu = tau[i] - hx[i]
        r = (sigma_tau[i] if hasattr(sigma_tau, "shape") and sigma_tau.shape[0] == 2
             else sigma_tau) ** 2
        if variance is not None:
            r = variance(nu, ca.mtimes(H_i, P @ H_i.T), r)
        x, P = scalar_update(x, P, nu, H_i, r, 1)
    return x, P
