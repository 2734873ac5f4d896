"""The CasADi arm against an independent closed-form numpy implementation."""
import casadi as ca
import numpy as np
import pytest

from models import arm

RNG = np.random.default_rng(20001)


def numpy_arm(q, dq, m1, m2, l1, l2, g):
    """Textbook two-link point-mass arm, written independently of models/arm.py."""
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    M = np.array([[(m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c2, m2 * l2**2 + m2 * l1 * l2 * c2],
                  [m2 * l2**2 + m2 * l1 * l2 * c2, m2 * l2**2]])
    h = m2 * l1 * l2 * s2
    Cdq = np.array([-h * (2 * dq[0] * dq[1] + dq[1] ** 2), h * dq[0] ** 2])
    G = np.array([(m1 + m2) * g * l1 * np.cos(q[0]) + m2 * g * l2 * np.cos(q[0] + q[1]),
                  m2 * g * l2 * np.cos(q[0] + q[1])])
    return M, Cdq, G


def ev(expr_fn, *args):
    syms = [ca.SX.sym(f"a{i}", np.size(a)) for i, a in enumerate(args)]
    f = ca.Function("f", syms, [expr_fn(*syms)])
    return np.array(f(*args)).squeeze()


@pytest.mark.parametrize("trial", range(20))
def test_M_C_G_match_numpy(trial):
    q, dq = RNG.uniform(-np.pi, np.pi, 2), RNG.normal(0, 3, 2)
    m1, m2, l1, l2, g = RNG.uniform(0.3, 3, 4).tolist() + [RNG.uniform(0, 12)]
    M, Cdq, G = numpy_arm(q, dq, m1, m2, l1, l2, g)
    np.testing.assert_allclose(ev(lambda q: arm.mass_matrix(q, m1, m2, l1, l2), q), M, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ev(lambda q, dq: arm.coriolis_matrix(q, dq, m1, m2, l1, l2) @ dq, q, dq),
                               Cdq, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ev(lambda q: arm.gravity(q, m1, m2, l1, l2, g), q), G, rtol=0, atol=1e-12)


@pytest.mark.parametrize("trial", range(20))
def test_regressor_times_theta_is_inverse_dynamics(trial):
    q, dq, v, a = (RNG.normal(0, 2, 2) for _ in range(4))
    m1, m2, l1, l2, g = RNG.uniform(0.3, 3, 4).tolist() + [9.81]
    M, _, G = numpy_arm(q, dq, m1, m2, l1, l2, g)
    h = m2 * l1 * l2 * np.sin(q[1])
    Cmat = np.array([[-h * dq[1], -h * (dq[0] + dq[1])], [h * dq[0], 0.0]])
    expected = M @ a + Cmat @ v + G
    th = np.array(
        [m2 * l1 * l2, m2 * l2**2, m2 * l2, (m1 + m2) * l1**2, (m1 + m2) * l1])
    Y = ev(lambda q, dq, v, a: arm.regressor(q, dq, v, a, g), q, dq, v, a)
    np.testing.assert_allclose(Y @ th, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array(ca.DM(arm.theta(m1, m2, l1, l2))).ravel(), th, atol=1e-15)


def test_true_theta_is_paper_value():
    np.testing.assert_allclose(np.array(ca.DM(arm.theta(2, 1, 1, 1))).ravel(), [1, 1, 1, 3, 3])


@pytest.mark.parametrize("trial", range(10))
def test_forward_dynamics_satisfies_equation_of_motion(trial):
    q, dq, tau = RNG.normal(0, 2, 2), RNG.normal(0, 2, 2), RNG.normal(0, 20, 2)
    p = (2.0, 1.0, 1.0, 1.0, 9.81)
    ddq = ev(lambda q, dq, tau: arm.forward_dynamics(q, dq, tau, *p), q, dq, tau)
    M, Cdq, G = numpy_arm(q, dq, *p)
    np.testing.assert_allclose(M @ ddq + Cdq + G, tau, rtol=0, atol=1e-11)


def test_M_dot_minus_2C_is_skew_symmetric():
    q, dq = ca.SX.sym("q", 2), ca.SX.sym("dq", 2)
    M = arm.mass_matrix(q, 2, 1, 1, 1)
    Mdot = ca.reshape(ca.jtimes(ca.vec(M), q, dq), 2, 2)
    N = Mdot - 2 * arm.coriolis_matrix(q, dq, 2, 1, 1, 1)
    val = np.array(ca.Function("n", [q, dq], [N + N.T])(RNG.normal(size=2), RNG.normal(size=2)))
    np.testing.assert_allclose(val, 0, atol=1e-12)


def test_jacobian_and_its_derivative_match_autodiff():
    q, dq = ca.SX.sym("q", 2), ca.SX.sym("dq", 2)
    J_ad = ca.jacobian(arm.tip_position(q, 1.0, 0.7), q)
    Jdot_ad = ca.reshape(ca.jtimes(ca.vec(arm.jacobian(q, 1.0, 0.7)), q, dq), 2, 2)
    f = ca.Function("f", [q, dq], [J_ad - arm.jacobian(q, 1.0, 0.7), Jdot_ad - arm.jacobian_dot(q, dq, 1.0, 0.7)])
    for a, b in [f(RNG.normal(size=2), RNG.normal(size=2)) for _ in range(5)]:
        np.testing.assert_allclose(np.array(a), 0, atol=1e-12)
        np.testing.assert_allclose(np.array(b), 0, atol=1e-12)
