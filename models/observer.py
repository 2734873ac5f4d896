"""An extended Kalman filter on the CasADi arm model, written symbolically.

The state of one observer is ``x = [q(2), q'(2), a(2), d(2)]`` (``NX``): joint
angles, velocities, accelerations and the (unknown, slowly varying)
disturbance torque of ``M(q) q'' + C(q, q') q' + G(q) = tau + d``; optionally
followed by the lag ``delta`` (in samples) of the torque input behind the
measurements (``NX_LAG`` states), and optionally by two viscous coefficients
``b`` of an unknown velocity-proportional torque (``NX_FULL`` states); every
function takes any of the three sizes.

Process model (over one sampling interval ``Ts``)
    *constant jerk* for the joints: ``j ~ N(0, sigma_jerk^2)`` on each joint,
    ``q+ = q + Ts q' + Ts^2/2 a + Ts^3/6 j``, ``q'+ = q' + Ts a + Ts^2/2 j``,
    ``a+ = a + Ts j``; random walks for ``d`` (``sigma_d`` per sample) and
    ``delta`` (``sigma_delay`` per sample). With ``a`` pinned at both ends of
    the interval by the torque balance this is the exact kinematics of a
    linearly varying acceleration (``q'+ = q' + Ts (a + a+)/2``,
    ``q+ = q + Ts q' + Ts^2 (2 a + a+)/6``), so noise-free data from such a
    trajectory give zero innovations.
Measurements
    ``z_c = x_c + noise`` for the six sensor channels (``c = 0..5`` map to the
    first six states), and the torque balance as a pseudo-measurement of the
    known commanded torque,
    ``tau(k) = M(q) a + C(q, q') q' + G(q) - d + delta (tau(k) - tau(k-1)) + b q'``
    with a small std ``sigma_tau``. The ``delta`` term is the first-order
    model of a torque sampled at a different instant than the accelerations:
    the torque behind the sampled acceleration is ``tau(k) - delta dtau``
    (``delta = 0``: same instant, as a Gauss-Seidel master delivers it;
    ``delta = 1``: the torque of one sample before, as a Jacobi master at the
    sample rate delivers it, every connection one communication step late).
    Estimating ``delta`` online makes the filter valid for any small input
    delay instead of the one it was tuned with. The viscous term ``b q'``
    (per joint, random walks ``sigma_b``) is joint friction the model lacks,
    or the same effect of timing: a controller fed measurements held over a
    sample ramps its torque between samples at a rate about proportional to
    the joint velocity, so a torque read a few ms after the acceleration was
    sampled (a Jacobi master exchanging faster than the sample rate) is off by
    that much, a torque the sampled ``tau(k) - tau(k-1)`` never sees.

Measurements are processed one scalar at a time (no matrix inverse in the
generated code); each scalar update can be switched off by a weight
``w in {0, 1}`` (channel excluded or gated).
"""
from __future__ import annotations

import casadi as ca

from models import arm

#: Number of observer states without the lag: q, q', a, d (two each).
NX = 8
#: ... with the torque lag delta.
NX_LAG = 9
#: ... and with the viscous coefficients b (the state fdi_model's observers carry).
NX_FULL = 11
#: Number of sensor channels (the first NZ states are measured directly).
NZ = 6
#: Index of the disturbance states and of the torque lag in the state vector.
D_INDEX = (6, 7)
DELAY_INDEX = 8
B_INDEX = (9, 10)


def transition_matrix(Ts, lag=False, viscous=False):
    """Constant-jerk transition ``F`` and jerk input ``Gj`` (8x8 and 8x2; 9x9 and 9x2 with
    the torque lag, 11x11 and 11x2 with the viscous coefficients too, all constants)."""
    I2, Z2 = ca.SX.eye(2), ca.SX.zeros(2, 2)
    F = ca.blockcat([[I2, Ts * I2, Ts**2 / 2 * I2, Z2],
                     [Z2, I2, Ts * I2, Z2],
                     [Z2, Z2, I2, Z2],
                     [Z2, Z2, Z2, I2]])
    Gj = ca.vertcat(Ts**3 / 6 * I2, Ts**2 / 2 * I2, Ts * I2, Z2)
    extra = (1 if lag or viscous else 0) + (2 if viscous else 0)
    if extra:
        F = ca.diagcat(F, ca.SX.eye(extra))
        Gj = ca.vertcat(Gj, ca.SX.zeros(extra, 2))
    return F, Gj


def predict(x, P, Ts, sigma_jerk, sigma_d, sigma_jump=0, sigma_delay=0, sigma_b=0):
    """Time update over one interval: ``(x, P) -> (F x, F P F^T + Q)``.

    ``sigma_jump`` (rad/s2, scalar or one per joint): std of a jump of the
    accelerations just after the sample instant, before the interval starts.
    A controller fed sampled measurements changes its torque in steps at the
    sample instants, so the acceleration the interval starts from is not the
    one measured at the instant (which the plant delivered with the torque
    before the step). ``sigma_delay``: random walk of the torque lag per sample;
    ``sigma_b``: of the viscous coefficients.
    """
    n = x.shape[0]
    lag, viscous = n >= NX_LAG, n == NX_FULL
    jump = sigma_jump * ca.DM.ones(2) if not hasattr(sigma_jump, "shape") else sigma_jump
    P = P + ca.diag(ca.vertcat(0, 0, 0, 0, jump[0] ** 2, jump[1] ** 2, *([0] * (n - 6))))
    F, Gj = transition_matrix(Ts, lag, viscous)
    Q = sigma_jerk**2 * (Gj @ Gj.T)
    for i in D_INDEX:
        Q[i, i] += sigma_d**2
    if lag:
        Q[DELAY_INDEX, DELAY_INDEX] += sigma_delay**2
    if viscous:
        for i in B_INDEX:
            Q[i, i] += sigma_b**2
    return F @ x, F @ P @ F.T + Q


def scalar_update(x, P, innovation, h, r, w):
    """One scalar measurement update, switched by weight ``w`` (0 or 1).

    Parameters
    ----------
    x, P : SX
        Prior state (NX) and covariance (NX x NX, symmetric).
    innovation : SX
        Measured minus predicted value.
    h : SX
        Measurement Jacobian row (1 x NX).
    r : SX
        Measurement noise variance.
    w : SX
        1 to apply the update, 0 to skip it.

    Returns
    -------
    x, P : SX
        Posterior state and covariance. ``P - K (P h^T)^T`` is written for the
        upper triangle only and mirrored, so it stays exactly symmetric and the
        generated code does half the work.
    """
    Ph = P @ h.T
    s = ca.mtimes(h, Ph) + r
    K = w * Ph / s
    x = x + K * innovation
    n = P.shape[0]
    entries = {}
    for i in range(n):
        for j in range(i, n):
            entries[i, j] = P[i, j] - K[i] * Ph[j]
    P = ca.SX(n, n)
    for (i, j), v in entries.items():
        P[i, j] = v
        P[j, i] = v
    return x, P


def torque_balance(x, m1, m2, l1, l2, g, dtau=None):
    """Model of the sampled torque, ``M(q) a + C(q, q') q' + G(q) - d`` (2), plus
    ``delta dtau`` for a state with the torque lag, plus ``b q'`` with the viscous
    coefficients."""
    q, dq, a, d = x[0:2], x[2:4], x[4:6], x[6:8]
    h = arm.inverse_dynamics(q, dq, a, m1, m2, l1, l2, g) - d
    if dtau is not None and x.shape[0] >= NX_LAG:
        h = h + x[DELAY_INDEX] * dtau
    if x.shape[0] == NX_FULL:
        h = h + ca.vertcat(x[B_INDEX[0]] * dq[0], x[B_INDEX[1]] * dq[1])
    return h


def torque_update(x, P, tau, dtau, sigma_tau, model, variance=None, w=1, learn_delay=1):
    """Both torque-balance pseudo-measurements, linearised at the running estimate.

    ``dtau`` (2) is the change of the sampled torque over the last sample;
    ``model`` is ``(m1, m2, l1, l2, g)``; ``sigma_tau`` a scalar or one std per
    joint. Each joint is one scalar EKF update whose Jacobian row is taken at
    the estimate after the previous update. ``variance(innovation, prior_var,
    r) -> r_used`` may down-weight outliers; ``w`` (0 or 1) switches the
    updates off. With ``learn_delay`` 0 the lag is not estimated from this
    sample: its uncertainty ``P_delta dtau^2`` counts as measurement noise
    instead (used while the torque changes too violently to tell a lag from
    the model's other errors).
    """
    n = x.shape[0]
    lag = n >= NX_LAG
    xs, ds = ca.SX.sym("xs", n), ca.SX.sym("ds", 2)
    h = torque_balance(xs, *model, dtau=ds)
    H = ca.jacobian(h, xs)
    for i in range(2):
        hx, Hx = ca.substitute([h, H], [xs, ds], [x, dtau])
        H_i = ca.SX(Hx[i, :])
        r = (sigma_tau[i] if hasattr(sigma_tau, "shape") and sigma_tau.shape[0] == 2
             else sigma_tau) ** 2
        if lag:
            H_i[DELAY_INDEX] = learn_delay * H_i[DELAY_INDEX]
            r = r + (1 - learn_delay) * P[DELAY_INDEX, DELAY_INDEX] * dtau[i] ** 2
        nu = tau[i] - hx[i]
        if variance is not None:
            r = variance(nu, ca.mtimes(H_i, P @ H_i.T), r)
        x, P = scalar_update(x, P, nu, H_i, r, w)
    return x, P
