"""The controller blocks: pd, computed_torque, adaptive (docs/blocks.md, *Blocks*).

Common interface
----------------
inputs   ``qd[1..2]``, ``dqd[1..2]``, ``ddqd[1..2]`` (desired, from the trajectory)
         and ``q[1..2]``, ``dq[1..2]`` (measured);
outputs  ``tau[1..2]`` (joint torque command) and ``e[1..2] = qd - q``, the
         tracking error in the sign docs/blocks.md fixes (extra output, recorded
         by default so every run carries its own error).

Every block takes all five inputs even when its law ignores some (pd ignores
``ddqd``), so any controller drops into the ``controller`` slot unchanged.
The model-based laws take M, C, G and the regressor Y from :mod:`models.arm`.
"""
from __future__ import annotations

import casadi as ca

from models import arm
from models.block import Block, Named, State, Variable, make_functions, symbols, vector_variables
from models.plant import positive_checks

#: theta of the adaptive scenario's start (m1 = 0.8, m2 = 0.4, l1 = l2 = 1):
#: [0.4, 0.4, 0.4, 1.2, 1.2], the default of ``theta0[1..5]``.
ADAPTIVE_START_MASSES = {"m1": 0.8, "m2": 0.4, "l1": 1.0, "l2": 1.0}

#: Units of the regressor parameters (see :data:`models.arm.THETA_NAMES`).
THETA_UNITS = ("kg.m2", "kg.m2", "kg.m", "kg.m2", "kg.m")


def _inputs():
    return (vector_variables("qd", 2, "desired angle of joint {i}", "rad")
            + vector_variables("dqd", 2, "desired velocity of joint {i}", "rad/s")
            + vector_variables("ddqd", 2, "desired acceleration of joint {i}", "rad/s2")
            + vector_variables("q", 2, "measured angle of joint {i}", "rad")
            + vector_variables("dq", 2, "measured velocity of joint {i}", "rad/s"))


def _common_outputs():
    return (vector_variables("tau", 2, "torque command for joint {i}", "N.m")
            + vector_variables("e", 2, "tracking error qd - q of joint {i}", "rad"))


def _gains():
    return (vector_variables("Kp", 2, "proportional gain of joint {i}", "N.m/rad", 200.0)
            + vector_variables("Kv", 2, "derivative gain of joint {i}", "N.m.s/rad", 10.0))


def _signals(inputs, u):
    U = Named(inputs, u)
    return {n: U.vector(n, 2) for n in ("qd", "dqd", "ddqd", "q", "dq")}


def pd_block() -> Block:
    """Independent-joint PD control, ``tau = Kp e + Kv e'`` with ``e = qd - q``.

    Returns
    -------
    Block
        Named ``"pd"``; parameters ``Kp[1..2]`` (200), ``Kv[1..2]`` (10).
    """
    parameters, inputs, outputs = _gains(), _inputs(), _common_outputs()
    t, x, z, u, p = symbols({"u": len(inputs), "p": len(parameters)})
    P, S = Named(parameters, p), _signals(inputs, u)
    e, de = S["qd"] - S["q"], S["dqd"] - S["dq"]
    tau = P.vector("Kp", 2) * e + P.vector("Kv", 2) * de
    functions = make_functions(t, x, z, u, p, y=ca.vertcat(tau, e))
    return Block(name="pd", description="PD joint control: tau = Kp (qd - q) + Kv (dqd - dq)",
                 parameters=parameters, inputs=inputs, outputs=outputs, **functions)


def computed_torque_block() -> Block:
    """Computed-torque control on an estimated model.

    ``tau = mass_scale M^(q) (qd'' + Kv e' + Kp e) + C^(q, q') q' + G^(q)``,
    ``e = qd - q``, with M^, C^, G^ the arm's expressions at the estimated
    parameters ``m1_hat, m2_hat, l1_hat, l2_hat, g_hat``.

    Returns
    -------
    Block
        Named ``"computed_torque"``; estimated parameters default to the true
        ones (2, 1, 1, 1, 9.81), ``mass_scale`` to 1 (0.4 is the paper's
        mismatch), gains ``Kp[1..2] = 200``, ``Kv[1..2] = 10``.
    """
    n = arm.NOMINAL
    parameters = ([Variable("m1_hat", "estimated point mass at the tip of link 1", "kg", n["m1"]),
                   Variable("m2_hat", "estimated point mass at the tip of link 2", "kg", n["m2"]),
                   Variable("l1_hat", "estimated length of link 1", "m", n["l1"]),
                   Variable("l2_hat", "estimated length of link 2", "m", n["l2"]),
                   Variable("g_hat", "estimated gravitational acceleration", "m/s2", n["g"]),
                   Variable("mass_scale", "factor multiplying the estimated inertia matrix M^ "
                                          "(1 exact model, 0.4 the paper's mismatch)", "1", 1.0)]
                  + _gains())
    inputs, outputs = _inputs(), _common_outputs()
    t, x, z, u, p = symbols({"u": len(inputs), "p": len(parameters)})
    P, S = Named(parameters, p), _signals(inputs, u)
    m = [P[k] for k in ("m1_hat", "m2_hat", "l1_hat", "l2_hat")]
    q, dq = S["q"], S["dq"]
    e, de = S["qd"] - q, S["dqd"] - dq
    v = S["ddqd"] + P.vector("Kv", 2) * de + P.vector("Kp", 2) * e
    tau = (P["mass_scale"] * arm.mass_matrix(q, *m) @ v
           + arm.coriolis_matrix(q, dq, *m) @ dq + arm.gravity(q, *m, P["g_hat"]))
    functions = make_functions(t, x, z, u, p, y=ca.vertcat(tau, e))
    checks = positive_checks("computed_torque", parameters, p,
                             ("m1_hat", "m2_hat", "l1_hat", "l2_hat", "mass_scale"))
    return Block(name="computed_torque",
                 description="Computed-torque control: tau = mass_scale M^(q) (ddqd + Kv e' + Kp e) "
                             "+ C^(q, dq) dq + G^(q), e = qd - q",
                 parameters=parameters, inputs=inputs, outputs=outputs, checks=checks, **functions)


def adaptive_block() -> Block:
    """Slotine-Li adaptive regressor control (paper eqs. 2-6).

    With ``e~ = q - qd``::

        qr'  = qd'  - Lambda e~          qr'' = qd'' - Lambda e~'
        s    = e~' + Lambda e~  (= q' - qr')
        tau  = Y(q, q', qr', qr'') theta_hat - K s
        theta_hat' = -Gamma Y^T s,       theta_hat(0) = theta0

    ``Lambda``, ``K`` (per joint) and ``Gamma`` (per parameter) are diagonal.
    The same block is the paper's "neural network" controller ``tau = Y theta``
    when ``theta0`` comes from offline RLS training (``armcosim train``).

    Returns
    -------
    Block
        Named ``"adaptive"``; continuous states ``theta_hat[1..5]`` (also
        outputs); outputs ``tau[1..2]``, ``e[1..2] = qd - q``, ``s[1..2]``;
        parameters ``Lambda[1..2] = 10``, ``K[1..2] = 50``, ``Gamma[1..5] = 5``,
        ``g = 9.81`` (gravity in Y), ``theta0[1..5]`` defaulting to theta at
        m1 = 0.8, m2 = 0.4, l1 = l2 = 1, i.e. [0.4, 0.4, 0.4, 1.2, 1.2] (the
        adaptive scenario's start).
    """
    # rounded to 12 digits so 0.8 + 0.4 shows as 1.2, not 1.2000000000000002
    theta0 = [round(float(v), 12) for v in ca.DM(arm.theta(*ADAPTIVE_START_MASSES.values())).full().ravel()]
    parameters = (vector_variables("Lambda", 2, "sliding-surface slope of joint {i}", "1/s", 10.0)
                  + vector_variables("K", 2, "gain on the sliding variable s of joint {i}",
                                     "N.m.s/rad", 50.0)
                  + vector_variables("Gamma", 5, "adaptation gain of theta_hat[{i}]", "1", 5.0)
                  + [Variable(f"theta0[{i}]", f"initial estimate of regressor parameter {i}, "
                                              f"{arm.THETA_NAMES[i - 1]}", THETA_UNITS[i - 1], theta0[i - 1])
                     for i in range(1, 6)]
                  + [Variable("g", "gravitational acceleration used in the regressor", "m/s2",
                              arm.NOMINAL["g"])])
    inputs = _inputs()
    outputs = (_common_outputs()
               + vector_variables("s", 2, "sliding variable dq - dqr of joint {i}", "rad/s")
               + [Variable(f"theta_hat[{i}]", f"current estimate of regressor parameter {i}, "
                                                 f"{arm.THETA_NAMES[i - 1]}", THETA_UNITS[i - 1])
                  for i in range(1, 6)])
    states = [State(f"theta_hat[{i}]", f"current estimate of regressor parameter {i}, "
                                       f"{arm.THETA_NAMES[i - 1]}", THETA_UNITS[i - 1]) for i in range(1, 6)]
    t, x, z, u, p = symbols({"x": 5, "u": len(inputs), "p": len(parameters)})
    P, S = Named(parameters, p), _signals(inputs, u)
    lam = P.vector("Lambda", 2)
    q, dq = S["q"], S["dq"]
    et, det = q - S["qd"], dq - S["dqd"]
    dqr = S["dqd"] - lam * et
    ddqr = S["ddqd"] - lam * det
    s = det + lam * et
    Y = arm.regressor(q, dq, dqr, ddqr, P["g"])
    tau = Y @ x - P.vector("K", 2) * s
    functions = make_functions(
        t, x, z, u, p,
        xdot=-P.vector("Gamma", 5) * (Y.T @ s),
        y=ca.vertcat(tau, -et, s, x),
        x0=P.vector("theta0", 5))
    return Block(name="adaptive",
                 description="Slotine-Li adaptive regressor control: tau = Y(q, dq, dqr, ddqr) "
                             "theta_hat - K s, theta_hat' = -Gamma Y^T s",
                 parameters=parameters, inputs=inputs, outputs=outputs, states=states, **functions)
